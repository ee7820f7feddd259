"""The three force controllers of the paper (Sec. III): FB only, 2-DOF, and 2-DOF with MEC.

All three share one interface: `reset(x_p0, f0)` fixes the zero reference (the piezo position
and force at the start of a test), `step(f_cmd, f_res, x_p_res)` takes this tick's force
command and measurements [N, m] and returns the piezo position command [m]. The internals of
the last step (`x_ff`, `x_fb`, `f_cmp`, `f_hat`) stay readable as attributes for logging.

The model inside works in deviations from the reference, so a test may start from any preload
and piezo position:

    x_p^cmd = x_p0 + x_ff + x_fb                                           (eq. 4)
    x_ff    = (1/K_c^nom + G_f^nom) (f_cmd − f0 + f_cmp)                   (eq. 5–7)
    f_cmp   = f_hat − (f_res − f0)                                         (eq. 8)
    f_hat   = K_c^nom / (1 + K_c^nom G_f^nom) (x_p_res − x_p0)             (eq. 9)
    x_fb    = C_FB (f_cmd − f_res)                                         (eq. 10)

"FB only" keeps eq. 10 alone; "2-DOF" drops the MEC (f_cmp = 0).
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from .lti import DiscreteSS, Filter2, inverse, zoh
from .params import ControllerKind, ControllerSettings, NominalModel
from .pi import PI
from .robust import AutoController


def feedforward_tf(nom: NominalModel) -> tuple[list[float], list[float]]:
    """(num, den) of the FF inverse model 1/K_c + G_f = (M s² + D s + K + K_c) / (K_c (M s² + D s + K)), [m/N]."""
    m, d, k, kc = nom.mf_kg, nom.df_ns_per_m, nom.kf_n_per_m, nom.kc_n_per_m
    return [m, d, k + kc], [kc * m, kc * d, kc * k]


def estimator_tf(nom: NominalModel) -> tuple[list[float], list[float]]:
    """(num, den) of the force estimator K_c / (1 + K_c G_f) = K_c (M s² + D s + K) / (M s² + D s + K + K_c), [N/m]."""
    m, d, k, kc = nom.mf_kg, nom.df_ns_per_m, nom.kf_n_per_m, nom.kc_n_per_m
    return [kc * m, kc * d, kc * k], [m, d, k + kc]


def discretise_feedforward(nom: NominalModel, period_s: float) -> DiscreteSS:
    """ZOH discretisation of the FF inverse model (eq. 5–7)."""
    return zoh(*feedforward_tf(nom), period_s)


def discretise_estimator(nom: NominalModel, period_s: float) -> DiscreteSS:
    """Force estimator of eq. 9 as the exact inverse of the discretised feed-forward (FF_d · Est_d ≡ 1).

    In continuous time eq. 9 is the inverse of eq. 5–7, and the MEC's promise (eq. 17–18) rests
    on that identity. Discretising the two filters separately breaks it by up to ~8 % at 1–10 Hz
    for a soft fibril, enough to make the MEC loop unstable on a sample whose nominal stiffness
    is a few hundredths of a N/m; inverting the ZOH feed-forward keeps it exact. Its poles are
    the discrete zeros of the feed-forward, close to exp(p·T_s) of eq. 9's continuous poles.
    """
    return inverse(discretise_feedforward(nom, period_s))


class ControllerDesignError(ValueError):
    """The nominal model gives filters the loop cannot run: coefficients not finite, or a pole outside the unit circle."""


# A pole this far outside the unit circle is numerical rounding of a marginal one (a pure damper's
# integrator in the feed-forward), not growth: 1e-9 per tick is 1e-3 after a 1000 s test at 1 kHz.
_MARGINAL = 1e-9


def check_filter(ss: DiscreteSS, name: str) -> None:
    """Raise ControllerDesignError if `ss` has non-finite coefficients or an unstable pole (|z| > 1)."""
    parts = (ss.a, ss.b, ss.c, np.asarray([ss.d]))
    if not all(np.all(np.isfinite(p)) for p in parts):
        raise ControllerDesignError(f"the {name} of this nominal model has coefficients that are not finite numbers "
                                    f"at T = {ss.period_s * 1e3:g} ms (a parameter at an extreme the "
                                    "discretisation cannot resolve)")
    if ss.a.shape[0]:
        radius = float(np.max(np.abs(ss.poles)))
        if radius > 1.0 + _MARGINAL:
            raise ControllerDesignError(f"the {name} of this nominal model is unstable at T = {ss.period_s * 1e3:g} ms "
                                        f"(pole at |z| = {radius:.4g}); it would diverge within the test")


class ForceController(Protocol):
    """What the loop needs from a force controller."""

    kind: ControllerKind
    x_ff: float
    x_fb: float
    f_cmp: float
    f_hat: float
    use_mec: bool
    """True when `f_cmp` is the MEC's modelling-error estimate (the rupture detector then watches it)."""
    refused: str | None
    """Set when the controller asks the loop to end the run (an untrusted identification), with the reason."""

    def reset(self, x_p0: float, f0: float) -> None: ...

    def step(self, f_cmd: float, f_res: float, x_p_res: float) -> float: ...

    def report(self) -> dict[str, Any] | None:
        """What the run stores about the controller at its end (the nominal in use, an identification); None: nothing."""


class TwoDofController:
    """2-DOF force controller; with `mec=True` it adds the modeling error compensator."""

    __slots__ = (
        "kind", "settings", "period_s", "x_min", "x_max", "use_ff", "use_mec", "pi", "ff", "estimator",
        "x_p0", "f0", "x_ff", "x_fb", "f_cmp", "f_hat", "_feedforward", "_estimate", "_feedback",
    )

    def __init__(
        self,
        settings: ControllerSettings,
        period_s: float,
        x_min_m: float,
        x_max_m: float,
    ) -> None:
        if not x_min_m < x_max_m:
            raise ValueError("x_min_m must be below x_max_m")
        self.kind = settings.kind
        self.settings = settings
        self.period_s = period_s
        self.x_min = x_min_m
        self.x_max = x_max_m
        self.use_ff = settings.kind is not ControllerKind.FB
        self.use_mec = settings.kind is ControllerKind.TWO_DOF_MEC
        self.pi = PI(settings.gains.kp_m_per_n, settings.gains.ki_m_per_n_s, period_s)
        try:
            with np.errstate(all="ignore"):  # overflow at an extreme parameter shows as non-finite coefficients below
                ff = discretise_feedforward(settings.nominal, period_s)
                estimator = discretise_estimator(settings.nominal, period_s)
        except ValueError as exc:  # numpy's LinAlgError is one
            raise ControllerDesignError(f"this nominal model cannot be discretised at T = {period_s * 1e3:g} ms ({exc})") from exc
        if self.use_ff:
            check_filter(ff, "feed-forward (eq. 5–7)")
        if self.use_mec:
            check_filter(estimator, "MEC force estimator (eq. 9, the inverse of the discretised feed-forward)")
        self.ff = Filter2(ff)
        self.estimator = Filter2(estimator)
        # Bound once: the loop calls these every tick.
        self._feedforward = self.ff.step
        self._estimate = self.estimator.step
        self._feedback = self.pi.step
        self.x_p0 = 0.0
        self.f0 = 0.0
        self.x_ff = 0.0
        self.x_fb = 0.0
        self.f_cmp = 0.0
        self.f_hat = 0.0

    def reset(self, x_p0: float, f0: float) -> None:
        """Start a test from rest at piezo position x_p0 [m] and force f0 [N]."""
        self.x_p0 = x_p0
        self.f0 = f0
        self.pi.reset()
        self.ff.reset()
        self.estimator.reset()
        self.x_ff = self.x_fb = self.f_cmp = self.f_hat = 0.0

    refused: str | None = None  # the paper's laws never refuse a run

    def report(self) -> dict[str, Any] | None:
        """Nothing beyond the settings the run stores already."""
        return None

    def step(self, f_cmd: float, f_res: float, x_p_res: float) -> float:
        """Piezo position command [m] for this tick."""
        x_p0 = self.x_p0
        if self.use_mec:
            f0 = self.f0
            self.f_hat = f_hat = self._estimate(x_p_res - x_p0)
            self.f_cmp = f_cmp = f_hat - (f_res - f0)
            x_ff = self._feedforward(f_cmd - f0 + f_cmp)
        elif self.use_ff:
            x_ff = self._feedforward(f_cmd - self.f0)
        else:
            x_ff = 0.0
        base = x_p0 + x_ff
        x_min = self.x_min
        x_max = self.x_max
        self.x_fb = x_fb = self._feedback(f_cmd - f_res, x_min - base, x_max - base)
        self.x_ff = x_ff
        x = base + x_fb
        # The PI clamp already keeps x in range unless x_ff alone leaves it.
        if x > x_max:
            return x_max
        if x < x_min:
            return x_min
        return x


def build_controller(
    settings: ControllerSettings, period_s: float, x_min_m: float, x_max_m: float
) -> TwoDofController | AutoController:
    """The controller `settings.kind` names: one of the paper's three, or the robust `auto`."""
    if settings.kind is ControllerKind.AUTO:
        return AutoController(settings, period_s, x_min_m, x_max_m)
    return TwoDofController(settings, period_s, x_min_m, x_max_m)
