"""The paper's Fig. 7/8 pair for simulated step experiments: piezo position and force against time."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from controller import ControllerKind

from .simulation import CONTROLLER_LABELS, SimulationResult
from .units import UM_PER_M, UN_PER_N

# The paper's colours: FB only blue, 2-DOF w/o MEC green, 2-DOF w/ MEC black, command red; auto orange.
_COLOURS = {ControllerKind.FB: "tab:blue", ControllerKind.TWO_DOF: "tab:green", ControllerKind.TWO_DOF_MEC: "black",
            ControllerKind.AUTO: "tab:orange"}


def plot_step_pair(results: Sequence[SimulationResult], path: str | Path, title: str | None = None) -> None:
    """Write a PNG: (a) piezo position [µm] and (b) force [µN] vs time [s], every result, the command in red."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not results:
        raise ValueError("nothing to plot")
    fig, (ax_x, ax_f) = plt.subplots(2, 1, figsize=(7.0, 6.0), sharex=True, constrained_layout=True)
    try:
        for res in results:
            kind = res.experiment.controller
            t = res.column("t_s")
            colour = _COLOURS[kind]
            label = CONTROLLER_LABELS[kind]
            ax_x.plot(t, res.column("x_p_m") * UM_PER_M, color=colour, lw=1.0, label=label)
            ax_f.plot(t, res.column("f_n") * UN_PER_N, color=colour, lw=0.8, label=label)
        first = results[0]
        ax_f.plot(first.column("t_s"), first.column("f_cmd_n") * UN_PER_N, color="red", lw=1.2, label="command")
        ax_x.set_ylabel("piezo position x_p [µm]")
        ax_x.set_title("(a) Position response", fontsize=10)
        ax_f.set_ylabel("force f_c [µN]")
        ax_f.set_xlabel("time [s]")
        ax_f.set_title("(b) Force response", fontsize=10)
        for ax in (ax_x, ax_f):
            ax.grid(True, lw=0.3)
            ax.legend(fontsize=8, loc="lower right")
        if title:
            fig.suptitle(title, fontsize=11)
        fig.savefig(path, dpi=90)
    finally:
        plt.close(fig)
