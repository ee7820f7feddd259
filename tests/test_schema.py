"""The published JSON Schemas: up to date with the models, and an independent validator agrees with pydantic."""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import jsonschema_rs
import pytest
from pydantic import ValidationError

from app.cli.schema import NAMES, render
from app.protocols import protocol_adapter
from app.sequence_files import load_sequence
from app.sequences import SequenceFile

ROOT = Path(__file__).resolve().parents[1]
SCHEMA_DIR = ROOT / "docs" / "schema"
EXAMPLE = ROOT / "examples" / "creep_dma_sequence.json"


@pytest.mark.parametrize("name", NAMES)
def test_published_schema_files_are_up_to_date(name: str) -> None:
    published = (SCHEMA_DIR / f"{name}.schema.json").read_text(encoding="utf-8")
    assert published == render(name), f"docs/schema/{name}.schema.json is stale: run `fibril schema --write docs/schema`"


def test_fibril_schema_prints_the_published_document() -> None:
    out = subprocess.run([sys.executable, "-m", "app.cli", "schema", "sequence"], cwd=ROOT, capture_output=True,
                         text=True, timeout=60, check=True).stdout
    assert json.loads(out) == json.loads((SCHEMA_DIR / "sequence.schema.json").read_text(encoding="utf-8"))


def _validator(name: str) -> Any:
    return jsonschema_rs.validator_for(json.loads((SCHEMA_DIR / f"{name}.schema.json").read_text(encoding="utf-8")))


def _pydantic_accepts(doc: dict[str, Any]) -> bool:
    body = {k: v for k, v in doc.items() if k != "$schema"}
    try:
        SequenceFile.model_validate(body)
    except ValidationError:
        return False
    return True


def _mutations(base: dict[str, Any]) -> list[tuple[str, dict[str, Any]]]:
    out = []

    def mutate(label: str, fn: Any) -> None:
        d = copy.deepcopy(base)
        fn(d)
        out.append((label, d))

    mutate("unchanged", lambda d: None)
    mutate("negative hold", lambda d: d["runs"][1]["protocol"].update(hold_uN=-1))
    mutate("unknown kind", lambda d: d["runs"][0]["protocol"].update(kind="stretch"))
    mutate("extra key in a protocol", lambda d: d["runs"][0]["protocol"].update(hold_uN=1))
    mutate("extra top-level key", lambda d: d.update(pause_s=3))
    mutate("no runs", lambda d: d.update(runs=[]))
    mutate("rest as text", lambda d: d.update(rest_s="30 s"))
    mutate("a boolean as a number", lambda d: d["runs"][1]["protocol"].update(hold_s=True))
    mutate("a boolean as stop_on_failure's 1", lambda d: d.update(stop_on_failure=1))
    mutate("unknown controller", lambda d: d["runs"][4]["controller"].update(kind="pid"))
    mutate("frequency above 500 Hz", lambda d: d["runs"][4]["protocol"]["frequencies_hz"].append(600))
    mutate("cycles below 4", lambda d: d["runs"][4]["protocol"].update(cycles=3))
    mutate("no $schema", lambda d: d.pop("$schema"))
    mutate("sample label", lambda d: d["runs"][2].update(sample="tendon-2"))
    mutate("empty sample label", lambda d: d["runs"][2].update(sample=""))
    return out


def test_schema_and_models_agree_on_valid_and_invalid_sequences() -> None:
    base = json.loads(EXAMPLE.read_text(encoding="utf-8"))
    v = _validator("sequence")
    verdicts = {label: (v.is_valid(doc), _pydantic_accepts(doc)) for label, doc in _mutations(base)}
    assert all(schema == model for schema, model in verdicts.values()), verdicts
    # Both sides of the comparison occur, so agreement is not vacuous.
    assert {label for label, (ok, _) in verdicts.items() if ok} == {"unchanged", "no $schema", "sample label"}


def test_protocol_schema_checks_each_kind() -> None:
    v = _validator("protocol")
    for kind in ("step", "creep", "dma", "ramp"):
        doc = protocol_adapter.validate_python({"kind": kind}).model_dump(mode="json")
        assert v.is_valid(doc), kind
        assert not v.is_valid({**doc, "force_limit_uN": 0}), kind  # gt=0
    assert not v.is_valid({"kind": "creep", "hold_s": 0})
    assert not v.is_valid({"hold_uN": 1.0})  # no kind: the discriminator is required


def test_yaml_and_json_examples_are_the_same_sequence() -> None:
    assert load_sequence(EXAMPLE) == load_sequence(EXAMPLE.with_suffix(".yaml"))
