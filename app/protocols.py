"""Test protocols as typed documents (display units at this edge, µN and s), turned into SI force programs.

A protocol is a pydantic model discriminated by `kind`. Static bounds live on the fields; the
bounds that depend on the rig (its force limit, the loop period) are checked by `check_for_rig`,
which names the offending field the way FastAPI does.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, field_validator, model_validator

from controller import Hold, Program, Ramp, Segment, commands
from controller.strain import StrainTuning

UN = 1e-6
MAX_DURATION_S = 24 * 3600.0


class ProtocolError(ValueError):
    """A protocol the rig cannot run; `loc` names the field."""

    def __init__(self, loc: tuple[str | int, ...], message: str) -> None:
        super().__init__(message)
        self.loc = loc
        self.message = message


class _Base(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    force_limit_uN: float | None = Field(
        None, gt=0, le=1000, strict=True, description="tighter force limit for this run [µN] (default: the rig's)"
    )
    strain_limit_pct: float | None = Field(
        None, gt=0, le=500, strict=True, description="tighter strain limit for this run [%] (default: the console's)"
    )
    on_limit: Literal["hold", "retract"] = Field(
        "hold", description="safe state after a limit: hold the piezo where it is, or retract it to the start position at a bounded rate"
    )


class StepProtocol(_Base):
    """The paper's experiment: hold a preload, then a force step, then hold."""

    kind: Literal["step"] = "step"
    preload_uN: float = Field(0.0, ge=0, le=1000, strict=True, description="force held before the step [µN]")
    step_uN: float = Field(0.5, ge=-1000, le=1000, strict=True, description="size of the force step [µN]")
    step_at_s: float = Field(2.0, ge=0, le=MAX_DURATION_S, strict=True, description="time of the step from the start [s]")
    duration_s: float = Field(4.0, gt=0, le=MAX_DURATION_S, strict=True, description="length of the whole test [s]")

    @model_validator(mode="after")
    def _order(self) -> StepProtocol:
        if self.step_at_s >= self.duration_s:
            raise ValueError("step_at_s must be before duration_s")
        if self.preload_uN + self.step_uN < 0:
            raise ValueError("preload_uN + step_uN must not be negative (a fibril cannot be pushed)")
        return self

    def program(self) -> Program:
        return commands.step(self.preload_uN * UN, self.step_uN * UN, self.step_at_s, self.duration_s)

    def peak_force_uN(self) -> float:
        return max(self.preload_uN, self.preload_uN + self.step_uN)


class CreepProtocol(_Base):
    """Preload, a fast ramp to the hold force, a long hold, then optionally release and recover."""

    kind: Literal["creep"] = "creep"
    preload_uN: float = Field(0.1, ge=0, le=1000, strict=True, description="preload force [µN]")
    preload_s: float = Field(1.0, ge=0, le=MAX_DURATION_S, strict=True, description="time at the preload before loading [s]")
    hold_uN: float = Field(1.0, gt=0, le=1000, strict=True, description="creep hold force [µN]")
    ramp_s: float = Field(0.05, ge=0, le=600, strict=True, description="loading ramp time [s]")
    hold_s: float = Field(60.0, gt=0, le=MAX_DURATION_S, strict=True, description="hold time [s]")
    recovery_s: float = Field(0.0, ge=0, le=MAX_DURATION_S, strict=True, description="recovery time at the preload after release (0 = none) [s]")

    @model_validator(mode="after")
    def _length(self) -> CreepProtocol:
        total = self.total_s()
        if total > MAX_DURATION_S:
            raise ValueError(f"the test would last {total:.9g} s (preload_s + ramp_s + hold_s"
                             f"{' + the release ramp (ramp_s) + recovery_s' if self.recovery_s > 0 else ''}), "
                             f"more than {MAX_DURATION_S:.0f} s (24 h); shorten hold_s or split the test")
        return self

    def total_s(self) -> float:
        """Length of the whole test [s]: preload, loading ramp, hold, and with a recovery the release ramp and it."""
        release = self.ramp_s + self.recovery_s if self.recovery_s > 0 else 0.0
        return self.preload_s + self.ramp_s + self.hold_s + release

    def program(self) -> Program:
        return commands.creep(self.preload_uN * UN, self.preload_s, self.hold_uN * UN, self.ramp_s,
                              self.hold_s, self.recovery_s)

    def peak_force_uN(self) -> float:
        return max(self.preload_uN, self.hold_uN)


class DmaProtocol(_Base):
    """Sinusoidal force about a mean preload at one or several frequencies (dynamic mechanical analysis)."""

    kind: Literal["dma"] = "dma"
    mean_uN: float = Field(1.0, gt=0, le=1000, strict=True, description="mean force [µN]")
    amplitude_uN: float = Field(0.2, gt=0, le=1000, strict=True, description="force amplitude [µN] (at most the mean, so the fibril stays taut)")
    frequencies_hz: list[Annotated[float, Field(strict=True, gt=0, le=500)]] = Field(
        default_factory=lambda: [0.5, 1.0, 2.0], min_length=1, max_length=20,
        description="frequencies [Hz], run in this order: strictly increasing, each once"
    )
    cycles: int = Field(10, ge=4, le=10_000, strict=True, description="cycles per frequency (the analysis discards the first 3)")
    preload_s: float = Field(2.0, ge=0, le=MAX_DURATION_S, strict=True, description="hold at the mean force before the first frequency [s]")
    rest_s: float = Field(0.0, ge=0, le=3600, strict=True, description="hold at the mean between frequencies [s]")

    @field_validator("frequencies_hz")
    @classmethod
    def _increasing(cls, v: list[float]) -> list[float]:
        for i in range(1, len(v)):
            if not v[i] > v[i - 1]:
                raise ValueError(f"frequencies_hz must be strictly increasing, each frequency once: value {i + 1} "
                                 f"({v[i]:g} Hz) is not above value {i} ({v[i - 1]:g} Hz); sort them, lowest first")
        return v

    @model_validator(mode="after")
    def _taut(self) -> DmaProtocol:
        if self.amplitude_uN > self.mean_uN:
            raise ValueError("amplitude_uN must not exceed mean_uN (the fibril would go slack)")
        total = self.preload_s + sum(self.cycles / f for f in self.frequencies_hz) + self.rest_s * (len(self.frequencies_hz) - 1)
        if total > MAX_DURATION_S:
            raise ValueError(f"the test would last {total:.0f} s, more than {MAX_DURATION_S:.0f} s")
        return self

    def program(self) -> Program:
        return commands.sine(self.mean_uN * UN, self.amplitude_uN * UN, self.frequencies_hz, self.cycles,
                             self.preload_s, self.rest_s)

    def peak_force_uN(self) -> float:
        return self.mean_uN + self.amplitude_uN


class RampProtocol(_Base):
    """Hold a start force, then ramp at a constant rate to an end force (or until the fibril ruptures)."""

    kind: Literal["ramp"] = "ramp"
    start_uN: float = Field(0.0, ge=0, le=1000, strict=True, description="start force [µN]")
    preload_s: float = Field(1.0, ge=0, le=MAX_DURATION_S, strict=True, description="hold at the start force [s]")
    rate_uN_per_s: float = Field(0.1, gt=0, le=1000, strict=True, description="loading rate [µN/s]")
    end_uN: float = Field(2.0, gt=0, le=1000, strict=True, description="end force (ceiling for a ramp to rupture) [µN]")

    @model_validator(mode="after")
    def _order(self) -> RampProtocol:
        if self.end_uN <= self.start_uN:
            raise ValueError("end_uN must be above start_uN")
        if (self.end_uN - self.start_uN) / self.rate_uN_per_s + self.preload_s > MAX_DURATION_S:
            raise ValueError("the ramp would last longer than 24 h")
        return self

    def program(self) -> Program:
        return commands.ramp(self.start_uN * UN, self.rate_uN_per_s * UN, self.end_uN * UN, self.preload_s)

    def peak_force_uN(self) -> float:
        return self.end_uN


PCT = 1e-2


class RelaxationProtocol(_Base):
    """Stress relaxation under strain control: a baseline at the start's strain, then a strain step (or a ramp at a
    rate) to each level in turn, each held while the force decays; one level is a single relaxation, several a
    stepwise (ladder) relaxation. Strains are from the start of the run: ε = (x_f − x_f0)/L0, x_f = x_p − f/K_c."""

    kind: Literal["relaxation"] = "relaxation"
    baseline_s: float = Field(0.5, gt=0, le=3600, description="hold at strain 0 before the first level; the strain zero is its mean [s]")
    levels_pct: list[Annotated[float, Field(gt=0, le=100)]] = Field(
        default_factory=lambda: [2.0], min_length=1, max_length=20,
        description="strain levels [%] from the start, increasing (one: single relaxation; several: a ladder)")
    rate_pct_per_s: float | None = Field(
        None, gt=0, le=1e4, description="strain rate of the ramp to each level [%/s] (null: a step, shaped over ~10 ms)")
    hold_s: float = Field(60.0, gt=0, le=MAX_DURATION_S, description="hold at each level [s]")
    control: StrainTuning = Field(StrainTuning(), description="tuning of the strain controller (docs/controllers.md)")

    @model_validator(mode="after")
    def _order(self) -> RelaxationProtocol:
        if any(b <= a for a, b in zip(self.levels_pct, self.levels_pct[1:])):
            raise ValueError("levels_pct must increase from one level to the next")
        if self.program().duration_s > MAX_DURATION_S:
            raise ValueError(f"the test would last more than {MAX_DURATION_S:.0f} s")
        return self

    def program(self) -> Program:
        """The strain program (values are strains, fractions; a strain program, not a force one)."""
        segs: list[Segment] = [Hold(0.0, self.baseline_s, "baseline")]
        prev = 0.0
        for i, level_pct in enumerate(self.levels_pct, 1):
            level = level_pct * PCT
            if self.rate_pct_per_s is not None:
                segs.append(Ramp(prev, level, (level_pct - prev / PCT) / self.rate_pct_per_s, f"load {i}"))
            segs.append(Hold(level, self.hold_s, f"relaxation {i}"))
            prev = level
        return Program(segs)

    def peak_force_uN(self) -> float:
        """0: a strain protocol commands no force (the force limit is watched every tick)."""
        return 0.0

    def peak_strain_pct(self) -> float:
        return max(self.levels_pct)


class CyclicProtocol(_Base):
    """Triangular cycles between two levels at a constant rate, in strain (strain control) or in force (the force
    controller), with a rest at the lower level after each cycle; for hysteresis, loss and permanent set per cycle.

    Strain mode: from strain 0 (the start) after the baseline, a ramp at the rate to `lower_pct`, then the cycles.
    Force mode: `lower_uN` held for the baseline (the preload), then the cycles.
    """

    kind: Literal["cyclic"] = "cyclic"
    mode: Literal["strain", "force"] = Field("strain", description="what the cycles command: the fibril's strain or the force")
    baseline_s: float = Field(0.5, gt=0, le=3600, description="hold before the first cycle: strain 0 (strain mode) or lower_uN [s]")
    cycles: int = Field(5, ge=1, le=10_000, description="number of cycles")
    rest_s: float = Field(0.0, ge=0, le=3600, description="hold at the lower level after each cycle [s]")
    lower_pct: float | None = Field(None, ge=0, le=100, description="strain mode: lower strain [%] from the start")
    upper_pct: float | None = Field(None, gt=0, le=100, description="strain mode: upper strain [%] from the start")
    rate_pct_per_s: float | None = Field(None, gt=0, le=1e4, description="strain mode: strain rate of each ramp [%/s]")
    lower_uN: float | None = Field(None, ge=0, le=1000, description="force mode: lower force [µN]")
    upper_uN: float | None = Field(None, gt=0, le=1000, description="force mode: upper force [µN]")
    rate_uN_per_s: float | None = Field(None, gt=0, le=1000, description="force mode: loading rate of each ramp [µN/s]")
    control: StrainTuning = Field(StrainTuning(), description="strain mode: tuning of the strain controller")

    @model_validator(mode="after")
    def _levels(self) -> CyclicProtocol:
        strain = (self.lower_pct, self.upper_pct, self.rate_pct_per_s)
        force = (self.lower_uN, self.upper_uN, self.rate_uN_per_s)
        mine, other, names = ((strain, force, "lower_pct, upper_pct and rate_pct_per_s") if self.mode == "strain"
                              else (force, strain, "lower_uN, upper_uN and rate_uN_per_s"))
        if any(v is None for v in mine):
            raise ValueError(f"mode {self.mode} needs {names}")
        if any(v is not None for v in other):
            raise ValueError(f"mode {self.mode} takes only {names} of the levels and rate")
        lo, hi, _ = mine
        assert lo is not None and hi is not None
        if hi <= lo:
            raise ValueError("the upper level must be above the lower one")
        if self.program().duration_s > MAX_DURATION_S:
            raise ValueError(f"the test would last more than {MAX_DURATION_S:.0f} s")
        return self

    def _levels_si(self) -> tuple[float, float, float]:
        """(lower, upper, rate) in SI (strain fractions or N; per s)."""
        if self.mode == "strain":
            assert self.lower_pct is not None and self.upper_pct is not None and self.rate_pct_per_s is not None
            return self.lower_pct * PCT, self.upper_pct * PCT, self.rate_pct_per_s * PCT
        assert self.lower_uN is not None and self.upper_uN is not None and self.rate_uN_per_s is not None
        return self.lower_uN * UN, self.upper_uN * UN, self.rate_uN_per_s * UN

    def program(self) -> Program:
        """The strain program (strain mode) or the force program (force mode)."""
        lo, hi, rate = self._levels_si()
        if self.mode == "strain":
            segs: list[Segment] = [Hold(0.0, self.baseline_s, "baseline")]
            if lo > 0:
                segs.append(Ramp(0.0, lo, lo / rate, "approach"))
        else:
            segs = [Hold(lo, self.baseline_s, "preload")]
        ramp_s = (hi - lo) / rate
        for i in range(1, self.cycles + 1):
            segs.append(Ramp(lo, hi, ramp_s, f"load {i}"))
            segs.append(Ramp(hi, lo, ramp_s, f"unload {i}"))
            if self.rest_s > 0:
                segs.append(Hold(lo, self.rest_s, f"rest {i}"))
        return Program(segs)

    @property
    def strain_controlled(self) -> bool:
        return self.mode == "strain"

    def peak_force_uN(self) -> float:
        """The upper force in force mode; 0 in strain mode (no force is commanded; the limit is watched every tick)."""
        return 0.0 if self.mode == "strain" or self.upper_uN is None else self.upper_uN

    def peak_strain_pct(self) -> float:
        return self.upper_pct if self.mode == "strain" and self.upper_pct is not None else 0.0


StrainProtocol = RelaxationProtocol | CyclicProtocol
"""The protocols that can run under strain control (`controller.strain`): their programs are strains, not forces."""


def strain_controlled(p: object) -> bool:
    """Whether `p` runs under strain control (a relaxation, or cycles in strain)."""
    return isinstance(p, RelaxationProtocol) or (isinstance(p, CyclicProtocol) and p.mode == "strain")

Protocol = Annotated[StepProtocol | CreepProtocol | DmaProtocol | RampProtocol | RelaxationProtocol | CyclicProtocol,
                     Field(discriminator="kind")]
protocol_adapter: TypeAdapter[
    StepProtocol | CreepProtocol | DmaProtocol | RampProtocol | RelaxationProtocol | CyclicProtocol] = TypeAdapter(Protocol)

AnyProtocol = StepProtocol | CreepProtocol | DmaProtocol | RampProtocol | RelaxationProtocol | CyclicProtocol

MIN_TICKS_PER_CYCLE = 20
MIN_PHASE_TICKS = 10  # a hold, a recovery or a ramp shorter than this many ticks has nothing to measure


def check_for_rig(p: AnyProtocol, force_max_n: float, period_s: float, loc: tuple[str | int, ...] = ("protocol",)) -> Program:
    """`p`'s force program, or ProtocolError if the rig cannot run it: forces above its limit, frequencies it cannot
    sample, phases shorter than MIN_PHASE_TICKS."""
    limit_uN = force_max_n / UN
    if p.force_limit_uN is not None and p.force_limit_uN > limit_uN:
        raise ProtocolError(loc + ("force_limit_uN",), f"force_limit_uN {p.force_limit_uN:g} is above the rig's limit of {limit_uN:g} µN")
    cap = min(limit_uN, p.force_limit_uN or limit_uN)
    if p.peak_force_uN() > cap:
        field = {"step": "step_uN", "creep": "hold_uN", "dma": "amplitude_uN", "ramp": "end_uN",
                 "cyclic": "upper_uN"}[p.kind]
        raise ProtocolError(loc + (field,), f"the protocol reaches {p.peak_force_uN():g} µN, above the force limit of {cap:g} µN")
    if isinstance(p, DmaProtocol):
        f_max = 1.0 / (MIN_TICKS_PER_CYCLE * period_s)
        for i, f in enumerate(p.frequencies_hz):
            if f > f_max:
                raise ProtocolError(loc + ("frequencies_hz", i),
                                    f"{f:g} Hz gives fewer than {MIN_TICKS_PER_CYCLE} ticks per cycle at a {period_s * 1e3:g} ms loop; use at most {f_max:g} Hz")
    shortest = MIN_PHASE_TICKS * period_s
    if isinstance(p, StepProtocol) and p.duration_s < shortest:
        raise ProtocolError(loc + ("duration_s",), f"duration_s is shorter than {MIN_PHASE_TICKS} loop periods")
    if isinstance(p, CreepProtocol):
        if p.hold_s < shortest:
            raise ProtocolError(loc + ("hold_s",), f"hold_s is shorter than {MIN_PHASE_TICKS} loop periods ({shortest:g} s)")
        if 0 < p.recovery_s < shortest:
            raise ProtocolError(loc + ("recovery_s",),
                                f"recovery_s is shorter than {MIN_PHASE_TICKS} loop periods ({shortest:g} s); use 0 for none")
    if isinstance(p, RelaxationProtocol):
        if p.strain_limit_pct is not None and p.peak_strain_pct() > p.strain_limit_pct:
            i = p.levels_pct.index(p.peak_strain_pct())
            raise ProtocolError(loc + ("levels_pct", i), f"the level {p.peak_strain_pct():g} % is above strain_limit_pct "
                                f"{p.strain_limit_pct:g} %")
        if p.baseline_s < shortest:
            raise ProtocolError(loc + ("baseline_s",), f"baseline_s is shorter than {MIN_PHASE_TICKS} loop periods ({shortest:g} s)")
        if p.hold_s < shortest:
            raise ProtocolError(loc + ("hold_s",), f"hold_s is shorter than {MIN_PHASE_TICKS} loop periods ({shortest:g} s)")
    if isinstance(p, CyclicProtocol):
        if p.mode == "strain" and p.strain_limit_pct is not None and p.peak_strain_pct() > p.strain_limit_pct:
            raise ProtocolError(loc + ("upper_pct",), f"upper_pct {p.peak_strain_pct():g} is above strain_limit_pct "
                                f"{p.strain_limit_pct:g} %")
        if p.baseline_s < shortest:
            raise ProtocolError(loc + ("baseline_s",), f"baseline_s is shorter than {MIN_PHASE_TICKS} loop periods ({shortest:g} s)")
        lo, hi, rate = p._levels_si()
        if (hi - lo) / rate < shortest:
            field = "rate_pct_per_s" if p.mode == "strain" else "rate_uN_per_s"
            raise ProtocolError(loc + (field,), f"a ramp between the levels at this rate lasts less than {MIN_PHASE_TICKS} "
                                f"loop periods ({shortest:g} s); lower the rate")
    if isinstance(p, RampProtocol) and not p.rate_uN_per_s * UN > 0:
        raise ProtocolError(loc + ("rate_uN_per_s",), f"rate_uN_per_s {p.rate_uN_per_s:g} is too small to run")
    if isinstance(p, RampProtocol) and (p.end_uN - p.start_uN) / p.rate_uN_per_s < shortest:
        raise ProtocolError(loc + ("rate_uN_per_s",), f"the ramp from start_uN to end_uN at this rate lasts less than "
                            f"{MIN_PHASE_TICKS} loop periods ({shortest:g} s)")
    try:
        program = p.program()
    except ValueError as exc:  # e.g. a force or rate so small that it is zero in newtons
        raise ProtocolError(loc, f"the protocol gives no force program the loop can run: {exc}") from exc
    if program.duration_s < shortest:
        raise ProtocolError(loc, f"the protocol lasts {program.duration_s:g} s, less than {MIN_PHASE_TICKS} loop periods")
    return program
