"""Closed-loop runs of a force program on the realistic-fibril twin, for the analysis and plant tests."""

from __future__ import annotations

from contextlib import nullcontext
from dataclasses import dataclass
from typing import TYPE_CHECKING
from unittest.mock import patch

import numpy as np
from numpy.typing import NDArray

from app.loop import Ring
from app.loop.tick import ClosedLoop, StrainReference, column, run_offline
from controller import ControllerKind, ControllerSettings, PIGains, Program, build_controller, laws
from controller.safety import RUPTURE, RuptureDetector
from controller.stability import sample_nominal
from controller.stability import separate_zoh_estimator as _separate_estimator
from hardware.sim import RealisticFibrilParams, SensorParams, SimulatedRig, sample_twin_params

if TYPE_CHECKING:
    from app.console import Console

NO_NOISE = SensorParams(force_noise_n=0.0, force_lsb_n=0.0, position_noise_m=0.0, position_lsb_m=0.0)
"""Ideal sensors: no noise, no quantisation."""

KC_N_PER_M = 5.0


def tracking_settings(fibril: RealisticFibrilParams) -> ControllerSettings:
    """A 2-DOF controller that holds force tightly on a soft fibril (k_f ≈ 0.2 N/m, K_c = 5 N/m).

    The paper's PI (K_p 0.1 m/N, K_i 4 m/(N·s)) was tuned for K_f = 0.33 N/m with the
    paper's viscous nominal; here the nominal is the sample's linear stiffness as a near-static
    spring (D/K = 1 ms) so the feed-forward inverts it up to ~100 Hz, and the PI is raised to
    an integral bandwidth near 30 Hz (K_i·k_s/2π). Linearised spectral radius ≤ 0.99 from the
    toe into the linear region (controller.stability), so this is a stable choice.
    """
    nominal = sample_nominal(
        fibril.diameter_m, fibril.length_m, fibril.modulus_lin_pa, KC_N_PER_M, damping_time_s=1e-3, mass_time_s2=1e-7
    )
    return ControllerSettings(
        kind=ControllerKind.TWO_DOF, nominal=nominal, gains=PIGains(kp_m_per_n=3.0, ki_m_per_n_s=1000.0)
    )


@dataclass
class Run:
    """A finished run: its record columns and the rig (plant state at the end)."""

    t_s: NDArray[np.float64]
    f_n: NDArray[np.float64]
    f_cmd_n: NDArray[np.float64]
    x_p_m: NDArray[np.float64]
    strain: NDArray[np.float64]
    rig: SimulatedRig
    rupture_seq: int | None = None
    """the tick at which the rupture detector fired (None: it did not, or there was none)"""


def run_program(
    program: Program,
    fibril: RealisticFibrilParams,
    *,
    sensors: SensorParams = NO_NOISE,
    settings: ControllerSettings | None = None,
    seed: int = 0,
    separate_zoh_estimator: bool = False,
    rupture: RuptureDetector | None = None,
) -> Run:
    """Run `program` on the twin with `fibril` under `settings` (default `tracking_settings`), offline.

    `separate_zoh_estimator` builds the MEC with eq. 9 ZOH-discretised on its own
    (`controller.stability.separate_zoh_estimator`) in place of the law's exact inverse of the
    feed-forward, to show on the twin what that inverse prevents. With a `rupture` detector the run
    stops at the tick it fires, as the console's loop does (that tick is the record's last).
    """
    params = sample_twin_params(fibril.diameter_m, fibril.length_m, **fibril.model_dump(exclude={"diameter_m", "length_m"}))
    params = params.model_copy(update={"sensors": sensors, "seed": seed})
    rig = SimulatedRig(params)
    rig.open()
    settings = settings or tracking_settings(fibril)
    with patch.object(laws, "discretise_estimator", _separate_estimator) if separate_zoh_estimator else nullcontext():
        controller = build_controller(settings, rig.period_s, rig.limits.x_min_m, rig.limits.x_max_m)
    n = int(round(program.duration_s / rig.period_s))
    loop = ClosedLoop(rig, controller, program, Ring(n + 1), StrainReference(fibril.length_m, KC_N_PER_M),
                      rupture=rupture)
    rows = run_offline(loop)
    return Run(
        t_s=column(rows, "t_s"), f_n=column(rows, "f_n"), f_cmd_n=column(rows, "f_cmd_n"),
        x_p_m=column(rows, "x_p_m"), strain=column(rows, "strain"), rig=rig,
        rupture_seq=rows.shape[0] - 1 if loop.stop_code == RUPTURE else None,
    )


def add_sample(console: "Console", length_um: float = 50.0) -> int:
    """A new 200 nm sample of this length in the console's database (a unique label); its id."""
    import time

    from app.storage.models import Sample

    assert console.sessions is not None
    with console.sessions() as s:
        sample = Sample(label=f"S-{time.monotonic_ns()}", length_m=length_um * 1e-6, diameter_m=200e-9)
        s.add(sample)
        s.commit()
        return sample.id
