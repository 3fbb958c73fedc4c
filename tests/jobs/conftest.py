import glob
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

# The spawned job processes import the test handlers by name: spawn passes sys.path on.
sys.path.insert(0, str(Path(__file__).parent))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="session")
def postgres_url():
    """A real PostgreSQL server (Debian's, installed by scripts/setup_postgres.sh) for this test session.

    It refuses to run as root, so it runs as the `postgres` user from a folder that user owns.
    """
    found = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"))
    assert found, "PostgreSQL is not installed: run scripts/setup_postgres.sh (make test does)"
    bindir = Path(found[-1]).parent
    folder = Path(tempfile.mkdtemp(prefix="resem3d-pg-"))
    data = folder / "data"
    port = _free_port()

    def as_postgres(cmd: str) -> subprocess.CompletedProcess:
        if os.geteuid() == 0:
            return subprocess.run(["su", "postgres", "-s", "/bin/sh", "-c", cmd], capture_output=True, text=True,
                                  timeout=120)
        return subprocess.run(["sh", "-c", cmd], capture_output=True, text=True, timeout=120)

    if os.geteuid() == 0:
        shutil.chown(folder, "postgres", "postgres")
    init = as_postgres(f"{bindir}/initdb -D {data} -A trust -U postgres")
    assert init.returncode == 0, init.stderr
    start = as_postgres(f"{bindir}/pg_ctl -D {data} -o '-p {port} -k {folder} -c listen_addresses=127.0.0.1' "
                        f"-l {folder}/log -w start")
    assert start.returncode == 0, start.stderr + (folder / "log").read_text()
    url = f"postgresql+psycopg://postgres@127.0.0.1:{port}/postgres"
    try:
        yield url
    finally:
        as_postgres(f"{bindir}/pg_ctl -D {data} -m immediate stop")
        shutil.rmtree(folder, ignore_errors=True)
