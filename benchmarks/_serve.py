"""Start a `fibril serve` process on a free loopback port for the benchmark and documentation scripts."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    """A free TCP port on 127.0.0.1."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def serve(data_dir: Path, env: dict[str, str], log: Path, timeout_s: float = 60.0) -> tuple[subprocess.Popen[bytes], str]:
    """Start the console with these FIBRIL_* settings (no others from the caller's environment) and wait for /api/health."""
    port = free_port()
    full = {k: v for k, v in os.environ.items() if not k.startswith("FIBRIL_") and k != "DATABASE_URL"}
    full.update({"FIBRIL_HOST": "127.0.0.1", "FIBRIL_PORT": str(port), "FIBRIL_DATA_DIR": str(data_dir),
                 "FIBRIL_VISER_PORT": str(free_port()), **env})
    data_dir.mkdir(parents=True, exist_ok=True)
    with open(log, "wb") as fh:
        proc = subprocess.Popen([sys.executable, "-m", "app.cli", "serve"], cwd=ROOT, env=full,
                                stdout=fh, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise SystemExit(f"the console exited with {proc.returncode}:\n{log.read_text(errors='replace')[-4000:]}")
        try:
            if httpx.get(url + "/api/health", timeout=1).status_code == 200:
                return proc, url
        except httpx.HTTPError:
            pass
        time.sleep(0.1)
    proc.kill()
    raise SystemExit(f"the console did not answer within {timeout_s:.0f} s; see {log}")
