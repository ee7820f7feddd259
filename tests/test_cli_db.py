"""`fibril serve` on a damaged or missing database: one line naming the file, nothing started; `fibril db init`."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from conftest import ROOT, free_port


def _serve(data: Path, *args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "FIBRIL_DATA_DIR": str(data), "FIBRIL_PORT": str(free_port()), "FIBRIL_VISER_ENABLED": "false"}
    env.pop("DATABASE_URL", None)
    return subprocess.run([sys.executable, "-m", "app.cli", *args], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=timeout)


def test_a_damaged_database_file_is_refused_in_one_line_naming_it(tmp_path: Path) -> None:
    data = tmp_path / "data"
    data.mkdir()
    db = data / "fibril.sqlite"
    db.write_bytes(b"this is not an SQLite file, a disk went bad here " * 100)
    before = db.read_bytes()
    done = _serve(data, "serve")
    assert done.returncode == 1
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert str(db) in lines[0] and "file is not a database" in lines[0] and "backup" in lines[0]
    assert db.read_bytes() == before  # untouched


def test_a_missing_database_where_there_was_one_is_refused_until_db_init(tmp_path: Path) -> None:
    data = tmp_path / "data"
    assert _serve(data, "db", "upgrade").returncode == 0  # the data directory gets its database
    db = data / "fibril.sqlite"
    assert db.exists()
    db.unlink()  # a deleted file, or the wrong disk mounted
    for extra in ("-wal", "-shm"):
        Path(f"{db}{extra}").unlink(missing_ok=True)
    done = _serve(data, "serve")
    assert done.returncode == 1 and not db.exists()
    line = done.stderr.strip().splitlines()[-1]
    assert f"the database {db} is missing" in line and "fibril db init" in line
    assert _serve(data, "db", "init").returncode == 0 and db.exists()  # asked for: an empty one


def test_a_new_data_directory_gets_its_database_without_asking(tmp_path: Path) -> None:
    from app.cli.serve import database_problem
    from app.settings import Settings

    s = Settings(data_dir=tmp_path / "new")  # type: ignore[arg-type]
    assert database_problem(s) is None
