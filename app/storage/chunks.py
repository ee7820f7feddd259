"""Run data packed in chunks: one blob per block of consecutive ticks.

A chunk is the zlib-compressed little-endian float64 array of its rows (n × columns, C order).
One blob per chunk inserts an order of magnitude faster than a row per tick, and zlib releases
the GIL while it compresses, so the writer thread costs the loop little.
"""

from __future__ import annotations

import zlib

import numpy as np
from numpy.typing import NDArray


def pack(rows: NDArray[np.float64]) -> bytes:
    """Blob of a (n × columns) float64 array."""
    return zlib.compress(np.ascontiguousarray(rows, dtype="<f8").tobytes(), 1)


def unpack(blob: bytes, n_columns: int) -> NDArray[np.float64]:
    """(n × n_columns) float64 array of a blob made by `pack`."""
    raw = np.frombuffer(zlib.decompress(blob), dtype="<f8")
    if raw.size % n_columns:
        raise ValueError(f"chunk of {raw.size} values does not split into rows of {n_columns}")
    return raw.reshape(-1, n_columns).astype(np.float64)
