"""A throwaway PostgreSQL cluster on a loopback port, for the database tests.

``.ci/run`` starts one before the tests (``python tests/postgres_cluster.py
start DIR``, which prints its URL for ``BENCH_TEST_POSTGRES_URL``) and stops
it after (``stop DIR``). Without that variable the tests start their own
where Debian's server binaries are installed (``/usr/lib/postgresql/*/bin``),
and skip the PostgreSQL cases, saying why, where they are not. Authentication
is ``trust`` on 127.0.0.1 only: a cluster of the tests' own, gone after them.
"""

from __future__ import annotations

import glob
import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

USER = "bench"


def binaries() -> Path | None:
    """The folder of initdb and pg_ctl: on PATH, else Debian's newest."""
    found = shutil.which("initdb")
    if found and shutil.which("pg_ctl"):
        return Path(found).resolve().parent
    folders = sorted(glob.glob("/usr/lib/postgresql/*/bin"), key=lambda p: int(Path(p).parent.name))
    return Path(folders[-1]) if folders else None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _as_server_user(command: list[str]) -> list[str]:
    """PostgreSQL refuses to run as root: as root, run it as Debian's postgres user."""
    return ["runuser", "-u", "postgres", "--"] + command if os.geteuid() == 0 else command


def start(folder: str | Path) -> str:
    """Create and start a cluster in ``folder`` (new; as root, its parent must
    be open to the postgres user); returns its admin URL."""
    bin_dir = binaries()
    if bin_dir is None:
        raise RuntimeError("no PostgreSQL server binaries (initdb, pg_ctl): install Debian's postgresql package")
    folder = Path(folder)
    folder.mkdir(parents=True)
    data, sockets = folder / "data", folder / "sockets"
    sockets.mkdir()
    if os.geteuid() == 0:
        shutil.chown(folder, "postgres")
        shutil.chown(sockets, "postgres")
    port = _free_port()
    subprocess.run(_as_server_user([str(bin_dir / "initdb"), "-D", str(data), "-U", USER, "-A", "trust", "--no-sync",
                                    "-E", "UTF8", "--locale=C.UTF-8"]), check=True, capture_output=True)
    options = f"-p {port} -k {sockets} -c listen_addresses=127.0.0.1 -c fsync=off -c max_connections=60"
    subprocess.run(_as_server_user([str(bin_dir / "pg_ctl"), "-D", str(data), "-o", options, "-l", str(folder / "log"),
                                    "-w", "-t", "60", "start"]), check=True, capture_output=True)
    (folder / "url").write_text(url := f"postgresql+psycopg://{USER}@127.0.0.1:{port}/postgres")
    return url


def stop(folder: str | Path) -> None:
    bin_dir = binaries()
    data = Path(folder) / "data"
    if bin_dir is not None and data.is_dir():
        subprocess.run(_as_server_user([str(bin_dir / "pg_ctl"), "-D", str(data), "-m", "immediate", "-w", "stop"]),
                       capture_output=True)


if __name__ == "__main__":
    command, where = sys.argv[1], sys.argv[2]
    if command == "start":
        try:
            print(start(where))
        except (RuntimeError, OSError, subprocess.CalledProcessError) as exc:
            detail = getattr(exc, "stderr", b"") or b""
            sys.exit(f"no PostgreSQL cluster: {exc} {detail.decode(errors='replace').strip()}")
    else:
        stop(where)
