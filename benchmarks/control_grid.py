"""Force-control grid: every controller on a grid of realistic fibril twins, one force step each.

What it measures. For each twin of the grid (diameter d × initial length L0 × linear modulus E ×
cantilever K_c, `app.simulation.fibril_twin`) and each controller row

    fb             FB only, nominal = the sample's geometry at 300 MPa ("sample")
    2dof           2-DOF w/o MEC, nominal "sample"
    2dof-mec       2-DOF w/ MEC, nominal "sample"
    2dof-mec/paper 2-DOF w/ MEC, the paper's Table 1 nominal ("paper")
    auto           the robust default: prior at the top of the E range, identified by its probe

it runs `fibril_experiment` (preload at the end of the toe, a step of 2 % strain at 0.5 s, the
twin at rest at the preload; `--after-s` seconds after the step, 5 s by default) and `simulate`,
and takes the raw-force step metrics of `controller.step_metrics`. Per controller row it prints
and writes to JSON:

- built %: the controller could be built; refused % = the rest (building it raised
  `ControllerDesignError`: the paper's MEC on a nominal whose force estimator is unstable);
- admitted %: built, and the console's admission check admits it (`controller.prediction.admit`
  called as the run manager calls it: the step predicted on a spring over the sample's
  stiffness at E 30–3000 MPa with the calibrated K_c, refused if unstable or above 10 %
  overshoot; without that module every controller that could be built counts as admitted);
- settled %: `settling_time_s` is not None (the last exit from |f − r| ≤ max(5 % of the step,
  3σ of the force noise) is before the last 10 % of the record);
- OS>10 %: share of the runs whose raw overshoot (peak above the command, in % of the commanded
  step) exceeds 10 %; median and max raw overshoot;
- median and p95 settling time over the settled runs;
- adm.unstable %: admitted, never settles, and the force error at the end exceeds the commanded
  step: max |f − r| over the record's last 10 % (the ticks of the final value) > |Δr|, or the
  force is not finite. This is the simplest honest reading of "does not hold the force"; it
  counts a loop that oscillates or diverges, one pinned at the piezo's travel limit, and one so
  slow that a drift of the fibril (creep, relaxation) carries the force more than a step away.
  Each such run (admitted or not) is labelled, from the same last 10 %: "oscillating" (the
  force's peak-to-peak exceeds the step), else "at travel limit" (the piezo command sits at a
  limit), else "drifting";
- for auto: trusted %, the share of cases whose identification was trusted.

Every controller that can be built is run, admitted or not: settled, overshoot and settling are
the controller's own figures over all its built runs (as in the README's table), and under the
table a line per row checks the admission against the twin (rejected runs that settled with at
most 10 % overshoot; admitted runs that did not settle or overshot more). Percentages are of
all cases of the grid unless said otherwise.

With noise the band is 3σ = 9 nN for every step below 180 nN, and a step smaller than its band
"settles" at once whatever the loop does, with a raw overshoot that is mostly noise (hundreds of
% of a 1 nN step). Such cases are counted in the JSON (`step_inside_band`) and, under the
table, the settled share, the raw overshoot and the settling times are also given over the
other cases; the worst-case lists put them last.

Below the table: per row whether the raw overshoot is ≤ 5 % in every settled case (with the
worst case), the 5 worst built runs per row (unsettled first, by the final error; then by
max(overshoot / 5 %, settling / 100 ms)) with a `fibril simulate` command that re-runs each,
and the goal check for auto (noise-free: 100 % admitted, ≥ 99 % settled, raw overshoot ≤ 5 %
in every settled case, median settling ≤ 30 ms, p95 ≤ 100 ms; with `--noise`: ≥ 95 % settled in
the noise-aware band).

Without `--noise` the twin has no sensor noise and no ADC (`fibril_twin(noise=False)`);
`fibril simulate --noise-nN 0` turns off the force noise only (it keeps the ADC and the position
noise), so its figures for a noise-free case may differ for the smallest steps.

    .venv/bin/python benchmarks/control_grid.py                 # 225 cases, noise-free
    .venv/bin/python benchmarks/control_grid.py --noise         # the same with the twin's sensor noise
    .venv/bin/python benchmarks/control_grid.py --quick         # the 16 corners (smoke run)
    .venv/bin/python benchmarks/control_grid.py --full          # 625 cases (5 values of E and K_c)
    options: --after-s S (5), --seed N (0), --workers N (2), --only ROW[,ROW...], --json OUT

Runs the cases in a process pool of `--workers` processes (2 by default). The realistic twin
runs in Python (the compiled engine applies to the paper's plant only): about 0.2–0.5 s per
case of 5.5 s at 1 kHz; the admission check costs ~0.5 s per distinct sample and controller
(it does not see E or the noise: 375 checks on the default grid). The default grid takes about
3 minutes on two idle cores (up to 8 on a loaded machine), `--full` roughly 2.5 times that.
"""

from __future__ import annotations

import argparse
import datetime
import importlib
import json
import math
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from itertools import product
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from app.simulation import Nominal, StepExperiment, fibril_experiment, fibril_twin, simulate  # noqa: E402
from controller import ControllerDesignError, ControllerKind  # noqa: E402

# -- optional admission check --------------------------------------------------------------------
# The console admits a run as `RunManager._check_controller` does: `admit` of controller.prediction
# on the planned settings, over the fibril stiffness of the sample's geometry on the console's E
# range (`SafetyDefaults.modulus_range_pa`) with the calibrated K_c, refusing a predicted
# instability or an overshoot above `SafetyDefaults.overshoot_limit_pct`. Without that module,
# "admitted" = the controller could be built.
_ADMISSION_MODULE = "controller.prediction"


def _load_admission() -> Callable[[StepExperiment], tuple[bool, str, float | None]] | None:
    """The console's admission of an experiment: (admitted, message, worst predicted overshoot %); None if absent."""
    try:
        admit = importlib.import_module(_ADMISSION_MODULE).admit
    except ModuleNotFoundError as exc:
        if exc.name != _ADMISSION_MODULE:
            raise  # the module exists but fails to import: say so rather than admit everything
        return None
    from app.control_plan import with_probe
    from app.runs.manager import SafetyDefaults
    from controller.stability import fibril_stiffness_n_per_m

    safety = SafetyDefaults()

    def admission(exp: StepExperiment) -> tuple[bool, str, float | None]:
        twin, (e_lo, e_hi) = exp.twin_params(), safety.modulus_range_pa
        d, length = twin.realistic.diameter_m, twin.realistic.length_m
        try:
            rep = admit(with_probe(exp.controller_settings(), exp.program()), fibril_stiffness_n_per_m(d, length, e_lo),
                        fibril_stiffness_n_per_m(d, length, e_hi), twin.kc_n_per_m, twin.period_s,
                        overshoot_limit_pct=safety.overshoot_limit_pct)
        except ValueError as exc:  # the run manager refuses a controller its check cannot evaluate
            return False, f"the stability check cannot evaluate this controller: {exc}", None
        return bool(rep.admitted), str(rep.message), rep.worst_overshoot_pct

    return admission


_admission = _load_admission()
ADMISSION_SOURCE = f"{_ADMISSION_MODULE}.admit" if _admission is not None else "buildable (no admission check found)"
# -- end of the optional admission check ---------------------------------------------------------


ROWS: dict[str, tuple[ControllerKind, Nominal]] = {
    "fb": (ControllerKind.FB, "sample"),
    "2dof": (ControllerKind.TWO_DOF, "sample"),
    "2dof-mec": (ControllerKind.TWO_DOF_MEC, "sample"),
    "2dof-mec/paper": (ControllerKind.TWO_DOF_MEC, "paper"),
    "auto": (ControllerKind.AUTO, "sample"),
}
"""Controller rows of the table: (kind, nominal of a paper controller; auto plans its own)."""

DIAMETERS_NM = (50.0, 100.0, 200.0, 350.0, 500.0)
LENGTHS_UM = (10.0, 30.0, 100.0, 300.0, 1000.0)
MODULI_MPA = (30.0, 300.0, 3000.0)
KCS_N_PER_M = (0.5, 5.0, 50.0)
MODULI_FULL_MPA = (30.0, 100.0, 300.0, 1000.0, 3000.0)
KCS_FULL_N_PER_M = (0.5, 1.6, 5.0, 16.0, 50.0)

STEP_AT_S = 0.5
"""Time of the step [s]; auto's probe needs ~0.35 s of preload hold before it."""

GOAL_OVERSHOOT_PCT = 5.0
GOAL_MEDIAN_SETTLE_S = 0.030
GOAL_P95_SETTLE_S = 0.100


@dataclass(frozen=True)
class Case:
    """One twin of the grid and one controller row."""

    d_nm: float
    l_um: float
    e_mpa: float
    kc_n_per_m: float
    row: str
    noise: bool
    after_s: float
    seed: int

    def label(self) -> str:
        return f"d={self.d_nm:g} nm L0={self.l_um:g} µm E={self.e_mpa:g} MPa Kc={self.kc_n_per_m:g} N/m"

    def cli(self) -> str:
        """The `fibril simulate` command that re-runs this case."""
        kind, nominal = ROWS[self.row]
        cmd = (f"fibril simulate --twin realistic --controller {kind.value} --diameter-nm {self.d_nm:g} "
               f"--length-um {self.l_um:g} --modulus-mpa {self.e_mpa:g} --kc-n-per-m {self.kc_n_per_m:g} "
               f"--step-at {STEP_AT_S:g} --duration {STEP_AT_S + self.after_s:g} --seed {self.seed}")
        if kind is not ControllerKind.AUTO:
            cmd += f" --nominal {nominal}"
        return cmd if self.noise else cmd + " --noise-nN 0"


@dataclass(frozen=True)
class Outcome:
    """What one case gave (SI; None where a figure does not exist)."""

    case: Case
    status: str
    """"ran", "refused" (ControllerDesignError) or "error" (any other exception)."""
    admitted: bool
    message: str | None
    admission: str | None = None
    """The admission check's message (None without one)."""
    predicted_overshoot_pct: float | None = None
    """The admission's worst predicted overshoot [%]."""
    step_n: float | None = None
    preload_n: float | None = None
    overshoot_pct: float | None = None
    settling_time_s: float | None = None
    settling_band_n: float | None = None
    steady_state_error_n: float | None = None
    final_error_steps: float | None = None
    """max |f − r| over the record's last 10 %, in steps |Δr|."""
    step_inside_band: bool = False
    """|Δr| ≤ the settling band: the response is inside the band before it moves."""
    unstable: bool = False
    """Never settles and the force error at the end exceeds the step, or the force is not finite (admitted or not)."""
    failure: str | None = None
    """For an unstable run: "oscillating", "at travel limit" or "drifting" (see the module docstring)."""
    trusted: bool | None = None
    ident_reason: str | None = None
    phase: str | None = None
    seconds: float = 0.0

    @property
    def settled(self) -> bool:
        return self.status == "ran" and self.settling_time_s is not None

    def badness(self) -> tuple[int, float]:
        """Sort key, worst last: unsettled (by final error), then settled (by max(overshoot/5 %, settling/100 ms)),
        then the steps inside their band (their overshoot is the noise's)."""
        if not self.settled:
            fe = self.final_error_steps
            return 1, math.inf if fe is None or not math.isfinite(fe) else fe
        os_ = self.overshoot_pct or 0.0
        return -1 if self.step_inside_band else 0, max(os_ / GOAL_OVERSHOOT_PCT, (self.settling_time_s or 0.0) / GOAL_P95_SETTLE_S)

    def figure(self) -> str:
        if self.status != "ran":
            return f"{self.status}: {self.message}"
        st = "never settles" if self.settling_time_s is None else f"settles in {self.settling_time_s * 1e3:.0f} ms"
        if self.unstable:
            st += f" (unstable: {self.failure})"
        fig = (f"raw OS {_f(self.overshoot_pct, '.1f')} %, {st}, max error at the end {_f(self.final_error_steps, '.3g')} step, "
               f"step {_f(self.step_n, '.3g', 1e9)} nN, band ±{_f(self.settling_band_n, '.3g', 1e9)} nN")
        if _admission is not None:
            fig += ", admitted" if self.admitted else ", rejected by the admission"
        if self.trusted is not None:
            fig += ", identification " + ("trusted" if self.trusted else f"NOT trusted ({self.ident_reason})")
        return fig


def _f(v: float | None, spec: str, scale: float = 1.0) -> str:
    return "—" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v * scale, spec)


Verdict = tuple[bool, str | None, float | None]
"""(admitted, the admission's message, its worst predicted overshoot [%])."""


def experiment(case: Case) -> StepExperiment:
    """The step experiment of one case."""
    kind, nominal = ROWS[case.row]
    twin = fibril_twin(case.d_nm * 1e-9, case.l_um * 1e-6, case.e_mpa * 1e6, case.kc_n_per_m, noise=case.noise)
    return fibril_experiment(kind, twin, nominal=nominal, step_at_s=STEP_AT_S, duration_s=STEP_AT_S + case.after_s,
                             seed=case.seed)


def admission_key(exp: StepExperiment) -> str:
    """Everything the admission sees: the controller settings and the sample (geometry, K_c), not the true E."""
    fib = exp.twin.realistic
    return json.dumps([exp.controller_settings().model_dump(mode="json"), fib.diameter_m, fib.length_m,
                       exp.twin.kc_n_per_m, exp.twin.period_s, exp.step_at_s, exp.duration_s], sort_keys=True)


def admit_case(case: Case) -> Verdict:
    """The console's verdict on one case (in a worker process); a controller that cannot be built is not admitted."""
    if _admission is None:
        return True, None, None
    try:
        return _admission(experiment(case))
    except ControllerDesignError as exc:
        return False, f"cannot be built: {exc}", None


def run_case(case: Case, verdict: Verdict) -> Outcome:
    """Build and run one case (in a worker process), with the admission's verdict on it."""
    kind, _ = ROWS[case.row]
    t0 = time.perf_counter()
    admitted, adm_msg, adm_os = verdict
    try:
        exp = experiment(case)
        res = simulate(exp)
    except ControllerDesignError as exc:
        return Outcome(case, "refused", False, str(exc), seconds=time.perf_counter() - t0)
    except Exception as exc:  # a benchmark reports a failing case and goes on
        return Outcome(case, "error", False, f"{type(exc).__name__}: {exc}", seconds=time.perf_counter() - t0)
    m = res.metrics
    t, f, r, xc = (res.column(c) for c in ("t_s", "f_n", "f_cmd_n", "x_p_cmd_m"))
    post = t >= STEP_AT_S
    tail = np.arange(len(t))[post][-max(1, int(post.sum()) // 10):]  # the ticks of step_metrics' final value
    step = abs(m.step_n)
    finite = bool(np.all(np.isfinite(f)))
    fe = float(np.max(np.abs(f[tail] - r[tail]))) / step if step and finite else math.inf
    unstable = (m.settling_time_s is None and fe > 1.0) or not finite
    failure = None
    if unstable:
        lim = exp.twin_params().limits
        if not finite or float(np.ptp(f[tail])) > step:
            failure = "oscillating"
        elif np.any(xc[tail] >= lim.x_max_m - 1e-12) or np.any(xc[tail] <= lim.x_min_m + 1e-12):
            failure = "at travel limit"
        else:
            failure = "drifting"
    rep = res.controller_report or {}
    ident = rep.get("identification") or {}
    return Outcome(
        case, "ran", admitted, None, admission=adm_msg, predicted_overshoot_pct=adm_os, step_n=m.step_n, preload_n=exp.preload_n, overshoot_pct=m.overshoot_pct,
        settling_time_s=m.settling_time_s, settling_band_n=m.settling_band_n, steady_state_error_n=m.steady_state_error_n,
        final_error_steps=fe, step_inside_band=step <= m.settling_band_n, unstable=unstable, failure=failure,
        trusted=None if kind is not ControllerKind.AUTO else bool(ident.get("trusted", False)),
        ident_reason=(ident.get("reason") or None) if ident else ("no identification" if kind is ControllerKind.AUTO else None),
        phase=rep.get("phase"), seconds=time.perf_counter() - t0,
    )


def grid(full: bool, quick: bool) -> list[tuple[float, float, float, float]]:
    """(d [nm], L0 [µm], E [MPa], K_c [N/m]) of the cases."""
    if quick:
        return list(product((DIAMETERS_NM[0], DIAMETERS_NM[-1]), (LENGTHS_UM[0], LENGTHS_UM[-1]),
                            (MODULI_MPA[0], MODULI_MPA[-1]), (KCS_N_PER_M[0], KCS_N_PER_M[-1])))
    if full:
        return list(product(DIAMETERS_NM, LENGTHS_UM, MODULI_FULL_MPA, KCS_FULL_N_PER_M))
    return list(product(DIAMETERS_NM, LENGTHS_UM, MODULI_MPA, KCS_N_PER_M))


def _pct(n: int, total: int) -> float | None:
    return 100.0 * n / total if total else None


def summarise(outs: Sequence[Outcome]) -> dict[str, Any]:
    """The table row of one controller row (percentages of all its cases unless named otherwise)."""
    n = len(outs)
    built = [o for o in outs if o.status == "ran"]
    adm = [o for o in built if o.admitted]
    rejected = [o for o in built if not o.admitted]
    settled = [o for o in built if o.settled]
    os_ = [o.overshoot_pct for o in built if o.overshoot_pct is not None]
    ts = sorted(o.settling_time_s for o in settled if o.settling_time_s is not None)
    worst_os = max(settled, key=lambda o: o.overshoot_pct or 0.0, default=None)
    auto = [o for o in outs if o.trusted is not None]
    resolved = [o for o in built if not o.step_inside_band]
    res_os = [o.overshoot_pct for o in resolved if o.overshoot_pct is not None]
    res_ts = sorted(o.settling_time_s for o in resolved if o.settling_time_s is not None)
    failures = ("oscillating", "at travel limit", "drifting")
    return {
        "cases": n,
        "built_pct": _pct(len(built), n),
        "refused_pct": _pct(sum(o.status == "refused" for o in outs), n),
        "admitted_pct": _pct(len(adm), n),
        "errors": sum(o.status == "error" for o in outs),
        "admission_check": {
            "rejected_but_fine_on_twin": sum(o.settled and (o.overshoot_pct or 0.0) <= 10.0 for o in rejected),
            "admitted_but_failed_on_twin": sum(not o.settled or (o.overshoot_pct or 0.0) > 10.0 for o in adm),
        },
        "settled_pct": _pct(len(settled), n),
        "settled_admitted_pct": _pct(sum(o.settled for o in adm), n),
        "overshoot_gt10_pct_of_built": _pct(sum(v > 10.0 for v in os_), len(os_)),
        "overshoot_median_pct": statistics.median(os_) if os_ else None,
        "overshoot_max_pct": max(os_) if os_ else None,
        "settling_median_s": statistics.median(ts) if ts else None,
        "settling_p95_s": float(np.percentile(ts, 95)) if ts else None,
        "admitted_unstable_pct": _pct(sum(o.unstable for o in adm), n),
        "unstable_pct": _pct(sum(o.unstable for o in built), n),
        "unstable_by_failure": {k: sum(o.failure == k for o in built) for k in failures if any(o.failure == k for o in built)},
        "trusted_pct": _pct(sum(bool(o.trusted) for o in auto), len(auto)) if auto else None,
        "overshoot_le5_every_settled": (worst_os is None or (worst_os.overshoot_pct or 0.0) <= GOAL_OVERSHOOT_PCT),
        "worst_settled_overshoot": None if worst_os is None else {
            "case": asdict(worst_os.case), "overshoot_pct": worst_os.overshoot_pct},
        "step_inside_band": len(built) - len(resolved),
        "steps_beyond_band": {
            "runs": len(resolved),
            "settled_pct": _pct(sum(o.settled for o in resolved), len(resolved)),
            "overshoot_gt5_pct": _pct(sum(v > 5.0 for v in res_os), len(res_os)),
            "overshoot_gt10_pct": _pct(sum(v > 10.0 for v in res_os), len(res_os)),
            "overshoot_median_pct": statistics.median(res_os) if res_os else None,
            "overshoot_max_pct": max(res_os) if res_os else None,
            "settling_median_s": statistics.median(res_ts) if res_ts else None,
            "settling_p95_s": float(np.percentile(res_ts, 95)) if res_ts else None,
        },
        "case_seconds_mean": statistics.fmean(o.seconds for o in outs) if outs else None,
    }


def print_table(summary: dict[str, dict[str, Any]]) -> None:
    head = (f"{'controller':<15}{'cases':>6}{'built':>7}{'admit':>7}{'settl':>7}{'OS>10':>7}{'OS med':>8}{'OS max':>9}"
            f"{'ts med':>8}{'ts p95':>8}{'adm.unst':>9}{'trust':>7}  OS≤5% every settled")
    units = (f"{'':<15}{'':>6}{'[%]':>7}{'[%]':>7}{'[%]':>7}{'[%]':>7}{'[%]':>8}{'[%]':>9}{'[ms]':>8}{'[ms]':>8}"
             f"{'[%]':>9}{'[%]':>7}")
    print(head)
    print(units)
    for row, s in summary.items():
        print(f"{row:<15}{s['cases']:>6}{_f(s['built_pct'], '.1f'):>7}{_f(s['admitted_pct'], '.1f'):>7}"
              f"{_f(s['settled_pct'], '.1f'):>7}{_f(s['overshoot_gt10_pct_of_built'], '.1f'):>7}"
              f"{_f(s['overshoot_median_pct'], '.2f'):>8}{_f(s['overshoot_max_pct'], '.4g'):>9}"
              f"{_f(s['settling_median_s'], '.0f', 1e3):>8}{_f(s['settling_p95_s'], '.0f', 1e3):>8}"
              f"{_f(s['admitted_unstable_pct'], '.1f'):>9}{_f(s['trusted_pct'], '.1f'):>7}"
              f"  {'yes' if s['overshoot_le5_every_settled'] else 'no'}")
    print("(built: the rest was refused, ControllerDesignError; admit: the console's admission check; settl: of all cases;\n"
          " OS>10, OS med/max: of the built runs; ts: of the settled runs; adm.unst: admitted and unstable, of all cases)")


def goal_lines(s: dict[str, Any], noise: bool) -> list[str]:
    """The issue's goal check for auto, each PASS/FAIL with its figure."""
    def line(ok: bool, text: str) -> str:
        return f"  {'PASS' if ok else 'FAIL'}  {text}"

    if noise:
        return [line((s["settled_pct"] or 0.0) >= 95.0, f"with noise: settled in the noise-aware band {s['settled_pct']:.1f} % (goal ≥ 95 %)")]
    worst = s["worst_settled_overshoot"]
    worst_txt = "" if worst is None else (f"; worst {worst['overshoot_pct']:.2f} % at "
                                          f"{Case(**worst['case']).label()}")
    med, p95 = s["settling_median_s"], s["settling_p95_s"]
    return [
        line((s["admitted_pct"] or 0.0) >= 100.0, f"noise-free: admitted {s['admitted_pct']:.1f} % (goal 100 %)"),
        line((s["settled_pct"] or 0.0) >= 99.0, f"noise-free: settled {s['settled_pct']:.1f} % (goal ≥ 99 %)"),
        line(bool(s["overshoot_le5_every_settled"]), f"noise-free: raw overshoot ≤ 5 % in every settled case{worst_txt}"),
        line(med is not None and med <= GOAL_MEDIAN_SETTLE_S, f"noise-free: median settling {_f(med, '.1f', 1e3)} ms (goal ≤ 30 ms)"),
        line(p95 is not None and p95 <= GOAL_P95_SETTLE_S, f"noise-free: p95 settling {_f(p95, '.1f', 1e3)} ms (goal ≤ 100 ms)"),
    ]


def _git_commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _git_dirty() -> list[str]:
    """Files of the console's code (app, controller, hardware) that differ from the commit."""
    try:
        out = subprocess.run(["git", "status", "--porcelain", "--", "app", "controller", "hardware"], cwd=ROOT,
                             capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return []
    return [ln[3:] for ln in out.splitlines() if ln.strip()]


def run_all(cases: Sequence[Case], workers: int, progress: Callable[[int, int], None]) -> tuple[list[Outcome], int, float]:
    """Every case in a pool of `workers` processes, in the order given.

    The admission sees the sample (geometry, calibrated K_c) and the controller, not the fibril's
    true modulus or the noise, so it is evaluated once per distinct input first (a third of the
    cases on the default grid), then every case runs with its verdict. Returns the outcomes, the
    number of distinct admission checks and their wall time [s].
    """
    keys = [admission_key(experiment(c)) for c in cases]
    first = {k: c for k, c in zip(keys, cases)}
    outs: list[Outcome] = []
    with ProcessPoolExecutor(max_workers=workers) as pool:
        t0 = time.perf_counter()
        verdicts = dict(zip(first, pool.map(admit_case, first.values(), chunksize=2)))
        adm_wall = time.perf_counter() - t0
        for i, out in enumerate(pool.map(run_case, cases, [verdicts[k] for k in keys], chunksize=4), 1):
            outs.append(out)
            progress(i, len(cases))
    return outs, len(first), adm_wall


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="Every controller on a grid of realistic fibril twins: admitted, settled, "
                                            "raw overshoot and settling time per controller.")
    size = p.add_mutually_exclusive_group()
    size.add_argument("--full", action="store_true", help="5×5×5×5 grid (E and K_c at 5 values each): 625 cases")
    size.add_argument("--quick", action="store_true", help="the 2^4 corners of the grid only (smoke run)")
    p.add_argument("--noise", action="store_true", help="the twin's sensor noise and ADC on (default: noise-free)")
    p.add_argument("--seed", type=int, default=0, help="noise seed (default 0)")
    p.add_argument("--after-s", type=float, default=5.0, metavar="S", help="record length after the step [s] (default 5)")
    p.add_argument("--workers", type=int, default=2, metavar="N", help="worker processes (default 2)")
    p.add_argument("--only", metavar="ROWS", help=f"comma-separated controller rows (default all: {','.join(ROWS)})")
    p.add_argument("--worst", type=int, default=5, metavar="N", help="worst cases printed per controller (default 5)")
    p.add_argument("--json", metavar="OUT", type=Path, default=ROOT / "benchmarks" / "control_grid.json",
                   help="write the summary and every case here (default benchmarks/control_grid.json)")
    args = p.parse_args(argv)
    rows = list(ROWS) if not args.only else [r.strip() for r in args.only.split(",")]
    unknown = [r for r in rows if r not in ROWS]
    if unknown:
        p.error(f"unknown controller rows {unknown}; choose from {list(ROWS)}")
    if args.after_s <= 0:
        p.error("--after-s must be > 0")

    twins = grid(args.full, args.quick)
    commit, dirty = _git_commit(), _git_dirty()
    cases = [Case(d, L, E, kc, row, args.noise, args.after_s, args.seed) for row in rows for (d, L, E, kc) in twins]
    print(f"control grid: {len(twins)} twins × {len(rows)} controllers, {'with' if args.noise else 'no'} sensor noise"
          f"{f' (seed {args.seed})' if args.noise else ''}, step 2 % strain at {STEP_AT_S:g} s from the end of the toe, "
          f"{args.after_s:g} s after it; admission: {ADMISSION_SOURCE}; {args.workers} workers; commit {commit}"
          + (f" with uncommitted changes in {', '.join(dirty)}" if dirty else ""))
    sys.stdout.flush()

    last = [0.0]

    def progress(i: int, n: int) -> None:
        now = time.perf_counter()
        if now - last[0] > 15 or i == n:
            last[0] = now
            print(f"  {i}/{n} cases, {now - t0:.0f} s", file=sys.stderr, flush=True)

    t0 = time.perf_counter()
    outs, n_checks, adm_wall = run_all(cases, args.workers, progress)
    wall = time.perf_counter() - t0

    by_row = {r: [o for o in outs if o.case.row == r] for r in rows}
    summary = {r: summarise(os_) for r, os_ in by_row.items()}
    print()
    print_table(summary)
    print()
    for r, s in summary.items():
        w = s["worst_settled_overshoot"]
        txt = "no settled case" if w is None else f"worst {w['overshoot_pct']:.2f} % at {Case(**w['case']).label()}"
        print(f"{r}: raw overshoot ≤ 5 % in every settled case: {'yes' if s['overshoot_le5_every_settled'] else 'no'} ({txt})")
        if s["step_inside_band"]:
            b = s["steps_beyond_band"]
            print(f"{r}: {s['step_inside_band']} run(s) with the step inside the settling band (settled at once); "
                  f"of the other {b['runs']}: settled {_f(b['settled_pct'], '.1f')} %, raw OS > 5 % "
                  f"{_f(b['overshoot_gt5_pct'], '.1f')} % / > 10 % {_f(b['overshoot_gt10_pct'], '.1f')} %, "
                  f"median {_f(b['overshoot_median_pct'], '.2f')} %, max {_f(b['overshoot_max_pct'], '.4g')} %; "
                  f"settling median {_f(b['settling_median_s'], '.0f', 1e3)} ms, p95 {_f(b['settling_p95_s'], '.0f', 1e3)} ms")
        if s["unstable_by_failure"]:
            print(f"{r}: unstable runs ({_f(s['unstable_pct'], '.1f')} % of the cases, admitted or not): "
                  + ", ".join(f"{v} {k}" for k, v in s["unstable_by_failure"].items()))
        if _admission is not None:
            a = s["admission_check"]
            print(f"{r}: admission against the twin: settled {_f(s['settled_admitted_pct'], '.1f')} % admitted; "
                  f"{a['rejected_but_fine_on_twin']} rejected run(s) settled with raw OS ≤ 10 %, "
                  f"{a['admitted_but_failed_on_twin']} admitted run(s) did not settle or overshot > 10 %")
        if s["errors"]:
            print(f"{r}: {s['errors']} case(s) raised an error (see the JSON)")
    print()
    for r, os_ in by_row.items():
        ran = [o for o in os_ if o.status != "refused"]
        worst = sorted(ran, key=Outcome.badness, reverse=True)[: args.worst]
        print(f"worst {len(worst)} of {r}:")
        for o in worst:
            print(f"  {o.case.label()}: {o.figure()}")
            print(f"      {o.case.cli()}")
    if "auto" in summary:
        print()
        print(f"goal check (auto, {'with noise' if args.noise else 'noise-free'}):")
        for ln in goal_lines(summary["auto"], args.noise):
            print(ln)
    cpu = sum(o.seconds for o in outs)
    print()
    print(f"wall time {wall:.1f} s for {len(cases)} runs on {args.workers} workers: {n_checks} distinct admission checks "
          f"{adm_wall:.1f} s, then the runs ({cpu:.1f} s of run time); "
          "mean per run: " + ", ".join(f"{r} {s['case_seconds_mean']:.2f} s" for r, s in summary.items()))

    doc = {
        "meta": {
            "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d"),
            "commit": commit, "uncommitted": dirty, "argv": sys.argv, "twins": len(twins), "rows": rows, "noise": args.noise,
            "seed": args.seed, "step_at_s": STEP_AT_S, "after_s": args.after_s, "admission": ADMISSION_SOURCE,
            "workers": args.workers, "wall_s": wall, "cpu_in_runs_s": cpu,
            "admission_checks": n_checks, "admission_wall_s": adm_wall,
        },
        "summary": summary,
        "cases": [{**asdict(o.case), **{k: v for k, v in asdict(o).items() if k != "case"}, "settled": o.settled}
                  for o in outs],
    }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(doc, indent=1, default=_json_default, allow_nan=False) + "\n")
    print(f"wrote {args.json}", flush=True)
    return 0


def _json_default(v: object) -> object:
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    raise TypeError(f"cannot serialise {type(v).__name__}")


if __name__ == "__main__":
    raise SystemExit(main())
