"""Dynamic mechanical analysis of a sinusoidal-force run: E′, E″ and tan δ per frequency.

For each sine segment of the program (frequency f, ω = 2πf) the first `skip_cycles` (≥ 3)
cycles are discarded as transient (Winther et al., J. Rheol. 38:1179, 1994), then a whole number
of cycles is fitted jointly, by linear least squares at the known frequency (IEEE 1057
three-parameter sine fit, extended), with

    y(τ) = a₁ sin ωτ + b₁ cos ωτ + a₂ sin 2ωτ + b₂ cos 2ωτ + c₀ + c₁ (τ − τ̄)

for the force F and for the fibril elongation X = x_p − F/K_c (τ from the segment start). The
drift is fitted jointly, not removed first: over a finite window t is not orthogonal to sin ωt,
and the mean-load creep would otherwise leak into the loss modulus (docs/analysis.md, DMA). With the
phasors F̂ = a₁ + i b₁ and X̂ likewise (y = |ŷ| sin(ωτ + arg ŷ)):

    E* = (L0/A) F̂/X̂,  δ = arg F̂ − arg X̂,  E′ = |E*| cos δ,  E″ = |E*| sin δ,  tan δ = E″/E′
    J′ = E′/|E*|²,  J″ = E″/|E*|²,  loss per cycle W = π σ_a ε_a sin δ  [J/m³]

The 2nd-harmonic ratio |ŷ₂|/|ŷ₁| of force and elongation is the linearity check; the loop area
∮σ dε of the detrended data, per cycle, cross-checks W.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controller import Program, Sine

from ._common import ANALYSIS_VERSION, AnalysisError, as_arrays, check_geometry, elongation_m, to_jsonable

MIN_SKIP_CYCLES = 3
NOISE_AMPLITUDE_FACTOR = 10.0  # a sine amplitude under this many standard errors is taken for noise


@dataclass(frozen=True)
class SineWindow:
    """One sine segment of a program: frequency [Hz], start [s] and whole cycles."""

    frequency_hz: float
    start_s: float
    cycles: int
    mean_n: float
    amplitude_n: float


def sine_windows(program: Program) -> list[SineWindow]:
    """The sine segments of a program, in order, with their start times."""
    return [
        SineWindow(seg.frequency_hz, start, seg.cycles, seg.mean_n, seg.amplitude_n)
        for seg, start in zip(program.segments, program.starts)
        if isinstance(seg, Sine)
    ]


@dataclass(frozen=True)
class SineFit:
    """Least-squares fit of one signal: fundamental and 2nd-harmonic phasors, mean and drift."""

    phasor: complex
    """a₁ + i b₁ of y = a₁ sin ωτ + b₁ cos ωτ (amplitude |·|, phase arg(·))."""
    harmonic2: complex
    mean: float
    """value of the fitted offset + drift at the window centre."""
    drift_per_s: float
    residual_rms: float


def fit_sines(
    tau_s: NDArray[np.float64], signals: NDArray[np.float64], frequency_hz: float, drift_order: int = 1
) -> list[SineFit]:
    """Joint LSQ fit at the known frequency of each column of `signals` (n_samples × n_signals)."""
    w = 2.0 * math.pi * frequency_hz
    centre = 0.5 * (tau_s[0] + tau_s[-1])
    span = max(tau_s[-1] - tau_s[0], 1e-12)
    u = (tau_s - centre) / span
    cols = [np.sin(w * tau_s), np.cos(w * tau_s), np.sin(2 * w * tau_s), np.cos(2 * w * tau_s)]
    cols += [u ** p for p in range(drift_order + 1)]
    design = np.column_stack(cols)
    coef, *_ = np.linalg.lstsq(design, signals, rcond=None)
    resid = signals - design @ coef
    fits = []
    for j in range(signals.shape[1]):
        c = coef[:, j]
        fits.append(SineFit(
            phasor=complex(c[0], c[1]),
            harmonic2=complex(c[2], c[3]),
            mean=float(c[4]),
            drift_per_s=float(c[5] / span) if drift_order >= 1 else 0.0,
            residual_rms=float(np.sqrt(np.mean(resid[:, j] ** 2))),
        ))
    return fits


@dataclass(frozen=True)
class DmaPoint:
    """Results at one frequency (SI units; strain dimensionless, from the record's first sample)."""

    frequency_hz: float
    cycles_total: int
    cycles_skipped: int
    cycles_analysed: int
    n_samples: int
    window_start_s: float
    window_end_s: float
    stress_mean_pa: float
    stress_amplitude_pa: float
    strain_mean: float
    strain_amplitude: float
    force_amplitude_n: float
    elongation_amplitude_m: float
    modulus_abs_pa: float
    phase_rad: float
    storage_modulus_pa: float
    loss_modulus_pa: float
    tan_delta: float
    storage_compliance_per_pa: float
    loss_compliance_per_pa: float
    loss_per_cycle_j_per_m3: float
    loop_area_j_per_m3: float
    force_harmonic2_ratio: float
    elongation_harmonic2_ratio: float
    force_drift_n_per_s: float
    elongation_drift_m_per_s: float
    force_residual_rms_n: float
    elongation_residual_rms_m: float

    def as_dict(self) -> dict[str, object]:
        out: dict[str, object] = to_jsonable(self)
        return out


@dataclass(frozen=True)
class DmaResult:
    """A frequency sweep: one point per analysed sine segment, plus what could not be analysed."""

    analysis_version: str
    diameter_m: float
    length_m: float
    area_m2: float
    kc_n_per_m: float
    skip_cycles: int
    points: tuple[DmaPoint, ...]
    warnings: tuple[str, ...]

    def as_dict(self) -> dict[str, object]:
        out: dict[str, object] = to_jsonable(self)
        return out

    def table(self) -> list[dict[str, float]]:
        """E′(f), E″(f), tan δ(f) rows for a plot or a CSV export."""
        return [
            {
                "frequency_hz": p.frequency_hz, "storage_modulus_pa": p.storage_modulus_pa,
                "loss_modulus_pa": p.loss_modulus_pa, "tan_delta": p.tan_delta, "modulus_abs_pa": p.modulus_abs_pa,
            }
            for p in self.points
        ]


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def analyze_window(
    t: NDArray[np.float64],
    f: NDArray[np.float64],
    x_el: NDArray[np.float64],
    window: SineWindow,
    *,
    area_m2: float,
    length_m: float,
    skip_cycles: int = MIN_SKIP_CYCLES,
    max_cycles: int | None = None,
    drift_order: int = 1,
) -> DmaPoint:
    """One frequency: fit force and elongation (relative to the zero reference) over whole cycles after the skip."""
    if skip_cycles < MIN_SKIP_CYCLES:
        raise AnalysisError(f"skip at least {MIN_SKIP_CYCLES} cycles before the fit")
    n_an = window.cycles - skip_cycles
    if max_cycles is not None:
        n_an = min(n_an, max_cycles)
    if n_an < 1:
        raise AnalysisError(
            f"{window.frequency_hz:g} Hz: {window.cycles} cycles leave none after skipping {skip_cycles}"
        )
    period = 1.0 / window.frequency_hz
    t0 = window.start_s + skip_cycles * period
    t1 = t0 + n_an * period
    dt = float(np.median(np.diff(t)))
    sel = (t >= t0 - 0.5 * dt) & (t < t1 - 0.5 * dt)
    n = int(np.count_nonzero(sel))
    if n < 8 * n_an or t[sel][-1] < t1 - 1.5 * dt:
        raise AnalysisError(f"{window.frequency_hz:g} Hz: the record does not cover the analysis window")
    tau = t[sel] - window.start_s
    fits = fit_sines(tau, np.column_stack([f[sel], x_el[sel]]), window.frequency_hz, drift_order)
    ff, fx = fits
    f_amp, x_amp = abs(ff.phasor), abs(fx.phasor)
    if x_amp <= 0 or f_amp <= 0:
        raise AnalysisError(f"{window.frequency_hz:g} Hz: no oscillation in force or elongation")
    delta = _wrap(math.atan2(ff.phasor.imag, ff.phasor.real) - math.atan2(fx.phasor.imag, fx.phasor.real))
    e_abs = (length_m / area_m2) * f_amp / x_amp
    e1, e2 = e_abs * math.cos(delta), e_abs * math.sin(delta)
    sig_a, eps_a = f_amp / area_m2, x_amp / length_m
    # Loop area of the detrended data: ∮ σ dε over the whole cycles, per cycle.
    centre = 0.5 * (tau[0] + tau[-1])
    sig_d = (f[sel] - ff.mean - ff.drift_per_s * (tau - centre)) / area_m2
    eps_d = (x_el[sel] - fx.mean - fx.drift_per_s * (tau - centre)) / length_m
    # Close the loop: after detrending, the first sample is the point one whole cycle on.
    sig_d = np.append(sig_d, sig_d[0])
    eps_d = np.append(eps_d, eps_d[0])
    loop = float(np.sum(0.5 * (sig_d[1:] + sig_d[:-1]) * np.diff(eps_d))) / n_an
    return DmaPoint(
        frequency_hz=window.frequency_hz,
        cycles_total=window.cycles,
        cycles_skipped=skip_cycles,
        cycles_analysed=n_an,
        n_samples=n,
        window_start_s=t0,
        window_end_s=t1,
        stress_mean_pa=ff.mean / area_m2,
        stress_amplitude_pa=sig_a,
        strain_mean=fx.mean / length_m,
        strain_amplitude=eps_a,
        force_amplitude_n=f_amp,
        elongation_amplitude_m=x_amp,
        modulus_abs_pa=e_abs,
        phase_rad=delta,
        storage_modulus_pa=e1,
        loss_modulus_pa=e2,
        tan_delta=e2 / e1 if e1 != 0 else math.inf,
        storage_compliance_per_pa=e1 / e_abs ** 2,
        loss_compliance_per_pa=e2 / e_abs ** 2,
        loss_per_cycle_j_per_m3=math.pi * sig_a * eps_a * math.sin(delta),
        loop_area_j_per_m3=loop,
        force_harmonic2_ratio=abs(ff.harmonic2) / f_amp,
        elongation_harmonic2_ratio=abs(fx.harmonic2) / x_amp,
        force_drift_n_per_s=ff.drift_per_s,
        elongation_drift_m_per_s=fx.drift_per_s,
        force_residual_rms_n=ff.residual_rms,
        elongation_residual_rms_m=fx.residual_rms,
    )


def analyze_dma(
    t_s: ArrayLike,
    f_n: ArrayLike,
    x_p_m: ArrayLike,
    program: Program | list[SineWindow],
    *,
    diameter_m: float,
    length_m: float,
    kc_n_per_m: float,
    skip_cycles: int = MIN_SKIP_CYCLES,
    max_cycles: int | None = None,
    drift_order: int = 1,
) -> DmaResult:
    """E′, E″, tan δ at each sine segment of `program` (or of the given windows) from a run's record.

    `t_s` is time since the program started [s], `f_n` the measured force [N], `x_p_m` the
    measured piezo position [m]; strain is taken from the first sample (the zero reference).
    """
    t, f, x = as_arrays(t_s, f_n, x_p_m)
    area = check_geometry(diameter_m, length_m, kc_n_per_m)
    if skip_cycles < MIN_SKIP_CYCLES:
        raise AnalysisError(f"skip at least {MIN_SKIP_CYCLES} cycles before the fit")
    windows = sine_windows(program) if isinstance(program, Program) else list(program)
    if not windows:
        raise AnalysisError("the program has no sine segment")
    x_el = elongation_m(f, x, kc_n_per_m)
    x_el = x_el - x_el[0]
    points: list[DmaPoint] = []
    warnings: list[str] = []
    for w in windows:
        try:
            points.append(analyze_window(
                t, f, x_el, w, area_m2=area, length_m=length_m, skip_cycles=skip_cycles,
                max_cycles=max_cycles, drift_order=drift_order,
            ))
        except AnalysisError as exc:
            warnings.append(str(exc))
    for p in points:
        if p.force_harmonic2_ratio > 0.05 or p.elongation_harmonic2_ratio > 0.05:
            warnings.append(f"{p.frequency_hz:g} Hz: 2nd harmonic above 5 % (response not linear)")
        # A sine fitted to n samples of white noise of rms σ has an amplitude of about σ·√(2/n) (its
        # standard error): below ten of those the amplitude, the phase and so E′, E″, tan δ are noise.
        for what, amp, rms in (("force", p.force_amplitude_n, p.force_residual_rms_n),
                               ("elongation", p.elongation_amplitude_m, p.elongation_residual_rms_m)):
            if amp < NOISE_AMPLITUDE_FACTOR * rms * math.sqrt(2.0 / p.n_samples):
                warnings.append(f"{p.frequency_hz:g} Hz: the {what} amplitude is at the noise (under "
                                f"{NOISE_AMPLITUDE_FACTOR:g}× its standard error); E′, E″ and tan δ there mean nothing")
    return DmaResult(
        analysis_version=ANALYSIS_VERSION, diameter_m=diameter_m, length_m=length_m, area_m2=area,
        kc_n_per_m=kc_n_per_m, skip_cycles=skip_cycles, points=tuple(points), warnings=tuple(warnings),
    )
