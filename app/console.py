"""The running console: composes storage, the rig, the loop thread, the recorder and the live hub."""

from __future__ import annotations

import json
import logging
from typing import TYPE_CHECKING, Any

from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker

from hardware import Calibration, Rig
from hardware.sim import SimulatedRig, TwinParams

from . import calibrations
from .live import Hub
from .loop import Loop, RigInfo, Ring
from .loop.clock import ScaledClock
from .loop.priority import raise_process_priority
from .loop.process import LoopProcess
from .loop.thread import LoopThread, configure_interpreter
from .loop.watchdog import Watchdog
from .runs.manager import RunManager, SafetyDefaults
from .runs.queue import QueueRunner
from .settings import Settings
from .storage.db import make_engine, make_session_factory, upgrade
from .units import M_PER_UM, PA_PER_MPA, PCT_PER_FRACTION, UM_PER_M, UN_PER_N

if TYPE_CHECKING:
    from .view3d import RigView

log = logging.getLogger(__name__)


class RigSetupError(RuntimeError):
    """The configured rig cannot be built (missing calibration or connection settings)."""


def build_rig(settings: Settings, calibration: Calibration | None = None) -> Rig:
    """The rig backend the settings name; hardware backends need a calibration and their connection settings."""
    if settings.rig_backend == "sim":
        return SimulatedRig(TwinParams(period_s=settings.loop_period_s, seed=settings.twin_seed,
                                       fibril_model=settings.twin_model))
    if calibration is None:
        raise RigSetupError(
            f"rig {settings.rig_name!r} ({settings.rig_backend}) has no selected calibration record: "
            "add one with POST /api/calibrations and select it (or start on the twin, FIBRIL_RIG_BACKEND=sim)")
    if settings.rig_settings_file is None:
        raise RigSetupError(f"the {settings.rig_backend} backend needs FIBRIL_RIG_SETTINGS_FILE (its connection settings as JSON)")
    doc = json.loads(settings.rig_settings_file.read_text())
    if settings.rig_backend == "pi_daq":
        from hardware.pi_daq import PiDaqRig, PiDaqSettings

        doc.setdefault("daq", {}).setdefault("period_s", settings.loop_period_s)
        return PiDaqRig(PiDaqSettings.model_validate(doc), calibration)
    doc.setdefault("period_s", settings.loop_period_s)
    if settings.rig_backend == "gcs":
        from hardware.gcs import GcsRig, GcsSettings

        return GcsRig(GcsSettings.model_validate(doc), calibration)
    from hardware.daq import DaqRig, DaqSettings

    return DaqRig(DaqSettings.model_validate(doc), calibration)


def open_rig(rig: Rig) -> str | None:
    """Open the rig; None, or why it did not open. A rig that does not open leaves the console up, its loop in
    FAULT with that reason (health and the page say it), and a re-arm tries again."""
    try:
        rig.open()
    except Exception as exc:  # noqa: BLE001 — any failure of the device or its driver
        reason = f"the rig did not open: {type(exc).__name__}: {exc}"
        log.error("%s", reason)
        return reason
    return None


class Console:
    """Everything that runs behind the API, started and stopped by the app's lifespan."""

    def __init__(self, settings: Settings, rig: Rig | None = None) -> None:
        self.settings = settings
        # Hardware backends are built in start(), once their calibration can be read from the database.
        self._rig: Rig | None = rig or (build_rig(settings) if settings.rig_backend == "sim" else None)
        self.engine: Engine | None = None
        self.sessions: sessionmaker[Session] | None = None
        capacity = int(settings.ring_seconds / settings.loop_period_s)
        # The loop's own process (settings.loop_process) writes the ring in memory shared with this one.
        self.clock = ScaledClock(settings.twin_time_scale) if settings.twin_time_scale != 1.0 else None
        """the twin's virtual clock when it runs faster than real time (FIBRIL_TWIN_TIME_SCALE), else None"""
        self._loop_process = LoopProcess(capacity, settings.loop_period_s, settings.realtime_priority,
                                         settings.console_priority, settings.loop_priority,
                                         settings.loop_spin_ns, settings.resolved_loop_cpu(),
                                         self.clock) if settings.loop_process else None
        self.ring: Ring = self._loop_process.ring if self._loop_process is not None else Ring(capacity)
        self.loop: Loop | None = None
        self.watchdog: Watchdog | None = None
        self.queue: QueueRunner | None = None
        self.manager: RunManager | None = None
        self.hub = Hub(self.ring, self.state, settings.ws_frame_hz, settings.ws_client_queue)
        self.interrupted_runs: list[int] = []
        self.process_priority: dict[str, Any] = {"requested": False, "granted": False, "detail": "not requested"}
        self.view: RigView | None = None

    @property
    def rig(self) -> RigInfo:
        """The rig in use (hardware backends exist once the console has started; in the loop's process, its proxy)."""
        lp = self._loop_process
        if lp is not None and lp.rig is not None:
            return lp.rig
        if self._rig is None:
            raise RuntimeError("the console has not started its rig yet")
        return self._rig

    def start_storage(self) -> None:
        url = self.settings.resolved_database_url
        if url.startswith("sqlite"):
            self.settings.data_dir.mkdir(parents=True, exist_ok=True)
        upgrade(url)
        self.engine = make_engine(url, self.settings.db_busy_timeout_s)
        self.sessions = make_session_factory(self.engine)

    def start(self) -> None:
        """Migrate the database, open the rig, start the loop and the recorder."""
        configure_interpreter()
        if self.settings.realtime_priority:
            self.process_priority = raise_process_priority(self.settings.console_priority)
        self.start_storage()
        assert self.sessions is not None
        if self._rig is None:
            with self.sessions() as s:
                chosen = calibrations.selected(s, self.settings.rig_name)
            self._rig = build_rig(self.settings, chosen[1] if chosen else None)
        st = self.settings
        assert self._rig is not None
        self.loop = self._start_loop(self._rig)
        safety = SafetyDefaults(strain_max=st.strain_limit_pct / PCT_PER_FRACTION, slew_max_m_per_s=st.slew_max_um_per_s * M_PER_UM,
                                retract_m_per_s=st.retract_um_per_s * M_PER_UM, stuck_ticks=st.stuck_ticks,
                                modulus_range_pa=(st.admission_modulus_mpa[0] * PA_PER_MPA, st.admission_modulus_mpa[1] * PA_PER_MPA),
                                overshoot_limit_pct=st.admission_overshoot_pct)
        self.manager = RunManager(self.sessions, self.rig, self.loop, self.ring, self.hub,
                                  st.writer_interval_s, safety, st.rig_name)
        self.manager.process_priority = self.process_priority
        self.interrupted_runs = self.manager.recover()
        self.queue = QueueRunner(self.sessions, self.manager, self.hub.publish, safety.retract_m_per_s)
        self.queue.recover()
        self.watchdog = Watchdog(self.loop, st.watchdog_s, clock=self.clock)
        self.watchdog.start()
        self.manager.start_recorder()
        self.queue.start()
        if st.viser_enabled:
            self.view = self.start_view()

    def _start_loop(self, rig: Rig) -> Loop:
        """Open the rig and start the loop on it: in a process of its own (which opens and owns the rig) or as a thread."""
        st = self.settings
        if self._loop_process is not None:
            self._loop_process.start(rig)
            loop: Loop = self._loop_process
            what = "the control loop's process did not report ready within 30 s"
        else:
            clock: dict[str, Any] = {"clock": self.clock.now_ns, "sleep": self.clock.sleep} if self.clock is not None else {}
            thread = LoopThread(rig, self.ring, st.loop_period_s, st.realtime_priority, fifo_priority=st.loop_priority,
                                spin_ns=st.loop_spin_ns, open_error=open_rig(rig), **clock)
            thread.start()
            loop = thread
            what = "the control loop did not take its first reading of the rig within 5 s"
        if not loop.wait_ready():
            loop.shutdown()
            raise RuntimeError(what)
        return loop

    def start_view(self) -> RigView:
        """Start the 3D view of the rig (settings.viser_host:viser_port) on the ring."""
        from .view3d import RigView  # viser is imported only by a console that shows the view
        kc = float(self.rig.describe().get("kc_n_per_m", 5.0))

        def length_m() -> float | None:
            return self.manager.active_length_m if self.manager is not None else None

        view = RigView(self.ring, self.settings.viser_host, self.settings.viser_port, kc_n_per_m=kc, length_m=length_m)
        view.start()
        return view

    def stop(self) -> None:
        """End any run cleanly, stop the threads, hold and close the rig."""
        if self.view is not None:
            self.view.stop()
        if self.queue is not None:
            self.queue.shutdown()
        if self.manager is not None:
            self.manager.shutdown()
        if self.watchdog is not None:
            self.watchdog.shutdown()
        if self.loop is not None:
            self.loop.shutdown()  # the loop's process holds and closes its rig as it ends
        if self._rig is not None and self._loop_process is None:
            self._rig.stop()
            self._rig.close()
        if self.engine is not None:
            self.engine.dispose()

    def state(self) -> dict[str, Any]:
        """Rig and run state for the API and live clients (display units)."""
        loop = self.loop
        backend = self._rig.backend if self._rig is not None else self.settings.rig_backend
        rig: dict[str, Any] = {"backend": backend, "state": loop.state.value if loop else "offline"}
        if loop is not None:
            f, x = loop.latest
            rig.update({"force_uN": _finite(f * UN_PER_N), "x_p_um": _finite(x * UM_PER_M), "ticks": loop.ticks,
                        "realtime_priority": loop.priority.get("granted", False),
                        # tick k is due at epoch + k·period on the host's CLOCK_MONOTONIC (to line up other clocks)
                        "loop_epoch_monotonic_ns": loop.epoch_ns or None})
        manager = self.manager
        if manager is not None:
            tare = manager.recorder.last_tare
            rig["tare"] = None if tare is None else {"offset_uN": tare["offset_n"] * UN_PER_N, "at": tare["at"],
                                                     "n_ticks": tare["n_ticks"], "std_uN": tare["std_n"] * UN_PER_N}
            rig["operation"] = manager.recorder.operation
            rig["mounted_sample_id"] = manager.mounted_sample_id
            rig["last_fault"] = manager.last_fault
            rig["stop"] = manager.recorder.last_stop
        run = self.manager.progress() if self.manager is not None else None
        queue = self.queue.state() if self.queue else None
        return {"rig": rig, "run": run, "queue": queue, "view": self.view.info() if self.view else None}


def _finite(v: float) -> float | None:
    return v if v == v and abs(v) != float("inf") else None
