"""app.units: each display factor against its definition, and the API's sample fields through SI and back.

Constants. Every factor is checked against the SI prefixes it is made of (µ = 1e-6, n = 1e-9,
m = 1e-3, M = 1e6), written as literals here, and for equality as floats: a factor and its inverse
are the same floats as the literals the code used before (1e-6, not 1/1e6 computed some other way).

Round trip. A sample's diameter_nm and length_um, as a client sends them, go into the columns the
API stores (SI, `app.api.samples._to_columns`) and come back as `SampleRead` shows them; every value
within the API's bounds, at the precision people type, comes back exactly.
"""

from __future__ import annotations

import ast
import math
from datetime import datetime, timezone
from pathlib import Path

import pytest

from app import units
from app.api.samples import _to_columns
from app.api.schemas import SampleRead
from app.storage.models import Sample

MICRO, NANO, MILLI, MEGA = 1e-6, 1e-9, 1e-3, 1e6

FACTORS = [
    # (constant, display unit per SI unit, from the prefixes)
    ("UN_PER_N", 1 / MICRO, 1e6),
    ("N_PER_UN", MICRO, 1e-6),
    ("NN_PER_N", 1 / NANO, 1e9),
    ("N_PER_NN", NANO, 1e-9),
    ("UN2_PER_N2", (1 / MICRO) ** 2, 1e12),
    ("UM_PER_M", 1 / MICRO, 1e6),
    ("M_PER_UM", MICRO, 1e-6),
    ("NM_PER_M", 1 / NANO, 1e9),
    ("M_PER_NM", NANO, 1e-9),
    ("NM_PER_UM", MICRO / NANO, 1e3),
    ("PA_PER_MPA", MEGA, 1e6),
    ("MPA_PER_PA", 1 / MEGA, 1e-6),
    ("MS_PER_S", 1 / MILLI, 1e3),
    ("US_PER_S", 1 / MICRO, 1e6),
    ("PCT_PER_FRACTION", 100.0, 100.0),
    ("MJ_PER_M3_PER_J_PER_M3", 1 / MEGA, 1e-6),
]


@pytest.mark.parametrize(("name", "from_prefixes", "literal"), FACTORS, ids=[f[0] for f in FACTORS])
def test_factor_is_its_definition(name: str, from_prefixes: float, literal: float) -> None:
    value = getattr(units, name)
    assert math.isclose(value, from_prefixes, rel_tol=1e-15), f"{name} = {value!r}, its prefixes give {from_prefixes!r}"
    assert value == literal, f"{name} = {value!r} is not the float {literal!r}"


def test_every_factor_is_checked() -> None:
    named = {n for n in vars(units) if n.isupper() and isinstance(getattr(units, n), float)}
    assert named == {f[0] for f in FACTORS}


def test_inverses_multiply_to_one() -> None:
    for a, b in [("UN_PER_N", "N_PER_UN"), ("NN_PER_N", "N_PER_NN"), ("UM_PER_M", "M_PER_UM"),
                 ("NM_PER_M", "M_PER_NM"), ("PA_PER_MPA", "MPA_PER_PA")]:
        assert math.isclose(getattr(units, a) * getattr(units, b), 1.0, rel_tol=1e-15), (a, b)


def test_helpers() -> None:
    assert units.scaled(None, units.UN_PER_N) is None
    assert units.scaled(2.5e-6, units.UN_PER_N) == 2.5e-6 * 1e6
    assert type(units.scaled(3, 1.0)) is float
    assert units.figure(None) is None and units.figure(math.nan, units.UN_PER_N) is None
    assert units.figure(0.1, units.MS_PER_S) == 0.1 * 1e3
    assert units.display(None, units.NM_PER_M) is None
    assert units.display(2e-7, units.NM_PER_M) == 200.0  # 2e-7 * 1e9 is 200.00000000000003


def test_units_imports_nothing_from_the_console() -> None:
    """app.units sits below every layer: the standard library only."""
    tree = ast.parse(Path(units.__file__).read_text())
    imported = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    imported += [("." * n.level) + (n.module or "") for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    assert [m for m in imported if m.startswith((".", "app", "controller", "hardware"))] == []


# Values as people type them, across the API's bounds for both fields (1 to 100 000).
TYPED = [1.0, 1.5, 2.0, 7.25, 10.0, 37.2, 99.99, 100.0, 187.3, 200.0, 250.75, 333.333, 999.999,
         1234.5, 12_345.6, 54_321.0, 99_999.9, 100_000.0]


def test_sample_fields_round_trip() -> None:
    now = datetime.now(timezone.utc)
    for v in TYPED:
        cols = _to_columns({"label": "f", "diameter_nm": v, "length_um": v})
        assert cols["diameter_m"] == v * 1e-9 and cols["length_m"] == v * 1e-6
        sample = Sample(id=1, label="f", diameter_m=cols["diameter_m"], length_m=cols["length_m"],
                        created_at=now, updated_at=now)
        read = SampleRead.of(sample)
        assert (read.diameter_nm, read.length_um) == (v, v)
        assert units.display(cols["diameter_m"], units.NM_PER_M) == v  # type: ignore[arg-type]
        assert units.display(cols["length_m"], units.UM_PER_M) == v  # type: ignore[arg-type]
    assert _to_columns({"diameter_nm": None, "length_um": None}) == {"diameter_m": None, "length_m": None}
