"""A database another program holds locked (a DB browser with unsaved edits, a long backup) past the busy timeout:
the run is never left pending, its live ticks flow meanwhile, and every event and tick is stored once it is free."""

from __future__ import annotations

import logging
import sqlite3
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from fibril_runs import add_sample

from app.console import Console
from app.loop import COL
from app.protocols import StepProtocol
from app.runs.manager import read_rows
from app.runs.state import RunStatus
from app.settings import Settings
from app.storage.models import Run
from controller import ControllerKind, ControllerSettings


def _hold_lock(db: Path, seconds: float, held: threading.Event) -> None:
    con = sqlite3.connect(db, timeout=5, isolation_level=None)
    con.execute("BEGIN EXCLUSIVE")
    held.set()
    time.sleep(seconds)
    con.execute("COMMIT")
    con.close()


@pytest.mark.parametrize("when", ["start", "end"])
def test_a_locked_database_delays_storing_a_run_never_loses_it(tmp_path: Path, caplog: pytest.LogCaptureFixture,
                                                                 when: str) -> None:
    s = Settings(data_dir=tmp_path, viser_enabled=False, loop_process=False, watchdog_s=0.25, db_busy_timeout_s=0.1,
                 twin_model="paper")  # type: ignore[arg-type]
    c = Console(s)
    c.start()
    try:
        assert c.manager is not None and c.sessions is not None and c.loop is not None
        sid = add_sample(c)
        held = threading.Event()
        duration = 1.0
        lock_s = 1.5  # fifteen busy timeouts
        caplog.set_level(logging.WARNING, logger="app.runs.recorder")
        run_id = c.manager.start(sid, StepProtocol(step_at_s=0.2, duration_s=duration), None,
                                 ControllerSettings(kind=ControllerKind.TWO_DOF_MEC))
        if when == "end":
            deadline = time.monotonic() + 10
            while c.loop.active_k < 800:  # near the end: the end and the last chunks meet the lock
                assert time.monotonic() < deadline
                time.sleep(0.005)
        locker = threading.Thread(target=_hold_lock, args=(tmp_path / "fibril.sqlite", lock_s, held))
        locker.start()
        assert held.wait(5)
        t_lock = time.monotonic()
        while time.monotonic() - t_lock < lock_s - 0.3:
            time.sleep(0.02)
        assert c.manager.recorder.database_waiting_since is not None, "the recorder met the lock"
        locker.join()
        deadline = time.monotonic() + 15
        while True:
            with c.sessions() as ses:
                run = ses.get(Run, run_id)
                assert run is not None
                if RunStatus(run.status).finished:
                    break
            assert time.monotonic() < deadline, f"run still {run.status}"
            time.sleep(0.05)
        assert run.status == "completed" and run.started_at is not None
        rows = read_rows(c.sessions, run_id)
        assert rows.shape[0] == run.stored_ticks == run.expected_ticks == round(duration / s.loop_period_s)
        np.testing.assert_array_equal(rows[:, COL["seq"]], np.arange(rows.shape[0]))
        assert any("the database refuses writes" in r.message for r in caplog.records)
        assert any("takes writes again" in r.message for r in caplog.records)
        assert c.manager.recorder.database_waiting_since is None
    finally:
        c.stop()
