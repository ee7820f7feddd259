"""Display units: every factor between the console's SI values and the units people read, named once.

Inside the console everything is SI (N, m, s, Pa); display units appear only at the edges (the
API, the CLI, the page, the 3D view) and are named in field names (`force_uN`, `diameter_nm`).
A factor is named `<TO>_PER_<FROM>` and multiplies: `force_n * UN_PER_N` is in µN,
`diameter_nm * M_PER_NM` is in m. Both directions exist because `x * 1e-6` and `x / 1e6` can
differ in the last bit: a conversion keeps its operation (a product by the factor of its
direction, or a division by the other one, `e_pa / PA_PER_MPA`), so its result stays the same
float. Each inverse is computed from the exact power of ten (`N_PER_UN = 1 / UN_PER_N`), which
gives the same float as the literal (1e-6).

This module imports nothing from the console: it sits below every other layer.
"""

from __future__ import annotations

import math

# -- force ----------------------------------------------------------------------------------------

UN_PER_N = 1e6
"""µN per N: `force_n * UN_PER_N` is in µN."""
N_PER_UN = 1 / UN_PER_N
"""N per µN (1e-6): `force_uN * N_PER_UN` is in N."""

NN_PER_N = 1e9
"""nN per N: `force_n * NN_PER_N` is in nN."""
N_PER_NN = 1 / NN_PER_N
"""N per nN (1e-9): `force_nN * N_PER_NN` is in N."""

UN2_PER_N2 = UN_PER_N * UN_PER_N
"""µN² per N² (1e12), for variances of a force: `variance_n2 * UN2_PER_N2` is in µN²."""

# -- length ---------------------------------------------------------------------------------------

UM_PER_M = 1e6
"""µm per m: `x_m * UM_PER_M` is in µm."""
M_PER_UM = 1 / UM_PER_M
"""m per µm (1e-6): `x_um * M_PER_UM` is in m (also µm/s to m/s)."""

NM_PER_M = 1e9
"""nm per m: `diameter_m * NM_PER_M` is in nm."""
M_PER_NM = 1 / NM_PER_M
"""m per nm (1e-9): `diameter_nm * M_PER_NM` is in m."""

NM_PER_UM = 1e3
"""nm per µm: `deflection_um * NM_PER_UM` is in nm."""

# -- stress and modulus ---------------------------------------------------------------------------

PA_PER_MPA = 1e6
"""Pa per MPa: `modulus_MPa * PA_PER_MPA` is in Pa (and a compliance per Pa times it is per MPa)."""
MPA_PER_PA = 1 / PA_PER_MPA
"""MPa per Pa (1e-6): `modulus_pa * MPA_PER_PA` is in MPa."""

MJ_PER_M3_PER_J_PER_M3 = 1e-6
"""MJ/m³ per J/m³ (1e-6; energy per volume, e.g. a toughness): `toughness_j_per_m3 * MJ_PER_M3_PER_J_PER_M3` is in MJ/m³."""

# -- time -----------------------------------------------------------------------------------------

MS_PER_S = 1e3
"""ms per s: `period_s * MS_PER_S` is in ms."""
US_PER_S = 1e6
"""µs per s: `late_s * US_PER_S` is in µs."""

# -- fractions ------------------------------------------------------------------------------------

PCT_PER_FRACTION = 100.0
"""% per unit fraction: `strain * PCT_PER_FRACTION` is in %, `strain_limit_pct / PCT_PER_FRACTION` a fraction."""


# -- helpers for figures that may not exist -------------------------------------------------------

def scaled(value: float | None, factor: float) -> float | None:
    """value × factor as a plain float; None stays None (a figure that was not computed)."""
    return None if value is None else float(value) * factor


def figure(value: float | None, factor: float = 1.0) -> float | None:
    """value × factor as a plain float; None for a figure that does not exist (None or NaN)."""
    if value is None:
        return None
    v = float(value)
    return None if math.isnan(v) else v * factor


def display(value: float | None, factor: float) -> float | None:
    """value × factor rounded to 12 significant digits (no float noise like 200.00000000000003); None stays None."""
    return None if value is None else float(f"{value * factor:.12g}")
