"""One test's closed loop, tick by tick: read the rig, step command and controller, command the rig.

The same `ClosedLoop.tick` runs under the real-time loop thread and in offline simulation, so
what `fibril simulate` reports is what the console does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controller import ForceController, Program
from controller.safety import OK, RUPTURE, UNTRUSTED, LimitMonitor, RuptureDetector
from controller.strain import StrainController
from hardware import ClockPaced, Rig

from .columns import COL, NCOL
from .ring import Ring, pack_row

_ROW_BYTES = 8 * NCOL
_NAN = float("nan")


@dataclass(frozen=True)
class StrainReference:
    """Zero of strain: eps = (x_p − f/K_c − x_p0 + f0/K_c) / L0 from the run's start (docs/api.md, Strain), or, with
    `slack_position_m`, eps = (x_p − f/K_c − x_slack) / L0 from the sample's measured slack position and length."""

    length_m: float
    kc_n_per_m: float
    slack_position_m: float | None = None


@dataclass(frozen=True)
class LoopPlan:
    """The parts of a test, built off the loop thread (filters discretised); the loop wires them to its rig and ring.

    Plain picklable objects, so a plan can travel to a loop running in another process.
    """

    controller: ForceController | StrainController
    """a force controller, or the strain controller (then `program` is a strain program, docs/controllers.md)."""
    program: Program
    strain: StrainReference
    monitor: LimitMonitor | None = None
    rupture: RuptureDetector | None = None
    approach_ticks: int = 0
    """The gentle start: the force command ramps from the force at the start to the programme's first setpoint over
    this many ticks (`approach_ticks_for`), then the programme starts (0: at once)."""

    def n_ticks(self, period_s: float) -> int:
        """Ticks the test lasts at this loop period (the approach included)."""
        return self.approach_ticks + int(round(self.program.duration_s / period_s))

    def build(self, rig: Rig, ring: Ring) -> ClosedLoop:
        """The closed loop of this plan on `rig`, recording into `ring` (not started)."""
        return ClosedLoop(rig, self.controller, self.program, ring, self.strain, self.monitor, self.rupture,
                          self.approach_ticks)


MIN_APPROACH_TICKS = 5
MIN_APPROACH_N = 20e-9
"""An approach shorter than this many ticks, or across less than this force (the sensor's noise), is no jolt: the
programme then starts at once."""


def approach_ticks_for(f_now_n: float, program: Program, rate_n_per_s: float, period_s: float) -> int:
    """Ticks of the gentle start from `f_now_n` to the programme's first setpoint at `rate_n_per_s` (0 for a step
    too small to matter: under `MIN_APPROACH_TICKS` ticks or `MIN_APPROACH_N`)."""
    if not (rate_n_per_s > 0 and math.isfinite(f_now_n)):
        return 0
    df = abs(program.value(0.0) - f_now_n)
    n = int(math.ceil(df / (rate_n_per_s * period_s)))
    return 0 if n < MIN_APPROACH_TICKS or df < MIN_APPROACH_N else n


class ClosedLoop:
    """A running test: rig + controller + force program, recording every tick into a ring.

    Its ticks: first the approach (`approach_ticks`, the force command ramping from the force at the start to the
    programme's first setpoint; their `t_s` is negative, programme time before its zero), then the programme. While
    held (`hold()`) the force command stays where it was and the programme's clock (`t_s`) stops; `held_ticks`
    counts those ticks.
    """

    def __init__(
        self,
        rig: Rig,
        controller: ForceController | StrainController,
        program: Program,
        ring: Ring,
        strain: StrainReference,
        monitor: LimitMonitor | None = None,
        rupture: RuptureDetector | None = None,
        approach_ticks: int = 0,
    ) -> None:
        self.rig = rig
        self.approach_ticks = approach_ticks
        self.held = False
        self.held_ticks = 0
        self.force_offset = 0.0
        self.monitor = monitor
        self.rupture = rupture
        self._mec = controller.use_mec
        self._strain_mode = isinstance(controller, StrainController)
        """The program is a strain reference: no force command is recorded (NaN), the rupture detector watches
        the controller's `f_watch`."""
        self._refusable = hasattr(controller, "refused")
        """`auto` may refuse to go on after its probe (`on_untrusted="refuse"`)."""
        self.controller = controller
        self.program = program
        self.ring = ring
        self.strain = strain
        self.period_s = rig.period_s
        self.program_ticks = int(round(program.duration_s / rig.period_s))
        self.n_ticks = self.program_ticks
        self.k = 0
        self.x_p0 = 0.0
        self.f0 = 0.0
        self.last_command = float("nan")
        self.last_f = 0.0
        self.last_x = float("nan")
        """(force [N], position [m]) the latest tick read."""
        self._paced = False
        self.stop_code = OK
        """Why the test stopped early (a `controller.safety` code), OK while it runs."""

    def start(self, reading: tuple[float, float] | None = None, force_offset_n: float = 0.0) -> None:
        """Take the zero reference at rest and reset the controller to it.

        `reading` is the (force [N], position [m]) the loop read in its latest tick; without it the rig
        is read here (offline runs). The loop passes it so that every tick reads the rig once: on a
        clock-paced rig a second read in one tick would wait a whole period for the next edge. `force_offset_n` is the
        tare: subtracted from every force read (a `reading` given is tared already).
        """
        self.force_offset = force_offset_n
        if reading is None:
            f_raw, x_raw = self.rig.read()
            reading = (f_raw - force_offset_n, x_raw)
        f0, x0 = reading
        self.f0, self.x_p0 = f0, x0
        self.last_f, self.last_x = f0, x0
        rig = self.rig
        self._paced = isinstance(rig, ClockPaced) and rig.paced_by_hardware
        self.controller.reset(x0, f0)
        self.last_command = x0
        self._inv_kc = 1.0 / self.strain.kc_n_per_m
        self._inv_l0 = 1.0 / self.strain.length_m
        ref = self.strain.slack_position_m
        self._strain0 = x0 - f0 * self._inv_kc if ref is None else ref
        f1 = self.program.value(0.0)
        n_a = self.approach_ticks
        self._approach_df = (f1 - f0) / n_a if n_a else 0.0
        self.n_ticks = n_a + self.program_ticks
        self.held = False
        self.held_ticks = 0
        self._held_cmd = f1
        # Bound once for the tick.
        self._read = self.rig.read
        self._command = self.rig.command
        self._value = self.program.value
        self._step = self.controller.step
        self.k = 0
        self.stop_code = OK
        if self.monitor is not None:
            self.monitor.reset()
        if self.rupture is not None:
            self.rupture.reset()

    @property
    def done(self) -> bool:
        return self.k >= self.n_ticks + self.held_ticks

    def hold(self) -> float:
        """Stop the programme's clock and hold the force command of the latest tick; returns programme time [s]."""
        j = self.k - 1 - self.held_ticks  # the latest tick's place in the programme
        if not self.held:
            self._held_cmd = self._command_at(j) if j >= 0 else self.f0
        self.held = True
        return (j - self.approach_ticks) * self.period_s

    def resume(self) -> None:
        self.held = False

    @property
    def held_command(self) -> float:
        """The force command a hold keeps [N]."""
        return self._held_cmd

    def _command_at(self, j: int) -> float:
        n_a = self.approach_ticks
        if j < n_a:
            return self.f0 + self._approach_df * (j + 1)
        return self._value((j - n_a) * self.period_s)

    def tick(self, late_s: float = 0.0) -> int:
        """One period of the test; appends its row to the ring. Returns a stop code (OK = 0 goes on).

        On a limit or a rupture the piezo holds its last command in this very tick, and the
        tick is still recorded.
        """
        k = self.k
        f, x = self._read()
        f -= self.force_offset
        if self._paced:
            late_s = self.rig.late_s  # type: ignore[attr-defined]
        self.last_f = f
        self.last_x = x
        strain = (x - f * self._inv_kc - self._strain0) * self._inv_l0
        n_a = self.approach_ticks
        if self.held:
            self.held_ticks += 1
        j = k - self.held_ticks  # the ticks the programme (approach included) has run
        t = (j - n_a) * self.period_s
        if self.held:
            f_cmd = self._held_cmd
        elif j < n_a:
            f_cmd = self.f0 + self._approach_df * (j + 1)
        else:
            f_cmd = self._value(t)
        ctrl = self.controller
        monitor = self.monitor
        last = self.last_command
        code = OK if monitor is None else monitor.check_reading(f, x, strain)
        if code == OK:
            u = self._step(f_cmd, f, x)
            rupture = self.rupture
            if self._refusable and ctrl.refused is not None:
                code = UNTRUSTED
                u = last
            elif rupture is not None and rupture.update(f, ctrl.f_watch if self._strain_mode else f_cmd,  # type: ignore[union-attr]
                                                        ctrl.f_cmp if self._mec else None):
                code = RUPTURE
                u = last
            elif monitor is not None:
                u = monitor.limit_command(u, last)
                code = monitor.check_command(u)
                if code != OK:
                    u = last
        else:
            u = last
        self._command(u)
        self.last_command = u
        ring = self.ring
        head = ring.head
        pack_row(ring.data, (head % ring.capacity) * _ROW_BYTES,
                 k, t, _NAN if self._strain_mode else f_cmd, f, u, x, strain, ctrl.x_ff, ctrl.x_fb, ctrl.f_cmp, late_s)
        ring.head = head + 1
        self.k = k + 1
        if code != OK:
            self.stop_code = code
        return code


def run_offline(loop: ClosedLoop) -> NDArray[np.float64]:
    """Run a whole test as fast as possible (virtual time); returns its rows (n_ticks × NCOL)."""
    loop.start()
    first = loop.ring.head
    tick = loop.tick
    for _ in range(loop.n_ticks):  # approach included
        if tick():
            break
    return loop.ring.rows(first, loop.ring.head)


def column(rows: NDArray[np.float64], name: str) -> NDArray[np.float64]:
    """One named column of tick rows."""
    return rows[:, COL[name]]
