"""The run queue: starts queued runs one after the other whenever the rig is idle.

A queue runs its items in order. After each run the piezo returns to that run's start position
at the console's retract rate (unloading the fibril); between runs the queue then rests
`rest_s` before the next start. While a queue is running it holds the rig: a run started by
hand gets 409. A paused queue lets its current run finish and starts nothing new (and holds
nothing). On a restart of the console a queue that was running is paused, the run it had
going becomes interrupted, and its pending items stay pending.
"""

from __future__ import annotations

import logging
import threading
import time
from enum import Enum
from typing import Any, Callable

from sqlalchemy import or_, select
from sqlalchemy.orm import Session, sessionmaker

from controller import ControllerSettings

from ..errors import Conflict, NotFound, Unprocessable
from ..loop import Retract, RigState
from ..protocols import protocol_adapter
from ..sequences import QueueCreate
from ..storage.models import QueueItem, Run, RunQueue, utcnow
from .manager import RunManager
from .state import RunStatus

log = logging.getLogger(__name__)


class QueueStatus(str, Enum):
    """Lifecycle of a queue."""

    PENDING = "pending"
    RUNNING = "running"
    PAUSED = "paused"
    COMPLETED = "completed"
    CANCELLED = "cancelled"
    FAILED = "failed"


_OPEN = (QueueStatus.PENDING.value, QueueStatus.RUNNING.value, QueueStatus.PAUSED.value)

ESTOP_REASON = "e-stop: the queue paused; re-arm the rig, then resume the queue to go on with its next item"
"""Reason stored on a queue an e-stop paused (re-arming alone never starts a queued run)."""
FAULT_REASON = "rig fault: the queue paused; re-arm the rig, then resume the queue to go on with its next item"


def _halted(q: RunQueue) -> bool:
    """The queue was paused by an e-stop or a fault: its aborted run is no failure of the queue's."""
    return q.status == QueueStatus.PAUSED.value and q.reason in (ESTOP_REASON, FAULT_REASON)


class QueueRunner:
    """Owns the queues: creation, pause/resume/cancel, and the thread that starts their runs."""

    def __init__(
        self,
        sessions: sessionmaker[Session],
        manager: RunManager,
        publish: Callable[[dict[str, Any]], None],
        retract_m_per_s: float,
        poll_s: float = 0.05,
    ) -> None:
        self.sessions = sessions
        self.manager = manager
        self.publish = publish
        self.retract_m_per_s = retract_m_per_s
        self.poll_s = poll_s
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._rest_until = 0.0
        self._retract_sent = False
        self._summary: dict[str, Any] | None = None
        self._thread = threading.Thread(target=self._run, name="fibril-queue", daemon=True)
        manager.estop_listeners.append(self.on_estop)

    def _mine(self) -> Any:
        """The condition on queues that are this console's: its rig's (and those from before rigs were named)."""
        return or_(RunQueue.rig_name == self.manager.rig_name, RunQueue.rig_name.is_(None))

    # -- lifecycle -------------------------------------------------------------------------
    def recover(self) -> None:
        """After a restart: running queues pause; items left running take their run's status."""
        with self.sessions() as s:
            for q in s.scalars(select(RunQueue).where(RunQueue.status == QueueStatus.RUNNING.value, self._mine())).all():
                q.status = QueueStatus.PAUSED.value
                q.reason = "the console restarted while the queue ran; resume it to go on"
            for item in s.scalars(select(QueueItem).join(RunQueue).where(QueueItem.status == "running",
                                                                          self._mine())).all():
                run = s.get(Run, item.run_id) if item.run_id else None
                item.status = run.status if run is not None else RunStatus.INTERRUPTED.value
            s.commit()

    def start(self) -> None:
        self._thread.start()

    def shutdown(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread.is_alive():
            self._thread.join(2.0)

    # -- requests from the API -------------------------------------------------------------
    def create(self, body: QueueCreate) -> int:
        """Validate every item as a manual run is validated (`RunPlanner.plan`) and store the queue."""
        with self.sessions() as s:
            items = []
            for i, it in enumerate(body.items):
                loc: tuple[str | int, ...] = ("body", "items", i)
                # The manager's own planner: an item is refused here for whatever would refuse it at its start.
                planned = self.manager.planner.plan(s, it.sample_id, it.protocol, it.protocol_id, it.controller, loc,
                                                    allow_ruptured=it.allow_ruptured)
                items.append(QueueItem(position=i, sample_id=planned.sample.id,
                                       protocol=planned.protocol.model_dump(mode="json"),
                                       controller=it.controller.model_dump(mode="json"),
                                       allow_ruptured=it.allow_ruptured, status="pending"))
            q = RunQueue(name=body.name, status=QueueStatus.PENDING.value, rig_name=self.manager.rig_name, rest_s=body.rest_s,
                         stop_on_failure=body.stop_on_failure, items=items)
            s.add(q)
            s.commit()
            qid = q.id
        self.publish({"type": "queue", "event": "created", "queue_id": qid})
        self.wake()
        return qid

    def _get(self, s: Session, queue_id: int) -> RunQueue:
        q = s.get(RunQueue, queue_id)
        if q is None:
            raise NotFound(f"queue {queue_id} does not exist")
        if q.rig_name is not None and q.rig_name != self.manager.rig_name:
            raise Conflict(f"queue {queue_id} belongs to rig {q.rig_name!r}; its own console pauses, resumes or cancels "
                           f"it (this one runs rig {self.manager.rig_name!r})")
        return q

    def pause(self, queue_id: int) -> None:
        with self._lock, self.sessions() as s:
            q = self._get(s, queue_id)
            if q.status not in (QueueStatus.RUNNING.value, QueueStatus.PENDING.value):
                raise Conflict(f"queue {queue_id} is {q.status}; only a pending or running queue can be paused")
            q.status = QueueStatus.PAUSED.value
            q.reason = "paused by the operator"
            s.commit()
            if self.manager.held_by == queue_id:
                self.manager.held_by = None
        self.publish({"type": "queue", "event": "paused", "queue_id": queue_id})
        self.wake()

    def resume(self, queue_id: int) -> None:
        with self._lock, self.sessions() as s:
            q = self._get(s, queue_id)
            if q.status != QueueStatus.PAUSED.value:
                raise Conflict(f"queue {queue_id} is {q.status}, not paused")
            state = self.manager.loop.state
            if state in (RigState.ESTOPPED, RigState.FAULT):
                raise Conflict(f"the rig is {state.value}; re-arm it before resuming queue {queue_id}")
            other = s.scalar(select(RunQueue.id).where(RunQueue.status == QueueStatus.RUNNING.value, self._mine()))
            if other is not None:
                raise Conflict(f"queue {other} is running; pause or cancel it first")
            q.status = QueueStatus.RUNNING.value
            q.reason = None
            s.commit()
        self.publish({"type": "queue", "event": "resumed", "queue_id": queue_id})
        self.wake()

    def on_estop(self, reason: str = "e-stop") -> None:
        """An e-stop: every pending or running queue pauses with the reason and lets go of the rig.

        Called by the manager right after the e-stop went to the loop, so no queued run can start
        between the e-stop and the re-arm, nor because of the re-arm.
        """
        with self._lock:
            self._halt(ESTOP_REASON)

    def _halt(self, reason: str) -> None:
        with self.sessions() as s:
            halted = s.scalars(select(RunQueue).where(RunQueue.status.in_(
                (QueueStatus.PENDING.value, QueueStatus.RUNNING.value)), self._mine())).all()
            for q in halted:
                q.status = QueueStatus.PAUSED.value
                q.reason = reason
            s.commit()
            ids = [q.id for q in halted]
        if ids:
            self.manager.held_by = None
            # After the resume: back to the start position and the rest, as after any run.
            self._rest_until = float("inf")
            self._retract_sent = False
        for qid in ids:
            self.publish({"type": "queue", "event": "paused", "queue_id": qid, "reason": reason})

    def cancel(self, queue_id: int) -> None:
        """Cancel a queue: its running run is aborted, its pending items are cancelled."""
        with self._lock, self.sessions() as s:
            q = self._get(s, queue_id)
            if q.status not in _OPEN:
                raise Conflict(f"queue {queue_id} is {q.status} already")
            running = [i for i in q.items if i.status == "running"]
            for item in q.items:
                if item.status == "pending":
                    item.status = "cancelled"
            q.status = QueueStatus.CANCELLED.value
            q.reason = "cancelled by the operator"
            q.ended_at = utcnow()
            s.commit()
            if self.manager.held_by == queue_id:
                self.manager.held_by = None
        for item in running:
            if item.run_id is not None and self.manager.active_run_id == item.run_id:
                try:
                    self.manager.abort(item.run_id, f"queue {queue_id} was cancelled")
                except Conflict:
                    pass
                # Answer with the aborted run's final state, not a stale "running".
                self.manager.wait_idle(2.0)
                with self._lock, self.sessions() as s:
                    self._sync_items(s)
        self.publish({"type": "queue", "event": "cancelled", "queue_id": queue_id})
        self.wake()

    def state(self) -> dict[str, Any] | None:
        """The open queue (pending, running or paused) as of the last cycle, for the live view."""
        return self._summary

    def _compute_summary(self) -> dict[str, Any] | None:
        with self.sessions() as s:
            q = s.scalars(select(RunQueue).where(RunQueue.status.in_(_OPEN), self._mine()).order_by(RunQueue.id)).first()
            if q is None:
                return None
            done = sum(1 for i in q.items if i.status not in ("pending", "running"))
            current = next((i.position for i in q.items if i.status == "running"), None)
            return {"id": q.id, "name": q.name, "status": q.status, "items": len(q.items), "done": done,
                    "current_position": current}

    # -- the thread ------------------------------------------------------------------------
    def _run(self) -> None:
        # Poll while a queue is open or one of its runs is still going; otherwise sleep until told.
        while not self._stop.is_set():
            busy = True
            try:
                with self._lock:
                    self._step()
                self._summary = self._compute_summary()
                busy = self._summary is not None or self._running_items()
            except Exception:  # noqa: BLE001 — the queue thread must outlive one bad cycle
                log.exception("queue cycle failed")
            if busy:
                self._stop.wait(self.poll_s)
            else:
                self._wake.wait(1.0)
                self._wake.clear()

    def _running_items(self) -> bool:
        with self.sessions() as s:
            return s.scalar(select(QueueItem.id).join(RunQueue).where(QueueItem.status == "running", self._mine())
                            .limit(1)) is not None

    def wake(self) -> None:
        """Look at the queues now (after a change made through the API)."""
        self._wake.set()

    def _finish_item(self, q: RunQueue, item: QueueItem, s: Session) -> Run | None:
        """If the item's run has ended, record its status on the item, announce it, and return the run."""
        run = s.get(Run, item.run_id) if item.run_id else None
        if run is None or not RunStatus(run.status).finished:
            return None
        item.status = run.status
        s.commit()
        self.publish({"type": "queue", "event": "item_ended", "queue_id": q.id, "position": item.position,
                      "run_id": run.id, "status": run.status})
        return run

    def _sync_items(self, s: Session) -> None:
        """Runs of paused or cancelled queues still end: record how (a paused queue also stops on failure)."""
        items = s.scalars(select(QueueItem).join(RunQueue).where(
            QueueItem.status == "running", RunQueue.status != QueueStatus.RUNNING.value, self._mine())).all()
        for q in {item.queue for item in items}:
            for item in q.items:
                run = self._finish_item(q, item, s) if item.status == "running" else None
                if run is None:
                    continue
                failed = run.status != RunStatus.COMPLETED.value
                if q.status != QueueStatus.PAUSED.value:
                    continue
                if failed and q.stop_on_failure and not _halted(q):
                    for other in q.items:
                        if other.status == "pending":
                            other.status = "cancelled"
                    self._close(q, s, QueueStatus.FAILED, "a run did not complete and the queue stops on failure")
                else:
                    self._rest_until = float("inf")
                    self._retract_sent = False

    def _step(self) -> None:
        state = self.manager.loop.state
        if state in (RigState.ESTOPPED, RigState.FAULT):
            # However the rig got there (an e-stop, the watchdog, a dead loop process): no queue goes on by itself.
            self._halt(ESTOP_REASON if state is RigState.ESTOPPED else FAULT_REASON)
        with self.sessions() as s:
            self._sync_items(s)
            q = s.scalars(select(RunQueue).where(RunQueue.status == QueueStatus.RUNNING.value, self._mine())
                          .order_by(RunQueue.id)).first()
            if q is None:
                q = s.scalars(select(RunQueue).where(RunQueue.status == QueueStatus.PENDING.value, self._mine())
                              .order_by(RunQueue.id)).first()
                if q is None:
                    self.manager.held_by = None
                    return
                q.status = QueueStatus.RUNNING.value
                q.started_at = utcnow()
                s.commit()
                self._rest_until = 0.0
                self.publish({"type": "queue", "event": "started", "queue_id": q.id})
            self.manager.held_by = q.id
            running = next((i for i in q.items if i.status == "running"), None)
            if running is not None:
                run = self._finish_item(q, running, s)
                if run is None:
                    return
                self._after_run(q, s, failed=run.status != RunStatus.COMPLETED.value)
                return
            if not self._ready_for_next(q):
                return
            nxt = next((i for i in q.items if i.status == "pending"), None)
            if nxt is None:
                self._close(q, s, QueueStatus.COMPLETED, None)
                return
            try:
                run_id = self.manager.start(nxt.sample_id, protocol_adapter.validate_python(nxt.protocol), None,
                                            ControllerSettings.model_validate(nxt.controller), queue_id=q.id,
                                            allow_ruptured=nxt.allow_ruptured)
            except Exception as exc:  # noqa: BLE001 — whatever refuses the item fails it; the queue must not retry it forever
                if isinstance(exc, Conflict) and self.manager.active_run_id is not None:
                    return  # the rig is still busy; try again next cycle
                if not isinstance(exc, (NotFound, Unprocessable, Conflict)):
                    log.exception("queue %s: item %s could not start", q.id, nxt.position)
                nxt.status = RunStatus.FAILED.value
                nxt.error = exc.message if isinstance(exc, Unprocessable) else str(exc) or type(exc).__name__
                s.commit()
                self.publish({"type": "queue", "event": "item_ended", "queue_id": q.id, "position": nxt.position,
                              "status": "failed", "error": nxt.error})
                self._after_run(q, s, failed=True)
                return
            nxt.status = "running"
            nxt.run_id = run_id
            s.commit()
            self._retract_sent = False
            self.publish({"type": "queue", "event": "item_started", "queue_id": q.id, "position": nxt.position,
                          "run_id": run_id})

    def _after_run(self, q: RunQueue, s: Session, failed: bool) -> None:
        if failed and q.stop_on_failure:
            for item in q.items:
                if item.status == "pending":
                    item.status = "cancelled"
            self._close(q, s, QueueStatus.FAILED, "a run did not complete and the queue stops on failure")
            return
        if not any(i.status == "pending" for i in q.items):
            self._unload()
            self._close(q, s, QueueStatus.COMPLETED, None)
            return
        self._rest_until = float("inf")  # set once the piezo is back at the start position
        self._retract_sent = False

    def _unload(self) -> None:
        """Back to the last run's start position at the retract rate (the fibril unloaded)."""
        target = self.manager.last_start_position_m
        loop = self.manager.loop
        if target is not None and loop.state is RigState.IDLE and self.manager.active_run_id is None:
            loop.submit(Retract(target, self.retract_m_per_s))

    def _ready_for_next(self, q: RunQueue) -> bool:
        loop = self.manager.loop
        if self.manager.active_run_id is not None:
            return False
        if self._rest_until == 0.0:
            return loop.state is RigState.IDLE
        if not self._retract_sent:
            self._unload()
            self._retract_sent = True
            return False
        if loop.state is RigState.RETRACTING or loop.pending_commands:
            return False
        if self._rest_until == float("inf"):
            self._rest_until = time.monotonic() + q.rest_s
        if time.monotonic() < self._rest_until or loop.state is not RigState.IDLE:
            return False
        self._rest_until = 0.0
        return True

    def _close(self, q: RunQueue, s: Session, status: QueueStatus, reason: str | None) -> None:
        q.status = status.value
        q.reason = reason
        q.ended_at = utcnow()
        s.commit()
        self.manager.held_by = None
        self._rest_until = 0.0
        self.publish({"type": "queue", "event": status.value, "queue_id": q.id, "reason": reason})
