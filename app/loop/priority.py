"""Real-time scheduling for the whole console process, below the loop thread's own priority.

The loop thread runs at SCHED_FIFO, but it needs the GIL, and an ordinary thread holding the GIL
can be preempted by any other process on the machine: the loop then waits for a thread that is
not even running (priority inversion through the GIL). Measured on a 2-core machine with other
load: p99 lateness 0.8–80 ms with only the loop at FIFO, 0.25–0.33 ms with the console's other
threads at a lower FIFO priority. The kernel's real-time throttling (sched_rt_runtime_us, 95 %
by default) still leaves the rest of the machine its share should a console thread spin.

With the loop in a process of its own (the default, `app.loop.process`) no GIL is shared with it;
the console's threads stay at this priority so that an e-stop, the watchdog and the live stream
still get the CPU ahead of other processes, and the loop's process gives its mailer thread the
same priority below its loop thread.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any


def single_threaded_numerics() -> None:
    """Shrink this process's BLAS/OpenMP worker pools to one thread (the caller's own).

    A worker pool that spins for work at SCHED_FIFO never yields its core to the thread waiting
    for it at the same priority: seen here as a console stuck in scipy's expm at 95 % CPU once its
    threads were on SCHED_FIFO and kept to one core. The console's matrices are 2×2 to 6×6.
    """
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1)


def raise_process_priority(priority: int) -> dict[str, Any]:
    """Put every thread of this process (and so the threads it starts later) at SCHED_FIFO `priority`.

    BLAS worker pools are shrunk to one thread first (`single_threaded_numerics`).
    """
    if priority <= 0:
        return {"requested": False, "granted": False, "detail": "not requested"}
    single_threaded_numerics()
    tids = [int(p.name) for p in Path("/proc/self/task").iterdir()] if Path("/proc/self/task").is_dir() else [0]
    try:
        for tid in tids:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError, AttributeError) as exc:
        return {"requested": True, "granted": False, "detail": f"refused: {exc}"}
    return {"requested": True, "granted": True, "detail": f"SCHED_FIFO {priority} for {len(tids)} threads"}
