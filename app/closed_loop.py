"""One test's closed loop, tick by tick: read the rig, step command and controller, command the rig.

The same `ClosedLoop.tick` runs under the real-time loop thread and in offline simulation, so
what `fibril simulate` reports is what the console does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controller import ForceController, Program
from hardware import Rig

from .ticks import COL, NCOL, Ring


@dataclass(frozen=True)
class StrainReference:
    """Zero of strain: eps = (x_p − f/K_c − x_p0 + f0/K_c) / L0 (DESIGN.md)."""

    length_m: float
    kc_n_per_m: float


class ClosedLoop:
    """A running test: rig + controller + force program, recording every tick into a ring."""

    def __init__(
        self,
        rig: Rig,
        controller: ForceController,
        program: Program,
        ring: Ring,
        strain: StrainReference,
    ) -> None:
        self.rig = rig
        self.controller = controller
        self.program = program
        self.ring = ring
        self.strain = strain
        self.period_s = rig.period_s
        self.n_ticks = int(round(program.duration_s / rig.period_s))
        self.k = 0
        self.x_p0 = 0.0
        self.f0 = 0.0
        self.last_command = float("nan")

    def start(self) -> None:
        """Take the zero reference from the rig at rest and reset the controller to it."""
        f0, x0 = self.rig.read()
        self.f0, self.x_p0 = f0, x0
        self.controller.reset(x0, f0)
        self.last_command = x0
        self._inv_kc = 1.0 / self.strain.kc_n_per_m
        self._inv_l0 = 1.0 / self.strain.length_m
        self._strain0 = x0 - f0 * self._inv_kc
        self.k = 0

    @property
    def done(self) -> bool:
        return self.k >= self.n_ticks

    def tick(self, late_s: float = 0.0) -> None:
        """One period of the test; appends its row to the ring."""
        k = self.k
        t = k * self.period_s
        f, x = self.rig.read()
        f_cmd = self.program.value(t)
        ctrl = self.controller
        u = ctrl.step(f_cmd, f, x)
        self.rig.command(u)
        self.last_command = u
        ring = self.ring
        head = ring.head
        base = (head % ring.capacity) * NCOL
        d = ring.data
        d[base] = k
        d[base + 1] = t
        d[base + 2] = f_cmd
        d[base + 3] = f
        d[base + 4] = u
        d[base + 5] = x
        d[base + 6] = (x - f * self._inv_kc - self._strain0) * self._inv_l0
        d[base + 7] = ctrl.x_ff
        d[base + 8] = ctrl.x_fb
        d[base + 9] = ctrl.f_cmp
        d[base + 10] = late_s
        ring.head = head + 1
        self.k = k + 1


def run_offline(loop: ClosedLoop) -> NDArray[np.float64]:
    """Run a whole test as fast as possible (virtual time); returns its rows (n_ticks × NCOL)."""
    loop.start()
    first = loop.ring.head
    tick = loop.tick
    for _ in range(loop.n_ticks):
        tick()
    return loop.ring.rows(first, loop.ring.head)


def column(rows: NDArray[np.float64], name: str) -> NDArray[np.float64]:
    """One named column of tick rows."""
    return rows[:, COL[name]]
