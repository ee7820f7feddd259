"""A run's ticks as files that stand alone: CSV, JSON and Parquet, streamed from its chunks.

Each export carries the run's metadata (`metadata`: sample, diameter, L0 and the strain's
reference, K_c with its uncertainty and calibration, protocol, controller, the console's and the
analysis's versions) — as `# key: JSON` comment lines atop the CSV, as `metadata` in the JSON
document, and in the Parquet file's key-value metadata (`fibril`, the same JSON) — and the tick
columns in display units, units in their names, then two derived columns: `strain_pct` (the
strain in %, as the pages show it; `strain` is the same as a fraction) and `stress_MPa`
(f / (π d²/4) from the sample's diameter; NaN when the sample has none).

Every format streams: the rows pass through in blocks of at most `BLOCK` ticks, so memory stays
bounded whatever the run's length. Parquet was chosen over HDF5: pandas, polars, R's arrow,
DuckDB and Spark open it with no HDF5 library, it compresses column by column, and it can be
written one row group at a time to a stream (HDF5 needs a seekable file).
"""

from __future__ import annotations

import io
import json
import math
import tempfile
from collections.abc import Iterable, Iterator
from importlib import metadata as _pkg
from typing import Any

import numpy as np
import orjson
from numpy.typing import NDArray

from ..loop import COL, DISPLAY_COLUMNS
from ..loop.columns import DISPLAY_UNITS
from ..storage.models import Run
from ..units import NM_PER_M, PA_PER_MPA, PCT_PER_FRACTION, UM_PER_M, UN_PER_N

EXPORT_FORMAT_VERSION = "1"
BLOCK = 65536
"""ticks per block while streaming (and per Parquet row group)."""

DERIVED_COLUMNS: tuple[tuple[str, str], ...] = (
    ("strain_pct", "%"),
    ("stress_MPa", "MPa"),
)
COLUMN_NAMES: tuple[str, ...] = tuple(c[0] for c in DISPLAY_COLUMNS) + tuple(c[0] for c in DERIVED_COLUMNS)
COLUMN_UNITS: dict[str, str] = {**DISPLAY_UNITS, **dict(DERIVED_COLUMNS)}
_DESCRIPTIONS = {
    "seq": "tick number in the run, from 0", "t_s": "time since tick 0 (seq × period)",
    "f_cmd_uN": "force command", "f_uN": "measured force", "x_p_cmd_um": "piezo command", "x_p_um": "piezo position",
    "strain": "strain as a fraction (0.01 = 1 %)", "x_ff_um": "feed-forward part of the piezo command",
    "x_fb_um": "feedback part of the piezo command", "f_cmp_uN": "force the controller compares",
    "late_us": "how late the tick read the rig after its deadline", "strain_pct": "strain in % (= 100 × strain)",
    "stress_MPa": "engineering stress f / (π d²/4), from the sample's diameter",
}


def console_version() -> str:
    try:
        return _pkg.version("fibril-console")
    except _pkg.PackageNotFoundError:
        return "unknown"


def _scaled(v: Any, k: float) -> float | None:
    return None if v is None else float(v) * k


def area_m2(run: Run) -> float | None:
    """Cross-section π d²/4 of the run's sample [m²], None without a diameter."""
    d = (run.sample_snapshot or {}).get("diameter_m")
    return math.pi * float(d) ** 2 / 4 if d else None


def metadata(run: Run) -> dict[str, Any]:
    """What a reader of the export needs to interpret its ticks (display units, named in each field)."""
    snap = run.sample_snapshot or {}
    rig = run.rig or {}
    cal = dict(rig.get("calibration_in_use") or {})
    started = next((e.data or {} for e in run.events if e.kind == "started"), {})
    results = run.results or {}
    analysis = results.get("analysis") if isinstance(results.get("analysis"), dict) else {}
    area = area_m2(run)
    d_u = snap.get("diameter_uncertainty_m")
    kc_eff = cal.get("kc_effective_n_per_m") or cal.get("kc_n_per_m") or rig.get("kc_n_per_m")
    return {
        "export": {"format": "fibril console run ticks", "version": EXPORT_FORMAT_VERSION},
        "console_version": console_version(),
        "analysis_version": (analysis or {}).get("version"),
        "results_version": results.get("version"),
        "run": {"id": run.id, "kind": run.kind, "status": run.status, "outcome": run.outcome,
                "created_at": run.created_at.isoformat() if run.created_at else None,
                "started_at": run.started_at.isoformat() if run.started_at else None,
                "ended_at": run.ended_at.isoformat() if run.ended_at else None,
                "period_s": run.period_s, "stored_ticks": run.stored_ticks, "expected_ticks": run.expected_ticks},
        "sample": {"id": snap.get("id"), "label": snap.get("label"), "species": snap.get("species"),
                   "tissue": snap.get("tissue"), "donor_age": snap.get("donor_age"),
                   "diameter_nm": _scaled(snap.get("diameter_m"), NM_PER_M),
                   "diameter_uncertainty_nm": _scaled(d_u, NM_PER_M),
                   "diameter_method": snap.get("diameter_method"),
                   "length_um": _scaled(snap.get("length_m"), UM_PER_M)},
        "strain_reference": {
            "L0_um": _scaled(snap.get("length_m"), UM_PER_M),
            "L0_reference": "the sample's measured initial length (length_um) when the run started",
            "x_p0_um": _scaled(started.get("x_p0_m"), UM_PER_M), "f0_uN": _scaled(started.get("f0_n"), UN_PER_N),
            "formula": "strain = (x_p − f/K_c − x_p0 + f0/K_c) / L0, with (x_p0, f0) read just before tick 0",
        },
        "force_zero": {"tare_subtracted_uN": 0.0,
                       "note": "the console subtracts no tare: f_uN is the force as the calibrated sensor reads it; "
                               "f0_uN (strain_reference) is the force read just before tick 0"},
        "stress": {"area_um2": _scaled(area, UM_PER_M ** 2),
                   "formula": "stress_MPa = f / (π d²/4)" if area else "none: the sample has no diameter"},
        "calibration": {"source": cal.get("source"), "id": cal.get("id"), "rig_name": cal.get("rig_name", rig.get("rig_name")),
                        "calibrated_on": cal.get("calibrated_on"), "kc_method": cal.get("kc_method"),
                        "kc_n_per_m": cal.get("kc_n_per_m", kc_eff), "kc_uncertainty_n_per_m": cal.get("kc_uncertainty_n_per_m"),
                        "kc_effective_n_per_m": kc_eff, "force_relative_uncertainty": cal.get("force_relative_uncertainty")},
        "protocol": run.protocol,
        "controller": {"kind": run.controller_kind, "settings": run.controller,
                       "identification": results.get("controller")},
        "columns": [{"name": n, "unit": COLUMN_UNITS[n], "description": _DESCRIPTIONS[n]} for n in COLUMN_NAMES],
    }


def display_block(rows: NDArray[np.float64], area: float | None) -> NDArray[np.float64]:
    """Stored SI rows → the export's columns (display units, then strain_pct and stress_MPa)."""
    out = np.empty((rows.shape[0], len(COLUMN_NAMES)))
    for i, (_, col, k) in enumerate(DISPLAY_COLUMNS):
        out[:, i] = rows[:, COL[col]] * k
    n = len(DISPLAY_COLUMNS)
    out[:, n] = rows[:, COL["strain"]] * PCT_PER_FRACTION
    out[:, n + 1] = rows[:, COL["f_n"]] / area / PA_PER_MPA if area else np.nan
    return out


def csv_header(meta: dict[str, Any]) -> bytes:
    """The comment lines (`# key: JSON`, pandas: `comment="#"`) and the column row."""
    lines = [f"# {k}: {json.dumps(v, ensure_ascii=False, separators=(',', ':'))}" for k, v in meta.items()]
    return ("\n".join(lines) + "\n" + ",".join(COLUMN_NAMES) + "\n").encode()


_CSV_ROW = "%d," + ",".join(["%.9g"] * (len(COLUMN_NAMES) - 1)) + "\n"


def csv_body(table: NDArray[np.float64]) -> bytes:
    """CSV lines of display rows: seq as an integer, the rest with 9 significant digits (`%.9g`, as `np.savetxt`
    writes them; one formatting call per block, not one per row)."""
    if table.shape[0] == 0:
        return b""
    return ((_CSV_ROW * table.shape[0]) % tuple(table.ravel().tolist())).encode()


def stream_csv(meta: dict[str, Any] | None, blocks: Iterable[NDArray[np.float64]]) -> Iterator[bytes]:
    """The CSV of display-row blocks, with the metadata header unless `meta` is None."""
    yield csv_header(meta) if meta is not None else (",".join(COLUMN_NAMES) + "\n").encode()
    for table in blocks:
        for i in range(0, table.shape[0], 5000):
            yield csv_body(table[i:i + 5000])


def stream_json(head: dict[str, Any], blocks: Iterable[NDArray[np.float64]]) -> Iterator[bytes]:
    """`{...head, "columns": [...], "data": {column: [...]}, "n": points}`, each column spooled to a temporary file
    (memory stays bounded: one block at a time in memory, the rest on disk past 1 MiB a column)."""
    spools = [tempfile.SpooledTemporaryFile(max_size=1 << 20) for _ in COLUMN_NAMES]
    n = 0
    try:
        for table in blocks:
            if table.shape[0] == 0:
                continue
            for i, f in enumerate(spools):
                col = table[:, i].astype(np.int64) if i == 0 else np.ascontiguousarray(table[:, i])
                text = orjson.dumps(col, option=orjson.OPT_SERIALIZE_NUMPY)[1:-1]
                f.write(b"," + text if n else text)
            n += table.shape[0]
        doc = orjson.dumps({**head, "columns": list(COLUMN_NAMES)})
        yield doc[:-1] + b',"data":{'
        for i, (name, f) in enumerate(zip(COLUMN_NAMES, spools)):
            yield (b"," if i else b"") + orjson.dumps(name) + b":["
            f.seek(0)
            while piece := f.read(1 << 20):
                yield piece
            yield b"]"
        yield b'},"n":' + str(n).encode() + b"}"
    finally:
        for f in spools:
            f.close()


class _Sink(io.RawIOBase):
    """A write-only stream that keeps what was written until `take` (ParquetWriter writes into it)."""

    def __init__(self) -> None:
        super().__init__()
        self._buf = bytearray()
        self._pos = 0

    def writable(self) -> bool:
        return True

    def write(self, b: Any) -> int:
        data = bytes(b)
        self._buf += data
        self._pos += len(data)
        return len(data)

    def tell(self) -> int:
        return self._pos

    def take(self) -> bytes:
        out = bytes(self._buf)
        self._buf.clear()
        return out


def stream_parquet(meta: dict[str, Any], blocks: Iterable[NDArray[np.float64]]) -> Iterator[bytes]:
    """A Parquet file of display-row blocks (one row group per block, zstd), the metadata as `fibril` in its schema."""
    import pyarrow as pa  # imported here: only Parquet exports need it
    import pyarrow.parquet as pq

    fields = [pa.field(n, pa.int64() if n == "seq" else pa.float64(),
                       metadata={"unit": COLUMN_UNITS[n], "description": _DESCRIPTIONS[n]}) for n in COLUMN_NAMES]
    schema = pa.schema(fields, metadata={"fibril": json.dumps(meta, ensure_ascii=False)})
    sink = _Sink()
    writer = pq.ParquetWriter(pa.PythonFile(sink, mode="w"), schema, compression="zstd")
    try:
        wrote = False
        for table in blocks:
            if table.shape[0] == 0:
                continue
            arrays = [pa.array(table[:, 0].astype(np.int64))] + [pa.array(table[:, i]) for i in range(1, len(COLUMN_NAMES))]
            writer.write_table(pa.Table.from_arrays(arrays, schema=schema))
            wrote = True
            if piece := sink.take():
                yield piece
        if not wrote:
            writer.write_table(schema.empty_table())
    finally:
        writer.close()
    yield sink.take()
