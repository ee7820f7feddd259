"""`fibril schema protocol|sequence`: the JSON Schema of protocol and sequence files, from the pydantic models."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

DRAFT = "https://json-schema.org/draft/2020-12/schema"
NAMES = ("protocol", "sequence")
SCHEMA_KEY = "$schema"
"""A top-level key a file may carry to point its editor at the schema; `fibril run` ignores it."""


def schema_document(name: str) -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of a protocol document or of a sequence file."""
    from ..protocols import protocol_adapter
    from ..sequences import SequenceFile

    if name == "protocol":
        doc = protocol_adapter.json_schema()
        doc["title"] = "Fibril test protocol"
        doc["description"] = ("One test protocol (display units µN, s, % in the field names), chosen by `kind`. "
                              "Rig-dependent bounds (the rig's force limit, the loop period) are checked when the run starts.")
    elif name == "sequence":
        doc = SequenceFile.model_json_schema()
        doc["title"] = "Fibril run sequence"
        doc["properties"] = {SCHEMA_KEY: {"type": "string", "description": "address of this schema, for editors (ignored)"},
                             **doc["properties"]}
    else:
        raise ValueError(f"no schema named {name!r}; choose one of {', '.join(NAMES)}")
    _require_kind(doc)
    return {"$schema": DRAFT, "$id": f"{name}.schema.json", **doc}


def _require_kind(doc: dict[str, Any]) -> None:
    # pydantic marks `kind` optional (it has a default) but a discriminated union needs it to pick the
    # protocol; a validator that reads only JSON Schema (not the OpenAPI `discriminator`) must be told.
    for definition in doc.get("$defs", {}).values():
        kind = definition.get("properties", {}).get("kind", {})
        if "const" in kind:
            required = definition.setdefault("required", [])
            if "kind" not in required:
                required.insert(0, "kind")


def render(name: str) -> str:
    """The schema as the text published under docs/schema/ (2-space JSON, final newline)."""
    return json.dumps(schema_document(name), indent=2, ensure_ascii=False) + "\n"


def write_all(directory: Path) -> list[Path]:
    """Write <name>.schema.json for every schema into `directory`; returns the paths."""
    directory.mkdir(parents=True, exist_ok=True)
    out = []
    for name in NAMES:
        path = directory / f"{name}.schema.json"
        path.write_text(render(name), encoding="utf-8")
        out.append(path)
    return out


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("schema", help="print the JSON Schema of protocol or sequence files (for editors and validators)")
    p.add_argument("name", nargs="?", choices=NAMES, help="which schema to print")
    p.add_argument("--write", type=Path, metavar="DIR",
                   help="write every schema as DIR/<name>.schema.json instead (the repository publishes them in docs/schema)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.write is not None:
        for path in write_all(args.write):
            print(path)
        return 0
    if args.name is None:
        print("fibril schema: name a schema (protocol or sequence) or give --write DIR", file=sys.stderr)
        return 2
    sys.stdout.write(render(args.name))
    return 0
