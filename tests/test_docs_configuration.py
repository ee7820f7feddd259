"""The documentation against the code: docs/configuration.md's settings table, and every relative link.

Settings table. docs/configuration.md has a section `## Console settings` whose table has one row
per environment variable of `app.settings.Settings`. A field's variables are `FIBRIL_` + the field
name in upper case, or, for a field with a `validation_alias` (a string or `AliasChoices`), each
alias name in upper case (pydantic-settings reads aliases without the prefix, case-insensitively).
The row of a variable starts exactly with

    | `FIBRIL_NAME` | `DEFAULT` |

where DEFAULT is the field's default (a `default_factory` is called) written as it would be in the
environment: None → `unset`, a bool → `true` / `false`, a str or Path → its text, an int or float →
`json.dumps(value)`, a list or tuple → `json.dumps(list(value))`. A variable without such a row is
missing; a row whose default differs, or a row in that section for a variable no field has, is
stale. The test names each one.

Links. Every relative link and image in README.md and docs/*.md (inline `[text](target)` and
reference definitions `[label]: target`, outside code) must name an existing file, and a `#anchor`
on a Markdown file must name one of its headings (GitHub's slugs: lower case, punctuation other
than `-` and `_` dropped, spaces to `-`, `-1`, `-2` … for repeats).
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

from pydantic import AliasChoices

from app.settings import Settings

ROOT = Path(__file__).resolve().parents[1]
CONFIGURATION = ROOT / "docs" / "configuration.md"
SECTION = "## Console settings"


def env_names(name: str, field: Any) -> list[str]:
    """The environment variables pydantic-settings reads for one field of Settings."""
    alias = field.validation_alias
    if alias is None:
        return [f"FIBRIL_{name.upper()}"]
    if isinstance(alias, str):
        return [alias.upper()]
    if isinstance(alias, AliasChoices):
        return [c.upper() for c in alias.choices if isinstance(c, str)]
    raise AssertionError(f"{name}: unexpected validation_alias {alias!r}")


def render_default(value: Any) -> str:
    """A default as docs/configuration.md writes it (the rule in the module docstring)."""
    if value is None:
        return "unset"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (str, Path)):
        return str(value)
    if isinstance(value, (int, float)):
        return json.dumps(value)
    if isinstance(value, (list, tuple)):
        return json.dumps(list(value))
    raise AssertionError(f"no rendering rule for a default of type {type(value).__name__}: {value!r}")


def field_default(field: Any) -> Any:
    return field.default_factory() if field.default_factory is not None else field.default


def settings_rows() -> dict[str, str]:
    """Variable → the rest of its row, from the table of the Console settings section."""
    text = CONFIGURATION.read_text(encoding="utf-8")
    assert SECTION in text, f"{CONFIGURATION.relative_to(ROOT)} has no {SECTION!r} section"
    section = text.split(SECTION, 1)[1].split("\n## ", 1)[0]
    rows: dict[str, str] = {}
    for line in section.splitlines():
        m = re.match(r"\| `([A-Z0-9_]+)` \|(.*)$", line)
        if m:
            assert m.group(1) not in rows, f"{m.group(1)} has two rows"
            rows[m.group(1)] = m.group(2)
    return rows


def test_every_setting_is_documented_with_its_default() -> None:
    rows = settings_rows()
    expected: dict[str, str] = {}
    for name, field in Settings.model_fields.items():
        for env in env_names(name, field):
            expected[env] = render_default(field_default(field))
    problems = []
    for env, default in expected.items():
        if env not in rows:
            problems.append(f"missing: {env} (default `{default}`) has no row `| `{env}` | `{default}` |`")
        elif not rows[env].startswith(f" `{default}` |"):
            problems.append(f"stale: {env} should have the default `{default}`, the row says |{rows[env]}")
    for env in rows:
        if env not in expected:
            problems.append(f"stale: {env} is documented but no field of app.settings.Settings reads it")
    assert not problems, "docs/configuration.md is out of step with app/settings.py:\n" + "\n".join(problems)


FENCE = re.compile(r"^[ \t]*(```|~~~).*?^[ \t]*\1", re.M | re.S)
INLINE_CODE = re.compile(r"`[^`\n]*`")
INLINE_LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
REFERENCE = re.compile(r"^\s{0,3}\[[^\]]+\]:\s*<?(\S+?)>?(?:\s+.*)?$", re.M)
HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*#*\s*$", re.M)


def prose(text: str) -> str:
    """The text without fenced code blocks and inline code spans."""
    return INLINE_CODE.sub("", FENCE.sub("", text))


def anchors(md: Path) -> set[str]:
    """GitHub's heading anchors of a Markdown file."""
    seen: dict[str, int] = {}
    out = set()
    for m in HEADING.finditer(FENCE.sub("", md.read_text(encoding="utf-8"))):
        title = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", m.group(2))
        slug = re.sub(r"[^\w\- ]", "", title.lower()).replace(" ", "-")
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        out.add(slug if n == 0 else f"{slug}-{n}")
    return out


def documents() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def test_every_relative_link_in_the_docs_resolves() -> None:
    broken = []
    for doc in documents():
        text = prose(doc.read_text(encoding="utf-8"))
        targets = INLINE_LINK.findall(text) + REFERENCE.findall(text)
        for target in targets:
            if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I):  # http:, https:, mailto:
                continue
            path_part, _, anchor = target.partition("#")
            dest = doc if not path_part else (doc.parent / path_part).resolve()
            where = f"{doc.relative_to(ROOT)}: ({target})"
            if not dest.exists():
                broken.append(f"{where}: no such file {dest.relative_to(ROOT) if dest.is_relative_to(ROOT) else dest}")
            elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
                broken.append(f"{where}: {dest.relative_to(ROOT)} has no heading with the anchor #{anchor}")
            elif not dest.resolve().is_relative_to(ROOT):
                broken.append(f"{where}: points outside the repository")
    assert not broken, "broken links:\n" + "\n".join(broken)
