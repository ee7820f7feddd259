"""The per-tick record: its columns (SI), defined here once for the loop, the stores, the exports,
the compiled offline kernel and the dashboard (served at `GET /api/ticks/columns`)."""

from __future__ import annotations

from typing import Any

from ..units import UM_PER_M, UN_PER_N, US_PER_S

COLUMNS: tuple[str, ...] = (
    "seq", "t_s", "f_cmd_n", "f_n", "x_p_cmd_m", "x_p_m", "strain", "x_ff_m", "x_fb_m", "f_cmp_n", "late_s",
)
"""Column names of a tick row, SI units ("strain" is dimensionless, "late_s" the tick's lateness)."""

NCOL = len(COLUMNS)
COL = {name: i for i, name in enumerate(COLUMNS)}

DISPLAY_COLUMNS: tuple[tuple[str, str, float], ...] = (
    ("seq", "seq", 1.0),
    ("t_s", "t_s", 1.0),
    ("f_cmd_uN", "f_cmd_n", UN_PER_N),
    ("f_uN", "f_n", UN_PER_N),
    ("x_p_cmd_um", "x_p_cmd_m", UM_PER_M),
    ("x_p_um", "x_p_m", UM_PER_M),
    ("strain", "strain", 1.0),
    ("x_ff_um", "x_ff_m", UM_PER_M),
    ("x_fb_um", "x_fb_m", UM_PER_M),
    ("f_cmp_uN", "f_cmp_n", UN_PER_N),
    ("late_us", "late_s", US_PER_S),
)
"""(display name, tick column, scale from SI) of every column where ticks leave the console (exports, live frames)."""


DISPLAY_UNITS: dict[str, str] = {
    "seq": "", "t_s": "s", "f_cmd_uN": "µN", "f_uN": "µN", "x_p_cmd_um": "µm", "x_p_um": "µm", "strain": "",
    "x_ff_um": "µm", "x_fb_um": "µm", "f_cmp_uN": "µN", "late_us": "µs",
}
"""The unit of each display column ("" for counts and strain, which is a fraction)."""


def column_table() -> list[dict[str, Any]]:
    """Every display column as the page and the exports see it: name, SI column, scale from SI, unit."""
    return [{"name": name, "si_column": col, "scale_from_si": scale, "unit": DISPLAY_UNITS[name]}
            for name, col, scale in DISPLAY_COLUMNS]
