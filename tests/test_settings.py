"""Settings from FIBRIL_* variables and `fibril serve` options; unsafe binds refused; `fibril db upgrade` alone."""

from __future__ import annotations

import os
import sqlite3
import subprocess
import sys
from pathlib import Path

import httpx
import pytest
from alembic.script import ScriptDirectory
from pydantic import ValidationError

from app.cli import build_parser
from app.cli.serve import _settings
from app.settings import Settings, get_settings
from app.storage.db import alembic_config
from app.storage.models import Base
from conftest import ROOT, free_port, start_server


HEAD = ScriptDirectory.from_config(alembic_config("sqlite://")).get_current_head()


def _clean_env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if not k.startswith("FIBRIL_")}


@pytest.fixture
def no_fibril_env(monkeypatch: pytest.MonkeyPatch) -> None:
    for k in list(os.environ):
        if k.startswith("FIBRIL_"):
            monkeypatch.delenv(k)
    get_settings.cache_clear()


def test_defaults(no_fibril_env: None, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    s = Settings()
    assert (s.host, s.port, s.rig_backend, s.loop_period_s) == ("127.0.0.1", 8000, "sim", 1e-3)
    assert s.resolved_database_url == f"sqlite:///{tmp_path / 'fibril-data' / 'fibril.sqlite'}"
    assert s.writer_interval_s <= 0.2  # a crash loses at most 200 ms of ticks


def test_environment_variables(no_fibril_env: None, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("FIBRIL_HOST", "localhost")
    monkeypatch.setenv("FIBRIL_PORT", "8123")
    monkeypatch.setenv("FIBRIL_DATA_DIR", str(tmp_path / "d"))
    monkeypatch.setenv("FIBRIL_LOOP_PERIOD_S", "0.002")
    monkeypatch.setenv("FIBRIL_WS_FRAME_HZ", "40")
    s = get_settings()
    assert (s.host, s.port, s.data_dir, s.loop_period_s, s.ws_frame_hz) == ("localhost", 8123, tmp_path / "d", 0.002, 40)
    assert s.resolved_database_url == f"sqlite:///{tmp_path / 'd' / 'fibril.sqlite'}"
    assert get_settings() is s
    monkeypatch.setenv("FIBRIL_DATABASE_URL", "postgresql://lab@db.example/fibrils")
    assert Settings().resolved_database_url == "postgresql://lab@db.example/fibrils"
    monkeypatch.setenv("FIBRIL_LOOP_PERIOD_S", "5")
    with pytest.raises(ValidationError, match="loop_period_s"):
        Settings()
    monkeypatch.setenv("FIBRIL_LOOP_PERIOD_S", "0.001")
    monkeypatch.setenv("FIBRIL_RIG_BACKEND", "imaginary")
    with pytest.raises(ValidationError, match="rig_backend"):
        Settings()
    monkeypatch.setenv("FIBRIL_RIG_BACKEND", "sim")
    monkeypatch.setenv("FIBRIL_CONSOLE_PRIORITY", "80")
    with pytest.raises(ValidationError, match="console_priority .* must stay below loop_priority"):
        Settings()
    monkeypatch.setenv("FIBRIL_LOOP_PRIORITY", "90")
    assert (Settings().console_priority, Settings().loop_priority) == (80, 90)
    cpus = sorted(os.sched_getaffinity(0))
    monkeypatch.setenv("FIBRIL_LOOP_CPU", str(max(cpus) + 1))
    with pytest.raises(ValidationError, match="loop_cpu .* the console may use CPUs"):
        Settings()
    monkeypatch.setenv("FIBRIL_LOOP_CPU", "none")
    assert Settings().resolved_loop_cpu() is None
    monkeypatch.setenv("FIBRIL_LOOP_CPU", "auto")
    assert Settings().resolved_loop_cpu() == (cpus[-1] if len(cpus) >= 2 else None)


def test_cli_options_override_the_environment(no_fibril_env: None, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("FIBRIL_HOST", "0.0.0.0")
    monkeypatch.setenv("FIBRIL_PORT", "8123")
    monkeypatch.setenv("FIBRIL_DATA_DIR", str(tmp_path / "env"))
    args = build_parser().parse_args(["serve", "--host", "127.0.0.1", "--port", "9001", "--data-dir", str(tmp_path / "cli")])
    s = _settings(args)
    assert (s.host, s.port, s.data_dir) == ("127.0.0.1", 9001, tmp_path / "cli")
    monkeypatch.setenv("FIBRIL_HOST", "127.0.0.1")
    s = _settings(build_parser().parse_args(["serve"]))
    assert (s.host, s.port, s.data_dir) == ("127.0.0.1", 8123, tmp_path / "env")


def test_non_loopback_needs_a_token(no_fibril_env: None) -> None:
    for host in ("0.0.0.0", "192.168.1.20", "::", "lab-rig.example"):
        with pytest.raises(ValidationError, match="refusing to bind"):
            Settings(host=host)
    with pytest.raises(ValidationError, match="api_token"):
        Settings(host="0.0.0.0", api_token="short")
    assert Settings(host="0.0.0.0", api_token="a-long-enough-token").host == "0.0.0.0"
    for host in ("127.0.0.1", "::1", "localhost", "127.0.0.5"):
        assert Settings(host=host).host == host


def test_serve_refuses_a_public_bind_without_token(tmp_path: Path) -> None:
    env = {**_clean_env(), "FIBRIL_PORT": str(free_port()), "FIBRIL_VISER_ENABLED": "false"}
    p = subprocess.run([sys.executable, "-m", "app.cli", "serve", "--host", "0.0.0.0", "--data-dir", str(tmp_path / "d")],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
    assert p.returncode != 0
    assert "refusing to bind 0.0.0.0" in p.stderr and "FIBRIL_API_TOKEN" in p.stderr
    assert not (tmp_path / "d").exists()  # refused before touching the data directory


def test_bad_setting_is_named_in_the_message(tmp_path: Path) -> None:
    env = {**_clean_env(), "FIBRIL_LOOP_PERIOD_S": "5"}
    p = subprocess.run([sys.executable, "-m", "app.cli", "db", "upgrade", "--data-dir", str(tmp_path / "d")],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
    assert p.returncode != 0 and "FIBRIL_LOOP_PERIOD_S" in p.stderr, p.stderr


def test_db_upgrade_alone_creates_the_schema(tmp_path: Path) -> None:
    data = tmp_path / "lab data"
    p = subprocess.run([sys.executable, "-m", "app.cli", "db", "upgrade", "--data-dir", str(data)],
                       cwd=ROOT, env=_clean_env(), capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    con = sqlite3.connect(data / "fibril.sqlite")
    try:
        tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        assert tables == set(Base.metadata.tables) | {"alembic_version"}
        assert con.execute("SELECT version_num FROM alembic_version").fetchall() == [(HEAD,)]
    finally:
        con.close()
    # FIBRIL_DATABASE_URL wins over the data directory.
    other = tmp_path / "elsewhere.sqlite"
    p = subprocess.run([sys.executable, "-m", "app.cli", "db", "upgrade"], cwd=ROOT, capture_output=True, text=True,
                       env={**_clean_env(), "FIBRIL_DATABASE_URL": f"sqlite:///{other}", "FIBRIL_DATA_DIR": str(tmp_path / "unused")},
                       timeout=60)
    assert p.returncode == 0, p.stderr
    assert other.exists() and str(other) in p.stdout


def test_serve_options_win_over_the_environment(tmp_path: Path) -> None:
    env_port, cli_port = free_port(), free_port()
    cli_dir = tmp_path / "cli-data"
    srv = start_server(tmp_path / "env-data", port=cli_port,
                       extra_env={"FIBRIL_PORT": str(env_port), "FIBRIL_HOST": "0.0.0.0"},
                       args=("--host", "127.0.0.1", "--port", str(cli_port), "--data-dir", str(cli_dir)))
    try:
        assert httpx.get(f"http://127.0.0.1:{cli_port}/api/health", timeout=5).json()["status"] == "ok"
        with pytest.raises(httpx.ConnectError):
            httpx.get(f"http://127.0.0.1:{env_port}/api/health", timeout=2)
        assert (cli_dir / "fibril.sqlite").exists()
        assert not (tmp_path / "env-data" / "fibril.sqlite").exists()
    finally:
        srv.stop()


def test_the_overshoot_limit_of_admission_can_be_turned_off_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    for off in ("", "null", "none"):
        monkeypatch.setenv("FIBRIL_ADMISSION_OVERSHOOT_PCT", off)
        assert Settings().admission_overshoot_pct is None
    monkeypatch.setenv("FIBRIL_ADMISSION_OVERSHOOT_PCT", "25")
    assert Settings().admission_overshoot_pct == 25.0
    monkeypatch.setenv("FIBRIL_ADMISSION_OVERSHOOT_PCT", "-3")
    with pytest.raises(ValidationError):
        Settings()
