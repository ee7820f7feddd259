"""Terminal display of a queue being run: one progress line per run, its key results when it ends."""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import IO, Any

BAR_WIDTH = 24
REDRAW_S = 0.1          # a terminal line is redrawn at most this often
LOG_EVERY_S = 10.0      # without a terminal, a progress line this often

# (key, label, unit, format) of the key results printed when a run ends
RESULT_FIELDS: tuple[tuple[str, str, str, str], ...] = (
    ("max_force_uN", "max force", "µN", ".4g"),
    ("max_strain_pct", "max strain (from the first tick)", "%", ".3g"),
    ("hold_force_mean_uN", "hold force", "µN", ".4g"),
    ("creep_strain_end_pct", "creep strain at hold end (above the preload)", "%", ".3g"),
    ("overshoot_uN", "overshoot (raw, vs command)", "µN", ".3g"),
    ("overshoot_pct", "overshoot (raw, vs command)", "%", ".3g"),
    ("rise_time_s", "rise time", "s", ".3g"),
    ("settling_time_s", "settling", "s", ".3g"),
    ("settling_band_uN", "settling band ±", "µN", ".3g"),
    ("steady_state_error_uN", "steady-state error", "µN", ".3g"),
    ("smoothed_overshoot_uN", "overshoot (smoothed)", "µN", ".3g"),
    ("smoothed_overshoot_pct", "overshoot (smoothed)", "%", ".3g"),
    ("smoothed_settling_time_2pct_s", "settling 2 % (smoothed)", "s", ".3g"),
    ("smoothed_window_ms", "smoothing window", "ms", ".3g"),
    ("modulus_MPa", "modulus E", "MPa", ".4g"),
    ("modulus_r2", "R² of E", "", ".5g"),
    ("toe_strain_pct", "toe to", "%", ".3g"),
    ("yield_stress_MPa", "yield (0.2 % offset)", "MPa", ".4g"),
    ("yield_strain_pct", "yield strain", "%", ".3g"),
    ("ultimate_stress_MPa", "ultimate strength", "MPa", ".4g"),
    ("strain_at_break_pct", "strain at break", "%", ".3g"),
    ("toughness_MJ_per_m3", "toughness", "MJ/m³", ".3g"),
    ("rupture_force_uN", "rupture force", "µN", ".4g"),
    ("rupture_strain_pct", "rupture strain", "%", ".3g"),
)


def bar(fraction: float, width: int = BAR_WIDTH) -> str:
    """A bar of `width` cells filled to `fraction` (clamped to 0..1)."""
    f = min(1.0, max(0.0, fraction))
    full = int(f * width)
    return "█" * full + ("▌" if f * width - full >= 0.5 else "") + "·" * (width - full - (1 if f * width - full >= 0.5 else 0))


_UNIT_SUFFIXES = ("_MJ_per_m3", "_MPa", "_pct", "_uN", "_s")


def uncertainty_key(key: str) -> str:
    """The key of a figure's standard uncertainty: "modulus_MPa" → "modulus_u_MPa", "creep_strain_end_pct" →
    "creep_strain_end_u_pct" (same unit)."""
    for suffix in _UNIT_SUFFIXES:
        if key.endswith(suffix):
            return f"{key[: -len(suffix)]}_u{suffix}"
    return f"{key}_u"


def results_line(key_results: Mapping[str, Any]) -> str:
    """The key results of a run in one line (display units; a figure with an uncertainty as "v ± u unit")."""
    parts = []
    known = {k for k, *_ in RESULT_FIELDS} | {uncertainty_key(k) for k, *_ in RESULT_FIELDS}
    # A ramp's strain at break is its rupture point's strain: printed once.
    skip = {"rupture_strain_pct"} if isinstance(key_results.get("strain_at_break_pct"), (int, float)) else set()
    for key, label, unit, fmt in RESULT_FIELDS:
        v = key_results.get(key)
        if key in skip:
            continue
        if isinstance(v, (int, float)):
            u = key_results.get(uncertainty_key(key))
            pm = f" ± {u:.2g}" if isinstance(u, (int, float)) and u > 0 else ""
            parts.append(f"{label} {v:{fmt}}{pm} {unit}".rstrip())
        elif key == "settling_time_s" and key in key_results and isinstance(key_results.get("settling_band_uN"), (int, float)):
            parts.append(f"{label} never")  # measured, and still outside the band at the end
    for key, v in key_results.items():
        if key not in known and isinstance(v, (int, float)):
            parts.append(f"{key} {v:.4g}")
    return ", ".join(parts) if parts else "no results"


@dataclass
class RunLine:
    """What is known of one run of the queue."""

    index: int                 # 1-based place in the queue
    count: int
    kind: str
    run_id: int | None = None
    elapsed_s: float = 0.0
    total_s: float | None = None
    phase: str | None = None
    force_uN: float | None = None
    strain: float | None = None
    done: bool = False

    def head(self) -> str:
        rid = f"run {self.run_id}" if self.run_id is not None else "run ?"
        return f"[{self.index}/{self.count}] {rid} {self.kind}"

    def progress(self) -> str:
        """The progress line: bar, elapsed/total, phase, force and strain."""
        total = self.total_s or 0.0
        frac = self.elapsed_s / total if total > 0 else 0.0
        force = f"{self.force_uN:7.3f} µN" if self.force_uN is not None else "     -- µN"
        strain = f"{self.strain * 100:6.2f} %" if self.strain is not None else "    -- %"
        return (f"{self.head()} {bar(frac)} {self.elapsed_s:6.1f}/{total:.1f} s  {(self.phase or ''):<8} "
                f"{force}  strain {strain}")


class QueueView:
    """Prints a queue's progress to `out`: redrawn lines on a terminal, plain lines otherwise."""

    def __init__(self, out: IO[str], tty: bool, width: int = 120) -> None:
        self.out = out
        self.tty = tty
        self.width = width
        self.lines: dict[int, RunLine] = {}       # by queue position
        self.by_run: dict[int, RunLine] = {}
        self.current: RunLine | None = None
        self._drawn = 0.0
        self._logged = 0.0
        self._dirty = False

    # -- model ---------------------------------------------------------------------------
    def set_items(self, items: list[Mapping[str, Any]]) -> None:
        """The queue's items (position, protocol kind) in order."""
        for i, item in enumerate(sorted(items, key=lambda it: it["position"]), start=1):
            if item["position"] not in self.lines:
                kind = (item.get("protocol") or {}).get("kind", "?")
                self.lines[item["position"]] = RunLine(i, len(items), kind)

    def started(self, position: int, run_id: int, total_s: float | None) -> None:
        """A run of the queue started."""
        line = self.lines[position]
        if line.run_id == run_id:
            return
        line.run_id, line.total_s = run_id, total_s
        self.by_run[run_id] = line
        self._finish_line()
        self.current = line
        if not self.tty:
            self.say(f"{line.head()} started ({total_s:.1f} s)" if total_s else f"{line.head()} started")
        self._dirty = True
        self.draw(force=True)

    def state(self, run: Mapping[str, Any] | None) -> None:
        """A state frame's `run` (id, elapsed_s, total_s, phase)."""
        if run is None or self.current is None or run.get("id") != self.current.run_id:
            return
        c = self.current
        c.elapsed_s = float(run.get("elapsed_s") or 0.0)
        c.total_s = run.get("total_s") or c.total_s
        c.phase = run.get("phase")
        self._dirty = True

    def ticks(self, frame: Mapping[str, Any]) -> None:
        """A ticks frame: the latest force and strain of the current run."""
        c = self.current
        if c is None or frame.get("run_id") != c.run_id or not frame.get("n"):
            return
        c.force_uN = float(frame["f_uN"][-1])
        c.strain = float(frame["strain"][-1])
        c.elapsed_s = max(c.elapsed_s, float(frame["t_s"][-1]))
        self._dirty = True

    def ended(self, position: int, run: Mapping[str, Any] | None, status: str, error: str | None = None) -> None:
        """A run (or an item that never became one) ended; prints its outcome and key results."""
        line = self.lines[position]
        if line.done:
            return
        line.done = True
        if run is not None:
            line.run_id = run["id"]
            line.elapsed_s = run["stored_ticks"] * run["period_s"]
            line.total_s = run["expected_ticks"] * run["period_s"]
        if self.current is line:
            self._clear()
            self.current = None
        if run is None:
            self.say(f"{line.head()} {status}{': ' + error if error else ''}")
            return
        reason = run.get("failure_reason")
        self.say(f"{line.head()} {status} after {line.elapsed_s:.1f} s{': ' + reason if reason else ''}")
        self.say(f"    {results_line(run.get('key_results') or {})}")

    # -- output --------------------------------------------------------------------------
    def say(self, text: str) -> None:
        """A permanent line (above the progress line on a terminal)."""
        if self.tty and self.current is not None and self._drawn:
            self._clear()
        self.out.write(text + "\n")
        self.out.flush()
        if self.tty and self.current is not None:
            self._dirty = True
            self.draw(force=True)

    def draw(self, force: bool = False) -> None:
        """Redraw the current run's progress (rate-limited), or log it now and then without a terminal."""
        c = self.current
        if c is None or not self._dirty:
            return
        now = time.monotonic()
        if self.tty:
            if force or now - self._drawn >= REDRAW_S:
                self.out.write("\r" + c.progress()[: self.width - 1].ljust(self.width - 1))
                self.out.flush()
                self._drawn = now
                self._dirty = False
        elif now - self._logged >= LOG_EVERY_S and c.elapsed_s > 0:
            if self._logged:
                self.out.write(c.progress() + "\n")
                self.out.flush()
            self._logged = now

    def _clear(self) -> None:
        if self.tty and self._drawn:
            self.out.write("\r" + " " * (self.width - 1) + "\r")
            self.out.flush()
            self._drawn = 0.0

    def _finish_line(self) -> None:
        if self.current is not None and self.tty:
            self._clear()
