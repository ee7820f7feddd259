"""`fibril simulate`: the paper's step experiment on the twin, offline and as fast as possible."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from pydantic import ValidationError

from controller import ControllerDesignError, ControllerKind, ControllerSettings, NominalModel
from hardware.sim import SensorParams, TwinParams

from ..simulation import (
    CONTROLLER_LABELS,
    PAPER_KINDS,
    SimulationResult,
    StepExperiment,
    fibril_experiment,
    fibril_twin,
    paper_cases,
    run_document,
    simulate,
    write_csv,
)
from ..units import (
    M_PER_NM,
    M_PER_UM,
    MPA_PER_PA,
    MS_PER_S,
    N_PER_NN,
    N_PER_UN,
    NM_PER_M,
    NN_PER_N,
    PA_PER_MPA,
    UM_PER_M,
    UN2_PER_N2,
    UN_PER_N,
)

_CHOICES = [k.value for k in ControllerKind] + ["all"]


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "simulate",
        help="simulate a force step on the twin with the paper's controllers and the robust auto",
        description="Simulate the paper's force step (Sec. IV) on the twin and report step-response metrics.",
    )
    p.add_argument("--controller", choices=_CHOICES, default=None,
                   help="controller to run (default all: the paper's three on the paper twin, all four on the realistic one)")
    p.add_argument("--model-error", type=float, default=None, metavar="E", help="true fibril = nominal × (1 + this) (default 0; Case 2 is 0.2)")
    p.add_argument("--duration", type=float, default=4.0, metavar="S", help="test length [s] (default 4)")
    p.add_argument("--step-at", type=float, default=2.0, metavar="S", help="time of the step [s] (default 2)")
    p.add_argument("--step-uN", type=float, default=None, metavar="F",
                   help="force step [µN] (default 0.5; on the realistic twin a step of 2 %% strain)")
    p.add_argument("--preload-uN", type=float, default=None, metavar="F",
                   help="force before the step; the twin starts at rest there [µN] (default 0; on the realistic twin the end of the toe)")
    p.add_argument("--twin", choices=["paper", "realistic"], default="paper",
                   help="paper: the paper's Kelvin–Voigt fibril (Table 1); realistic: a toe–linear viscoelastic fibril of "
                        "the geometry below (default paper)")
    p.add_argument("--diameter-nm", type=float, default=200.0, metavar="D", help="realistic twin: fibril diameter [nm] (default 200)")
    p.add_argument("--length-um", type=float, default=50.0, metavar="L", help="realistic twin: initial length L0 [µm] (default 50)")
    p.add_argument("--modulus-mpa", type=float, default=300.0, metavar="E",
                   help="realistic twin: the fibril's true linear modulus [MPa] (default 300)")
    p.add_argument("--kc-n-per-m", type=float, default=5.0, metavar="K", help="the true (and calibrated) cantilever K_c [N/m] (default 5)")
    p.add_argument("--nominal", choices=["paper", "sample", "identified"], default=None,
                   help="nominal fibril of the paper's controllers on the realistic twin: Table 1, the geometry at 300 MPa, "
                        "or what auto's probe identifies (default sample); auto always identifies its own")
    p.add_argument("--noise-nN", type=float, default=None, metavar="N",
                   help=f"force sensor noise std [nN] (default: the twin's, {SensorParams().force_noise_n * NN_PER_N:g})")
    p.add_argument("--no-noise", action="store_true",
                   help="realistic twin: no sensor noise and no ADC steps at all (the benchmark's noise-free grid)")
    p.add_argument("--seed", type=int, default=0, metavar="N", help="noise seed (default 0)")
    p.add_argument("--json", action="store_true", help="print one JSON document {\"runs\": [...]} instead of tables")
    p.add_argument("--csv", metavar="FILE", type=Path, help="write every tick of every run to FILE")
    p.add_argument("--plot", metavar="FILE", help="write the Fig. 7/8 pair as a PNG; with --paper a prefix: PREFIX-case1.png, PREFIX-case2.png")
    p.add_argument("--paper", action="store_true", help="run the paper's Case 1 and Case 2 with all three controllers")
    p.add_argument("--engine", choices=["compiled", "python"], default="compiled",
                   help="compiled: the numba kernel (same ticks, faster); python: the console's ClosedLoop.tick (default compiled)")
    p.set_defaults(func=run)


def _experiment(args: argparse.Namespace, model_error: float, kind: ControllerKind = ControllerKind.TWO_DOF_MEC) -> StepExperiment:
    if args.twin == "realistic":
        twin = fibril_twin(args.diameter_nm * M_PER_NM, args.length_um * M_PER_UM, args.modulus_mpa * PA_PER_MPA, args.kc_n_per_m,
                           noise=not args.no_noise)
        if args.noise_nN is not None:
            twin = twin.model_copy(update={"sensors": twin.sensors.model_copy(update={"force_noise_n": args.noise_nN * N_PER_NN})})
        twin = twin.model_copy(update={"seed": args.seed})
        return fibril_experiment(
            kind, twin, nominal=args.nominal or "sample", step_at_s=args.step_at, duration_s=args.duration, seed=args.seed,
            preload_n=None if args.preload_uN is None else args.preload_uN * N_PER_UN,
            step_n=None if args.step_uN is None else args.step_uN * N_PER_UN, engine=args.engine,
        ).model_copy(update={"model_error": model_error})
    return StepExperiment(
        controller=kind,
        model_error=model_error,
        duration_s=args.duration,
        step_at_s=args.step_at,
        step_n=(0.5 if args.step_uN is None else args.step_uN) * N_PER_UN,
        preload_n=(0.0 if args.preload_uN is None else args.preload_uN) * N_PER_UN,
        twin=TwinParams(kc_n_per_m=args.kc_n_per_m),
        settings=ControllerSettings(nominal=NominalModel(kc_n_per_m=args.kc_n_per_m)),
        force_noise_n=None if args.noise_nN is None else args.noise_nN * N_PER_NN,
        seed=args.seed,
        engine=args.engine,
    )


def _fmt(value: float | None, scale: float = 1.0, spec: str = ".3g") -> str:
    if value is None or value != value:
        return "—"
    return format(float(value) * scale, spec)


def _print_tables(title: str, results: Sequence[SimulationResult]) -> None:
    """Table 3-style step figures and Table 2-style force errors, one row per controller.

    Overshoot and settling against the command on the raw force first (settling in ±band around
    the command, the band printed per run); then the paper's figures on the moving average,
    relative to the response's final value, labelled with the span of that average.
    """
    print(title)
    head = (f"  {'controller':<15}{'overshoot vs cmd':>19}{'t to 90%':>10}{'rise':>9}{'settle':>9}{'± band':>9}"
            f"{'ss error':>11}{'IAE':>11}")
    units = f"  {'':<15}{'[µN]':>11}{'[%]':>8}{'[s]':>10}{'[s]':>9}{'[s]':>9}{'[µN]':>9}{'[µN]':>11}{'[µN·s]':>11}"
    print(head)
    print(units)
    for r in results:
        m = r.metrics
        print(
            f"  {CONTROLLER_LABELS[r.experiment.controller]:<15}{_fmt(m.overshoot_n, UN_PER_N):>11}{_fmt(m.overshoot_pct, 1, '.1f'):>8}"
            f"{_fmt(m.time_to_90pct_s, 1, '.3f'):>10}{_fmt(m.rise_time_s, 1, '.3f'):>9}{_fmt(m.settling_time_s, 1, '.3f'):>9}"
            f"{_fmt(m.settling_band_n, UN_PER_N):>9}{_fmt(m.steady_state_error_n, UN_PER_N):>11}{_fmt(m.iae_n_s, UN_PER_N):>11}"
        )
    # An n-tick centred average spans (n − 1) periods: 11 ticks of 1 ms are the 10 ms average.
    period = results[0].experiment.twin_params().period_s if results else 1e-3
    n_ticks = round(results[0].metrics.smoothed.window_s / period) if results else 11
    span = f"{(n_ticks - 1) * period * MS_PER_S:g}"
    print(f"  the paper's figures: the force's centred average over {n_ticks} ticks ({span} ms), against its own final value")
    print(f"  {'controller':<15}{f'overshoot ({span} ms avg)':>23}{'settle 2%':>11}{'settle 5%':>11}")
    print(f"  {'':<15}{'[µN]':>15}{'[%]':>8}{'[s]':>11}{'[s]':>11}")
    for r in results:
        sm = r.metrics.smoothed
        print(
            f"  {CONTROLLER_LABELS[r.experiment.controller]:<15}{_fmt(sm.overshoot_n, UN_PER_N):>15}{_fmt(sm.overshoot_pct, 1, '.1f'):>8}"
            f"{_fmt(sm.settling_time_2pct_s, 1, '.3f'):>11}{_fmt(sm.settling_time_5pct_s, 1, '.3f'):>11}"
        )
    print(f"  {'force error':<15}{'transient |e|':>15}{'variance':>12}{'steady |e|':>14}{'variance':>12}")
    print(f"  {'':<15}{'[µN]':>15}{'[µN²]':>12}{'[µN]':>14}{'[µN²]':>12}")
    for r in results:
        m = r.metrics
        print(
            f"  {CONTROLLER_LABELS[r.experiment.controller]:<15}{_fmt(m.transient.mean_abs_error_n, UN_PER_N):>15}"
            f"{_fmt(m.transient.variance_n2, UN2_PER_N2):>12}{_fmt(m.steady.mean_abs_error_n, UN_PER_N):>14}{_fmt(m.steady.variance_n2, UN2_PER_N2):>12}"
        )


def _describe(exp: StepExperiment) -> str:
    twin = exp.twin_params()
    noise = twin.sensors.force_noise_n
    fibril = ""
    if twin.fibril_model == "realistic":
        fib = twin.realistic
        fibril = (f"realistic fibril {fib.diameter_m * NM_PER_M:g} nm × {fib.length_m * UM_PER_M:g} µm at "
                  f"{fib.modulus_lin_pa * MPA_PER_PA:g} MPa on K_c {twin.kc_n_per_m:g} N/m; ")
    return (
        f"{fibril}step {exp.step_n * UN_PER_N:.4g} µN at {exp.step_at_s:g} s from {exp.preload_n * UN_PER_N:.4g} µN, "
        f"{exp.duration_s:g} s, force noise {noise * NN_PER_N:g} nN, seed {exp.seed}"
    )


def _print_identification(results: Sequence[SimulationResult]) -> None:
    """What auto's probe found, one line per auto run."""
    for r in results:
        rep = r.controller_report
        if not rep:
            continue
        ident = rep.get("identification")
        if not ident:
            print(f"  auto: {rep['phase']} (no probe), series stiffness in use {rep['series_stiffness_in_use_n_per_m']:.4g} N/m")
            continue
        ks, sd = ident["series_stiffness_n_per_m"], ident["series_stiffness_sd_n_per_m"]
        kf = ident["fibril_stiffness_n_per_m"]
        kf_txt = f"{kf:.4g} N/m" if kf else (f"> {ident['fibril_stiffness_min_n_per_m']:.3g} N/m (not resolved)"
                                             if ident["fibril_stiffness_min_n_per_m"] else "—")
        bw = ident["piezo_bandwidth_hz"]
        print(f"  auto: identified k_s {ks:.4g} ± {sd:.2g} N/m, K_f {kf_txt}, piezo {bw:.4g} Hz" if ks and bw else
              f"  auto: identification {ident['reason']}")
        print(f"        probe {ident['probe_ticks']} ticks, force change ≤ {ident['probe_force_peak_n'] * NN_PER_N:.3g} nN at "
              f"{ident['force_at_probe_n'] * NN_PER_N:.4g} nN; {'trusted' if ident['trusted'] else 'NOT trusted: ' + ident['reason']}")


def _paper_plot_paths(prefix: str) -> tuple[str, str]:
    """PREFIX-case1.png and PREFIX-case2.png (a trailing .png on the prefix is dropped)."""
    if prefix.lower().endswith(".png"):
        prefix = prefix[:-4]
    return f"{prefix}-case1.png", f"{prefix}-case2.png"


def run(args: argparse.Namespace) -> int:
    """Run the chosen experiments and print, export and plot them."""
    if args.paper and (args.controller is not None or args.model_error is not None):
        print("fibril simulate: --paper runs all three controllers at model error 0 and 0.2; "
              "drop --controller and --model-error", file=sys.stderr)
        return 2
    try:
        base = _experiment(args, 0.0 if args.model_error is None else args.model_error)
    except ValidationError as exc:
        msgs = "; ".join(f"{'.'.join(str(p) for p in e['loc']) or 'settings'}: {e['msg']}" for e in exc.errors())
        print(f"fibril simulate: invalid settings: {msgs}", file=sys.stderr)
        return 2

    if args.paper and args.twin != "paper":
        print("fibril simulate: --paper reproduces the paper on its own twin; drop --twin realistic", file=sys.stderr)
        return 2
    if args.no_noise and args.twin != "realistic":
        print("fibril simulate: --no-noise is for the realistic twin; on the paper's twin use --noise-nN 0", file=sys.stderr)
        return 2
    if args.nominal is not None and args.twin != "realistic":
        print("fibril simulate: --nominal chooses the paper controllers' nominal on the realistic twin; add --twin realistic",
              file=sys.stderr)
        return 2
    if args.paper:
        cases = paper_cases(base)
    else:
        if args.controller == "auto" and args.twin == "paper":
            print("fibril simulate: auto assumes a fibril no stiffer than its elastic spring at any frequency, as real "
                  "fibrils are; the paper's twin has a damper in parallel (D_f ω ≈ K_c at 30 Hz), on which auto's loop "
                  "is unstable. Run auto on --twin realistic", file=sys.stderr)
            return 2
        if args.controller in (None, "all"):
            kinds = list(ControllerKind) if args.twin == "realistic" else list(PAPER_KINDS)
        else:
            kinds = [ControllerKind(args.controller)]
        try:
            runs = [simulate(_experiment(args, base.model_error, k)) for k in kinds]
        except (ValidationError, ControllerDesignError) as exc:
            print(f"fibril simulate: cannot run: {exc}", file=sys.stderr)
            return 2
        cases = [(f"model error {base.model_error:g}", runs)]
    results = [r for _, rs in cases for r in rs]

    if args.csv is not None:
        write_csv(results, args.csv)
    if args.plot:
        from ..sim_figures import plot_step_pair

        if args.paper:
            for (name, rs), path in zip(cases, _paper_plot_paths(args.plot)):
                plot_step_pair(rs, path, f"{name}: model error {rs[0].experiment.model_error:.0%}")
        else:
            plot_step_pair(results, args.plot, f"model error {base.model_error:.0%}")

    if args.json:
        json.dump({"runs": [run_document(r) for r in results]}, sys.stdout, allow_nan=False)
        sys.stdout.write("\n")
        return 0
    print(f"fibril simulate: {_describe(base)}")
    for name, rs in cases:
        me = rs[0].experiment.model_error
        print()
        _print_tables(f"{name} (model error {me:.0%})" if args.paper else f"model error {me:.0%}", rs)
        _print_identification(rs)
    return 0
