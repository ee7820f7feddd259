"""A long run stored straight into a database as the recorder stores it: chunks of uneven length, no rig.

Its ticks carry a slow creep, noise, one single-tick force spike and one single-tick strain dip, so
a view that loses an extreme shows it.
"""

from __future__ import annotations

import numpy as np
from sqlalchemy.orm import Session, sessionmaker

from app.loop import COL, NCOL
from app.runs.summary import SummaryWriter
from app.storage import chunks
from app.storage.models import Run, RunChunk, Sample

PERIOD_S = 1e-3
SPIKE_N = 7.5e-6  # one tick at 7.5 µN in a record that never leaves ±1.2 µN
DIAMETER_M, LENGTH_M = 200e-9, 40e-6


def spike_seq(n: int) -> int:
    return round(n * 0.514404)


def dip_seq(n: int) -> int:
    return round(n * 0.833346)


def rows(n: int) -> np.ndarray:
    rng = np.random.default_rng(18)
    seq = np.arange(n, dtype=np.float64)
    out = np.zeros((n, NCOL))
    out[:, COL["seq"]] = seq
    out[:, COL["t_s"]] = seq * PERIOD_S
    out[:, COL["f_cmd_n"]] = 1e-6
    out[:, COL["f_n"]] = 1e-6 * (1 - np.exp(-seq / 5000.0)) + 2e-8 * rng.standard_normal(n)
    out[:, COL["x_p_m"]] = 2e-6 + 1e-7 * np.sin(seq / 777.0)
    out[:, COL["x_p_cmd_m"]] = out[:, COL["x_p_m"]] + 1e-9
    out[:, COL["strain"]] = 0.1 * (1 - np.exp(-seq / 30000.0)) + 1e-4 * rng.standard_normal(n)
    out[:, COL["late_s"]] = 2e-5 * rng.random(n)
    out[spike_seq(n), COL["f_n"]] = SPIKE_N
    out[dip_seq(n), COL["strain"]] = -0.5
    return out


def chunk_sizes(n: int) -> list[int]:
    """Mostly the recorder's 100 ticks, with late cycles of more and short ones, as a loaded host writes them."""
    rng = np.random.default_rng(7)
    sizes: list[int] = []
    while sum(sizes) < n:
        sizes.append(int(rng.choice([100, 100, 100, 37, 263, 1])))
    sizes[-1] -= sum(sizes) - n
    return [s for s in sizes if s > 0]


def store(sessions: sessionmaker[Session], n: int, label: str = "long creep",
          summary: bool = True, finished: bool = True) -> tuple[int, np.ndarray, list[int]]:
    """A completed creep run of n ticks on a new sample, with its summary as the recorder builds it (unless not
    `summary`; a run still recording, with only the summary blocks stored so far, unless `finished`); returns (run id,
    its SI rows, each chunk's seq0)."""
    data = rows(n)
    writer = SummaryWriter()
    starts: list[int] = []
    with sessions() as s:
        sample = Sample(label=label, diameter_m=DIAMETER_M, length_m=LENGTH_M)
        s.add(sample)
        s.flush()
        run = Run(sample_id=sample.id, kind="creep", status="completed" if finished else "running", controller_kind="2dof", protocol={"kind": "creep"},
                  controller={}, rig={"kc_n_per_m": 0.5}, columns=[],
                  sample_snapshot={"id": sample.id, "label": label, "diameter_m": DIAMETER_M, "length_m": LENGTH_M},
                  period_s=PERIOD_S, expected_ticks=n, stored_ticks=n)
        s.add(run)
        s.flush()
        seq0 = 0
        for k in chunk_sizes(n):
            s.add(RunChunk(run_id=run.id, seq0=seq0, n=k, data=chunks.pack(data[seq0:seq0 + k])))
            if summary:
                writer.add(data[seq0:seq0 + k])
                for b in writer.take():
                    b.run_id = run.id
                    s.add(b)
            starts.append(seq0)
            seq0 += k
        if summary and finished:
            writer.finish()
            for b in writer.take(everything=True):
                b.run_id = run.id
                s.add(b)
        s.commit()
        return run.id, data, starts
