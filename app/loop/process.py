"""The control loop in a process of its own, behind the loop thread's interface.

Inside one Python process every thread shares the GIL, so the loop thread waits whenever another
thread holds it — and on a shared machine that thread may be preempted, or its core taken by the
hypervisor, for milliseconds. Measured on a 2-core machine (benchmarks/console_load.py, 3
websocket clients + 10 GET/s): loop p99 lateness 130–277 µs as a thread of the console, median
4 µs (at most 96) in a process of its own. So the console runs `LoopThread` in a child process
started afresh (not forked: the console has threads by then) and talks to it like this:

    ring + status   shared memory (a memfd mapped by both): the child writes, the console reads
    commands        pickled over a socket pair; a mailer thread in the child queues them for the loop
    events          the loop's events, forwarded by the mailer over the same socket
    rig calls       `describe()` and `mount()` run in the child on the real rig (request/reply)

The loop thread is the only thread of the child that runs on its own: the mailer sleeps in the
kernel until a message arrives or the loop wakes it (a byte on a pipe when it queues an event),
so no other thread asks the child's GIL periodically. The watchdog runs in the console, reading
the heartbeat from shared memory.

The child is `python -m app.loop.process` started with the socket and the memfd as its only open
descriptors (not `multiprocessing`'s spawn, which would import the console's main script again).

The child owns the rig: it opens it, runs the loop, and on shutdown (or when the
console's end of the socket closes, e.g. the console was killed) holds and closes it. Should the
child die, the console sees the socket close, reports the rig in FAULT and fails the active run
with every tick the ring holds.
"""

from __future__ import annotations

import ctypes
import itertools
import logging
import mmap
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from multiprocessing.connection import Connection, wait
from pathlib import Path
from typing import Any

from hardware import FibrilMount, Rig, RigLimits

from .clock import ScaledClock
from .messages import (
    ChildFailed,
    ChildReady,
    ChildStart,
    Closed,
    Command,
    EventKind,
    Fault,
    FromChild,
    LoopEvent,
    Quit,
    RigCall,
    RigReply,
    ToChild,
)
from .priority import raise_process_priority, single_threaded_numerics
from .ring import SharedRing, ring_bytes
from .status import LoopStatus, RigState, StatusReadings
from .thread import LoopThread, configure_interpreter

log = logging.getLogger(__name__)

SINGLE_THREADED_NUMERICS = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
"""No BLAS worker pool in the loop's process: its workers would be real-time threads too, and a
pool spinning for work at SCHED_FIFO never yields its core to the other threads of its priority
(seen: the twin's set-up stuck in expm at 95 % CPU while a second console did the same on the
other core). The loop's numerics are 2×2 to 6×6 matrices."""

_HEAD_AT = LoopStatus.SIZE
_ROWS_AT = 128


def _layout(capacity: int) -> int:
    """Bytes of the shared block: status (64), ring head (8), padding to 128, rows."""
    return _ROWS_AT + ring_bytes(capacity)


def _views(buf: mmap.mmap, capacity: int) -> tuple[LoopStatus, SharedRing]:
    mv = memoryview(buf)
    status = LoopStatus(mv[:LoopStatus.SIZE])
    ring = SharedRing(capacity, mv[_HEAD_AT:_HEAD_AT + 8], mv[_ROWS_AT:_ROWS_AT + ring_bytes(capacity)])
    return status, ring


class RigProxy:
    """The rig as the console sees it while the loop's process owns it (a `RigInfo`, plus the twin's `mount`)."""

    def __init__(self, loop: LoopProcess, info: ChildReady) -> None:
        self._loop = loop
        self.backend = info.backend
        self.period_s = info.period_s
        self.limits = info.limits
        self.virtual_time = info.virtual_time

    def describe(self) -> dict[str, Any]:
        """The rig's own description (asked of the real rig, so a twin's mounted fibril shows)."""
        result: dict[str, Any] = self._loop.call("describe")
        return result

    def mount(self, diameter_m: float, length_m: float) -> bool:
        """Mount a fibril of this geometry on the twin (False on a rig without one)."""
        return bool(self._loop.call("mount", diameter_m, length_m))


class _Reply:
    """The answer to one rig call, filled in by the receiver thread."""

    def __init__(self) -> None:
        self.done = threading.Event()
        self.ok = False
        self.value: Any = None

    def set(self, ok: bool, value: Any) -> None:
        self.ok, self.value = ok, value
        self.done.set()


class LoopProcess(StatusReadings):
    """Parent side of the loop's process: the same interface as `LoopThread` for the console."""

    def __init__(self, capacity: int, period_s: float, realtime_priority: bool = True, helper_priority: int = 0,
                 loop_priority: int = 80, spin_ns: int | None = None, cpu: int | None = None,
                 clock: ScaledClock | None = None) -> None:
        self.capacity = capacity
        self.clock = clock
        self.period_s = period_s
        self.realtime_priority = realtime_priority
        self.helper_priority = helper_priority
        self.loop_priority = loop_priority
        self.spin_ns = spin_ns
        self.cpu = cpu
        self._size = _layout(capacity)
        self._fd = os.memfd_create("fibril-loop", os.MFD_CLOEXEC)
        os.ftruncate(self._fd, self._size)
        self._buf = mmap.mmap(self._fd, self._size)
        self.status, self.ring = _views(self._buf, capacity)
        self.events: deque[LoopEvent] = deque()
        self.priority: dict[str, Any] = {"requested": realtime_priority, "granted": False, "detail": "not started"}
        self.epoch_ns = 0  # the loop's tick 0 deadline on CLOCK_MONOTONIC [ns], from its process
        self.helper_priority_info: dict[str, Any] = {"requested": False, "granted": False, "detail": "not started"}
        self.rig: RigProxy | None = None
        self._proc: subprocess.Popen[bytes] | None = None
        self._conn: Connection | None = None
        self._send_lock = threading.Lock()
        self._calls: dict[int, _Reply] = {}
        self._ids = itertools.count(1)
        self._submitted = 0
        self._ready = threading.Event()
        self._closing = False
        self._dead: str | None = None
        self._receiver: threading.Thread | None = None

    # -- lifecycle -------------------------------------------------------------------------
    def start(self, rig: Rig) -> None:
        """Start the loop's process with `rig` (not yet opened: the child opens it)."""
        ours, theirs = socket.socketpair()
        root = str(Path(__file__).resolve().parents[2])
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p),
               **SINGLE_THREADED_NUMERICS}
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "app.loop.process", str(theirs.fileno()), str(self._fd)],
            pass_fds=(theirs.fileno(), self._fd), env=env, stdin=subprocess.DEVNULL)
        theirs.close()
        self._conn = Connection(ours.detach())
        clock = self.clock
        self._send(ChildStart(self.capacity, rig, self.period_s, self.realtime_priority, self.loop_priority,
                              self.spin_ns, self.helper_priority, self.cpu,
                              clock.scale if clock else 1.0, clock.origin_ns if clock else 0))
        if self.cpu is not None:
            # The console's own threads keep off the loop's core (one core may be all they have:
            # no BLAS pool spinning there).
            single_threaded_numerics()
            others = os.sched_getaffinity(0) - {self.cpu}
            if others:
                for task in Path("/proc/self/task").iterdir():
                    os.sched_setaffinity(int(task.name), others)
        self._receiver = threading.Thread(target=self._receive, name="fibril-loop-mail", daemon=True)
        self._receiver.start()

    def wait_ready(self, timeout: float = 30.0) -> bool:
        """Wait until the child has opened the rig and its loop ticks; raises if it failed to."""
        ok = self._ready.wait(timeout)
        if self._dead is not None:
            raise RuntimeError(f"the control loop's process did not start: {self._dead}")
        return ok

    def is_alive(self) -> bool:
        return self._proc is not None and self._proc.poll() is None and self._dead is None

    def shutdown(self, timeout: float = 5.0) -> None:
        """Stop the loop's process: it holds and closes the rig, then exits."""
        self._closing = True
        if self._conn is not None and self._dead is None:
            try:
                self._send(Quit())
            except OSError:
                pass
        if self._proc is not None:
            try:
                self._proc.wait(timeout)
            except subprocess.TimeoutExpired:
                log.error("the control loop's process did not stop in %.0f s; killing it", timeout)
                self._proc.kill()
                self._proc.wait(2.0)
        if self._receiver is not None:
            self._receiver.join(2.0)
        if self._conn is not None:
            self._conn.close()

    def close(self) -> None:
        """Release the shared memory (after shutdown; views of the ring must not be used afterwards)."""
        try:
            self._buf.close()
        except BufferError:
            pass  # numpy views still exported; the mapping goes with the process
        os.close(self._fd)

    # -- the loop's interface ----------------------------------------------------------------
    def submit(self, command: Command) -> None:
        """Send a command; the loop takes it at its next tick after the child's mailer queues it."""
        if self._dead is not None:
            log.warning("command %s dropped: the control loop's process is gone (%s)", type(command).__name__, self._dead)
            return
        with self._send_lock:
            assert self._conn is not None, "the loop's process has not started"
            self._conn.send(command)
            self._submitted += 1

    @property
    def pending_commands(self) -> int:
        """Commands sent that the loop has not taken yet (in the pipe, or queued in the child)."""
        return 0 if self._dead is not None else self._submitted - self.status.commands_taken

    def trip(self, reason: str) -> None:
        """From the watchdog: the loop takes the fault (and stops the rig) before it commands the rig again."""
        self.submit(Fault(reason))

    @property
    def state(self) -> RigState:
        return RigState.FAULT if self._dead is not None else self.status.state

    @property
    def active_run_id(self) -> int | None:
        return self.status.active_run_id

    def call(self, method: str, *args: Any, timeout: float = 10.0) -> Any:
        """Run `method(*args)` on the rig in the loop's process and return its result (or raise its error)."""
        if self._dead is not None:
            raise RuntimeError(f"the control loop's process is gone: {self._dead}")
        call_id = next(self._ids)
        slot = _Reply()
        self._calls[call_id] = slot
        try:
            self._send(RigCall(call_id, method, args))
            if not slot.done.wait(timeout):
                raise TimeoutError(f"the rig did not answer {method}() within {timeout:.0f} s")
        finally:
            self._calls.pop(call_id, None)
        if not slot.ok:
            raise slot.value
        return slot.value

    # -- the pipe --------------------------------------------------------------------------
    def _send(self, msg: ToChild) -> None:
        assert self._conn is not None, "the loop's process has not started"
        with self._send_lock:
            self._conn.send(msg)

    def _receive(self) -> None:
        conn = self._conn
        assert conn is not None
        reason = "its pipe closed"
        try:
            while True:
                msg: FromChild = conn.recv()
                if isinstance(msg, LoopEvent):
                    if msg.kind is EventKind.REARMED and self.rig is not None and "limits" in msg.data:
                        self.rig.limits = RigLimits.model_validate(msg.data["limits"])  # the rig may have opened only now
                    self.events.append(msg)
                elif isinstance(msg, RigReply):
                    slot = self._calls.get(msg.call_id)
                    if slot is not None:
                        slot.set(msg.ok, msg.value)
                elif isinstance(msg, ChildReady):
                    self.priority = msg.priority
                    self.epoch_ns = msg.epoch_ns
                    self.helper_priority_info = msg.helper_priority
                    self.rig = RigProxy(self, msg)
                    self._ready.set()
                elif isinstance(msg, ChildFailed):
                    reason = msg.reason
                    break
                elif isinstance(msg, Closed):
                    return
        except (EOFError, OSError) as exc:
            reason = f"its pipe closed ({type(exc).__name__})"
        self._on_death(reason)

    def _on_death(self, reason: str) -> None:
        """The child is gone without being asked to stop: FAULT, and the active run fails with what the ring holds."""
        code = None
        if self._proc is not None:
            try:
                code = self._proc.wait(1.0)
            except subprocess.TimeoutExpired:
                pass
        self._dead = f"{reason}; exit code {code}"
        for slot in list(self._calls.values()):
            slot.set(False, RuntimeError(f"the control loop's process is gone: {self._dead}"))
        self._ready.set()
        if self._closing:
            return
        log.error("the control loop's process ended unexpectedly: %s", self._dead)
        now = time.monotonic_ns()
        message = f"the control loop's process ended unexpectedly ({self._dead}); the rig is in FAULT"
        run_id = self.status.active_run_id
        if run_id is not None:
            self.events.append(LoopEvent(EventKind.ENDED, run_id, self.ring.head, now, status="failed", reason=message,
                                         data={"outcome": "fault"}))
        self.events.append(LoopEvent(EventKind.FAULT, None, self.ring.head, now, reason=message))


# -- the child ---------------------------------------------------------------------------------
def main(argv: list[str]) -> None:
    """Entry point of the loop's process: `python -m app.loop.process PIPE_FD MEMFD`."""
    # Ctrl+C in the console's terminal, and SIGTERM from a service manager or `kill -- -PGID`, reach the
    # whole process group: the console ends this process itself (or its pipe closes), so that it first
    # ends the run cleanly (aborted, every tick kept). SIGKILL still ends it at once.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    conn = Connection(int(argv[1]))
    fd = int(argv[2])
    start = conn.recv()
    if not isinstance(start, ChildStart):
        return
    buf = mmap.mmap(fd, _layout(start.capacity))
    os.close(fd)
    if start.cpu is not None:
        os.sched_setaffinity(0, {start.cpu})
    _run_child(conn, buf, start)


class _WakingDeque(deque[LoopEvent]):
    """The loop's event queue in the child: each append also wakes the mailer (one byte on a pipe, no lock)."""

    def __init__(self, wake_fd: int) -> None:
        super().__init__()
        self._wake_fd = wake_fd

    def append(self, event: LoopEvent) -> None:
        super().append(event)
        try:
            os.write(self._wake_fd, b"\0")
        except BlockingIOError:
            pass  # the mailer has a wake-up pending already


def _run_child(conn: Connection, buf: mmap.mmap, start: ChildStart) -> None:
    configure_interpreter()
    rig, realtime_priority = start.rig, start.realtime_priority
    status, ring = _views(buf, start.capacity)
    wake_r, wake_w = os.pipe2(os.O_NONBLOCK | os.O_CLOEXEC)
    # Opened before real-time priority: opening may compute (the twin discretises its plant) or wait on a link.
    # A rig that does not open leaves the loop in FAULT saying why; a re-arm opens it.
    try:
        rig.open()
        open_error = None
    except Exception as exc:  # noqa: BLE001 — any failure of the device or its driver
        open_error = f"the rig did not open: {type(exc).__name__}: {exc}"
    not_asked = {"requested": False, "granted": False, "detail": "not requested"}
    helper = raise_process_priority(start.helper_priority) if realtime_priority else not_asked
    memory = lock_memory() if realtime_priority else not_asked
    try:
        clock: dict[str, Any] = {}
        if start.time_scale != 1.0:
            scaled = ScaledClock(start.time_scale, start.clock_origin_ns)
            clock = {"clock": scaled.now_ns, "sleep": scaled.sleep}
        loop = LoopThread(rig, ring, start.period_s, realtime_priority, status, start.loop_priority, start.spin_ns,
                          _WakingDeque(wake_w), open_error=open_error, **clock)
        loop.start()
        if not loop.wait_ready():
            loop.shutdown()
            raise TimeoutError("the loop did not take its first reading of the rig within 5 s")
    except Exception as exc:  # noqa: BLE001 — reported to the console, which refuses to start
        conn.send(ChildFailed(f"{type(exc).__name__}: {exc}"))
        return
    conn.send(ChildReady(priority={**loop.priority, "memory_locked": memory}, helper_priority=helper,
                         epoch_ns=loop.epoch_ns, backend=rig.backend, period_s=rig.period_s, limits=rig.limits,
                         virtual_time=rig.virtual_time))
    try:
        _mail(conn, loop, rig, wake_r)
    finally:
        loop.shutdown()
        rig.stop()
        rig.close()
        _forward(conn, loop.events)
        try:
            conn.send(Closed())
        except OSError:
            pass


def lock_memory() -> dict[str, Any]:
    """Lock the process's memory in RAM, present and future (mlockall), so no tick waits for a page fault.

    Locking also populates every mapped page now, the shared ring included, instead of at the
    first tick that writes to it.
    """
    mcl_current, mcl_future = 1, 2
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.mlockall(mcl_current | mcl_future) != 0:
            err = ctypes.get_errno()
            return {"requested": True, "granted": False, "detail": f"mlockall refused: {os.strerror(err)}"}
    except (OSError, AttributeError) as exc:
        return {"requested": True, "granted": False, "detail": f"mlockall unavailable: {exc}"}
    return {"requested": True, "granted": True, "detail": "mlockall(MCL_CURRENT | MCL_FUTURE)"}


def _mail(conn: Connection, loop: LoopThread, rig: Rig, wake_fd: int) -> None:
    """Queue the console's commands for the loop, answer rig calls, forward the loop's events.

    Sleeps in the kernel until the console sends something or the loop queues an event.
    """
    while True:
        try:
            ready = wait([conn, wake_fd])
            if wake_fd in ready:
                try:
                    os.read(wake_fd, 4096)
                except BlockingIOError:
                    pass
            _forward(conn, loop.events)
            if conn in ready:
                msg: ToChild = conn.recv()
                if isinstance(msg, RigCall):
                    _answer(conn, rig, msg)
                elif isinstance(msg, Quit):
                    return
                elif not isinstance(msg, ChildStart):
                    loop.submit(msg)
        except (EOFError, OSError):
            return  # the console is gone: stop the loop and hold the rig


def _answer(conn: Connection, rig: Rig, call: RigCall) -> None:
    """Run a console call on the rig: `describe()`, or `mount(d, L)` (False on a rig that mounts nothing)."""
    try:
        if call.method == "describe":
            value: Any = rig.describe()
        elif call.method == "mount":
            value = rig.mount(*call.args) if isinstance(rig, FibrilMount) else False
        else:
            raise AttributeError(f"the rig does not offer {call.method}() to the console")
    except Exception as exc:  # noqa: BLE001 — the caller gets the rig's error
        conn.send(RigReply(call.call_id, False, exc))
        return
    conn.send(RigReply(call.call_id, True, value))


def _forward(conn: Connection, events: deque[LoopEvent]) -> None:
    while events:
        conn.send(events.popleft())


if __name__ == "__main__":
    main(sys.argv)
