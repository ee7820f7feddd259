"""Reading sequence and protocol files (JSON, or YAML with PyYAML), with errors that name the line or the field.

A file is either a sequence (`{"runs": [...], "rest_s": ..., "stop_on_failure": ...}`, validated by
`SequenceFile`) or a single protocol (`{"kind": "creep", ...}`), which reads as a sequence of one
run. A top-level `"$schema"` key (for editors) is ignored.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from .sequences import SequenceFile, SequenceItem

YAML_SUFFIXES = (".yaml", ".yml")
SCHEMA_KEY = "$schema"


class SequenceFileError(ValueError):
    """A file that cannot be read as a sequence; `problems` holds one line per error, naming line or field."""

    def __init__(self, path: str, problems: list[str]) -> None:
        body = problems[0] if len(problems) == 1 else "".join(f"\n  {p}" for p in problems)
        super().__init__(f"{path}: {body}" if len(problems) == 1 else f"{path}:{body}")
        self.path = path
        self.problems = problems


_TOO_DEEP = "nested too deeply (arrays or mappings within each other); a sequence nests only a few levels"
_TOO_LONG = "a number of more than 4300 digits"


def _parse(text: str, name: str, yaml_syntax: bool) -> Any:
    try:
        return _parse_text(text, name, yaml_syntax)
    except RecursionError:
        raise SequenceFileError(name, [_TOO_DEEP]) from None
    except ValueError as exc:
        if isinstance(exc, SequenceFileError) or "digits" not in str(exc):
            raise
        raise SequenceFileError(name, [_TOO_LONG]) from None


def _parse_text(text: str, name: str, yaml_syntax: bool) -> Any:
    if yaml_syntax:
        try:
            import yaml
        except ImportError:
            raise SequenceFileError(name, ["reading YAML needs PyYAML (pip install pyyaml); or write the file as JSON"]) from None
        try:
            return yaml.safe_load(text)
        except yaml.MarkedYAMLError as exc:
            mark = exc.problem_mark or exc.context_mark
            where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
            raise SequenceFileError(name, [f"{where}{exc.problem or exc.context or 'YAML syntax error'}"]) from None
        except yaml.YAMLError as exc:
            raise SequenceFileError(name, [f"YAML syntax error: {exc}"]) from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise SequenceFileError(name, [f"line {exc.lineno}, column {exc.colno}: {exc.msg}"]) from None


def data_path(loc: Sequence[str | int], data: Any) -> list[str | int]:
    """A pydantic error location without the union tags it inserts (`protocol.creep.hold_uN` → `protocol.hold_uN`)."""
    out: list[str | int] = []
    node = data
    for part in loc:
        if isinstance(node, Mapping) and isinstance(part, str) and part not in node and node.get("kind") == part:
            continue  # the discriminator's branch name, not a key of the file
        out.append(part)
        if isinstance(node, Mapping):
            node = node.get(part) if isinstance(part, str) else None
        elif isinstance(node, list) and isinstance(part, int) and 0 <= part < len(node):
            node = node[part]
        else:
            node = None
    return out


def format_path(loc: Iterable[str | int]) -> str:
    """runs[1].protocol.hold_uN."""
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else ("." if out else "") + str(part)
    return out


def _line_of(text: str, path: Sequence[str | int]) -> int | None:
    """The line a field starts on, found by composing the text with PyYAML (JSON is YAML), or None."""
    try:
        import yaml

        node: Any = yaml.compose(text)
    except Exception:  # noqa: BLE001 — a line number is a courtesy; without PyYAML or on odd input there is none
        return None
    line = None
    for part in path:
        if isinstance(node, yaml.MappingNode) and isinstance(part, str):
            hit = next(((k, v) for k, v in node.value if getattr(k, "value", None) == part), None)
            if hit is None:
                break
            line = hit[0].start_mark.line + 1
            node = hit[1]
        elif isinstance(node, yaml.SequenceNode) and isinstance(part, int) and 0 <= part < len(node.value):
            node = node.value[part]
            line = node.start_mark.line + 1
        else:
            break
    return line


def _short(value: Any) -> str:
    text = json.dumps(value, ensure_ascii=False, default=str)
    return text if len(text) <= 40 else text[:37] + "..."


def validation_problems(exc: ValidationError, data: Any, text: str | None = None,
                        prefix: Sequence[str | int] = ()) -> list[str]:
    """One line per validation error: `field.path (line N): message (got value)`."""
    problems = []
    for e in exc.errors(include_url=False):
        path = data_path(e["loc"], data)
        where = format_path([*prefix, *path]) or "the file"
        line = _line_of(text, path) if text is not None and path else None
        msg = str(e["msg"]).removeprefix("Value error, ")
        got = e.get("input")
        if e["type"] not in ("missing", "model_type", "union_tag_invalid") and not isinstance(got, (dict, list)):
            msg += f" (got {_short(got)})"
        problems.append(f"{where}{f' (line {line})' if line else ''}: {msg}")
    return problems


def parse_sequence(text: str, name: str = "<sequence>", yaml_syntax: bool = False) -> SequenceFile:
    """A SequenceFile from the text of a sequence or protocol file; SequenceFileError names every problem."""
    data = _parse(text, name, yaml_syntax)
    if not isinstance(data, dict):
        raise SequenceFileError(name, [f"the file must hold an object with 'runs' (or one protocol with 'kind'), "
                                       f"not {type(data).__name__}"])
    if isinstance(data.get(SCHEMA_KEY), str):
        data = {k: v for k, v in data.items() if k != SCHEMA_KEY}
    if "kind" in data and "runs" not in data:
        from .protocols import protocol_adapter

        try:
            protocol = protocol_adapter.validate_python(data)
        except ValidationError as exc:
            raise SequenceFileError(name, validation_problems(exc, data, text)) from None
        return SequenceFile(runs=[SequenceItem(protocol=protocol)])
    try:
        return SequenceFile.model_validate(data)
    except ValidationError as exc:
        raise SequenceFileError(name, validation_problems(exc, data, text)) from None


def load_sequence(path: str | Path) -> SequenceFile:
    """Read and validate a sequence or protocol file (.json, or .yaml/.yml with PyYAML)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise SequenceFileError(str(p), [exc.strerror or str(exc)]) from None
    except UnicodeDecodeError as exc:
        raise SequenceFileError(str(p), [f"not UTF-8 text ({exc.reason} at byte {exc.start})"]) from None
    return parse_sequence(text, str(p), yaml_syntax=p.suffix.lower() in YAML_SUFFIXES)
