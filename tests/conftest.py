"""Shared fixtures: a real console server process on a free port with its own data directory."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit, urlunsplit

import httpx
import pytest

ROOT = Path(__file__).resolve().parents[1]

CHROMIUM = Path("/usr/bin/chromium")
"""Debian's Chromium, which Playwright drives through executable_path (its own browser download cannot work here)."""
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]


def _need_chromium() -> None:
    if CHROMIUM.exists():
        return
    msg = f"{CHROMIUM} is missing: install Debian's chromium package (apt-get install chromium; .ci/run does)"
    if os.environ.get("CI"):
        pytest.fail(msg)
    pytest.skip(msg)


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    """A headless Chromium for the dashboard tests (skipped where it is missing, a failure under CI)."""
    _need_chromium()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class ServerProcess:
    """A `fibril serve` process: its URL, data directory and environment."""

    url: str
    port: int
    data_dir: Path
    env: dict[str, str]
    proc: subprocess.Popen[bytes]
    log_path: Path

    @property
    def ws_url(self) -> str:
        return self.url.replace("http://", "ws://") + "/ws/live"

    def client(self, **kw: object) -> httpx.Client:
        return httpx.Client(base_url=self.url, timeout=10.0, **kw)  # type: ignore[arg-type]

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 15.0) -> int:
        """Send `sig` and wait for the process to end; returns its exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        return int(self.proc.returncode)


def start_server(data_dir: Path, extra_env: dict[str, str] | None = None, port: int | None = None,
                 args: tuple[str, ...] = (), new_session: bool = False) -> ServerProcess:
    """Start `fibril serve` and wait until /api/health answers (`new_session`: in a process group of its own,
    whose id is its pid, as a service manager starts it)."""
    port = port or free_port()
    env = {**os.environ, "FIBRIL_DATA_DIR": str(data_dir), "FIBRIL_PORT": str(port), "FIBRIL_HOST": "127.0.0.1",
           "FIBRIL_VISER_PORT": str(free_port()),
           # The watchdog has its own tests at its 20 ms default; here a test machine shared with the
           # suite must not fail runs for stalls that only the test load causes.
           # The suite's servers run the paper's twin, for which their figures were written, unless a test
           # asks for the console's default, the realistic one.
           "FIBRIL_WATCHDOG_S": "0.25", "FIBRIL_TWIN_MODEL": "paper",
           # The 3D view (viser) starts only where a test looks at it (test_view3d, the dashboard's tests).
           "FIBRIL_VISER_ENABLED": "false", **(extra_env or {})}
    if "DATABASE_URL" not in (extra_env or {}):
        env.pop("DATABASE_URL", None)  # a developer's own DATABASE_URL must not reach test servers
    data_dir.mkdir(parents=True, exist_ok=True)
    log_path = data_dir / f"server-{port}.log"
    with open(log_path, "wb") as log:
        proc = subprocess.Popen([sys.executable, "-m", "app.cli", "serve", *args], cwd=ROOT, env=env,
                                stdout=log, stderr=subprocess.STDOUT, start_new_session=new_session)
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"server exited with {proc.returncode}:\n{log_path.read_text(errors='replace')}")
        try:
            if httpx.get(url + "/api/health", timeout=1.0).status_code == 200:
                return ServerProcess(url, port, data_dir, env, proc, log_path)
        except httpx.HTTPError:
            pass
        time.sleep(0.1)
    proc.kill()
    raise RuntimeError(f"server did not answer in time:\n{log_path.read_text(errors='replace')}")


POSTGRES_ENV = "FIBRIL_TEST_POSTGRES_URL"
POSTGRES_URL = os.environ.get(POSTGRES_ENV)
"""A PostgreSQL server for the tests: any database on it whose role may CREATE DATABASE."""

BACKENDS = ["sqlite", pytest.param("postgresql", marks=pytest.mark.postgres)] if POSTGRES_URL else None
"""Fixture params: SQLite, and PostgreSQL too when FIBRIL_TEST_POSTGRES_URL is set (None: SQLite only, ids unchanged)."""


@contextmanager
def fresh_database(backend: str, directory: Path) -> Iterator[str]:
    """URL of a new empty database on `backend` (a SQLite file in `directory`, or a PostgreSQL database dropped after)."""
    if backend == "sqlite":
        directory.mkdir(parents=True, exist_ok=True)
        yield f"sqlite:///{(directory / 'fibril.sqlite').resolve()}"
        return
    import psycopg

    assert POSTGRES_URL, f"{POSTGRES_ENV} is not set"
    admin = POSTGRES_URL.replace("postgresql+psycopg://", "postgresql://", 1)
    name = f"fibril_test_{uuid.uuid4().hex[:12]}"
    with psycopg.connect(admin, autocommit=True) as conn:
        conn.execute(f'CREATE DATABASE "{name}"')
    parts = urlsplit(admin)
    try:
        yield urlunsplit(parts._replace(path=f"/{name}"))
    finally:
        with psycopg.connect(admin, autocommit=True) as conn:
            conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


@pytest.fixture(params=BACKENDS)
def database_url(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    """A fresh empty database: SQLite (tmp_path/data/fibril.sqlite), and PostgreSQL as a second parameter when configured."""
    with fresh_database(getattr(request, "param", "sqlite"), tmp_path / "data") as url:
        yield url


@pytest.fixture
def server(tmp_path: Path) -> Iterator[ServerProcess]:
    """A fresh console on the twin with an empty SQLite database."""
    srv = start_server(tmp_path / "data")
    try:
        yield srv
    finally:
        srv.stop()


@pytest.fixture
def db_server(tmp_path: Path, database_url: str) -> Iterator[ServerProcess]:
    """A fresh console on each database backend: SQLite, and PostgreSQL too when FIBRIL_TEST_POSTGRES_URL is set."""
    srv = start_server(tmp_path / "data", {"FIBRIL_DATABASE_URL": database_url})
    try:
        yield srv
    finally:
        srv.stop()


def wait_status(client: httpx.Client, run_id: int, statuses: set[str], timeout: float = 30.0) -> dict[str, object]:
    """Poll a run until its status is one of `statuses`."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        run = client.get(f"/api/runs/{run_id}").json()
        if run["status"] in statuses:
            return run  # type: ignore[no-any-return]
        time.sleep(0.05)
    raise AssertionError(f"run {run_id} still {run['status']} after {timeout} s ({run.get('failure_reason')})")


def in_process_settings(data_dir: Path, **overrides: object) -> Any:
    """Settings of a console inside the test process: the loop as a thread, the paper's twin, no 3D view.

    Starlette's TestClient names the server `testserver` (its websockets always do), so that host is allowed."""
    from app.settings import Settings

    values: dict[str, object] = {"data_dir": data_dir, "loop_process": False, "viser_enabled": False,
                                 "twin_model": "paper", "watchdog_s": 0.25, "allowed_hosts": ["testserver"], **overrides}
    return Settings(**values)  # type: ignore[arg-type]


@pytest.fixture
def app_client(tmp_path: Path) -> Iterator[Any]:
    """FastAPI's TestClient on a whole console in this process (router rules, schemas, the live stream's format)."""
    from fastapi.testclient import TestClient

    from app.api import create_app

    with TestClient(create_app(in_process_settings(tmp_path / "data"))) as client:
        yield client


@pytest.fixture
def db_app_client(tmp_path: Path, database_url: str) -> Iterator[Any]:
    """`app_client` on each database backend: SQLite, and PostgreSQL too when FIBRIL_TEST_POSTGRES_URL is set."""
    from fastapi.testclient import TestClient

    from app.api import create_app

    with TestClient(create_app(in_process_settings(tmp_path / "data", database_url=database_url))) as client:
        yield client


@pytest.fixture(autouse=True)
def _ordinary_scheduling() -> Iterator[None]:
    """After each test, every thread of the test process back on ordinary scheduling.

    A console started inside the test process puts its threads at SCHED_FIFO (`console_priority`);
    every process the later tests start (servers, Chromium) would inherit that, and a renderer
    spinning at SCHED_FIFO never yields its core: the machine starves."""
    yield
    tasks = Path("/proc/self/task")
    if not tasks.is_dir():
        return
    for task in tasks.iterdir():
        try:
            if os.sched_getscheduler(int(task.name)) != os.SCHED_OTHER:
                os.sched_setscheduler(int(task.name), os.SCHED_OTHER, os.sched_param(0))
        except OSError:
            pass  # the thread ended meanwhile
