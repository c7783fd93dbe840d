"""``bench serve``: the station app on uvicorn.

Binds 127.0.0.1 unless told otherwise; any other address is refused until
the app has users with passwords (docs/station-app.md). The socket is bound
here, before uvicorn starts, so that ``--port 0`` (a free port) can be
printed as the address to open. Ctrl-C stops the server: a run in progress
is aborted first (table stopped, data kept, run marked aborted) and the
command waits for it to end.
"""

from __future__ import annotations

import ipaddress
import socket
import sys
from pathlib import Path

from common.errors import BenchError

LOOPBACK_NAMES = {"localhost"}


def is_loopback(host: str) -> bool:
    if host in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def serve(station_path: str | None, approved: str, out: str, db: str | None, host: str, port: int, speed: float) -> int:
    import uvicorn

    from bench.station import load_station
    from station_app.app import create_app
    from station_app.approvals import load_approvals
    from station_app.session import StationSession

    if not is_loopback(host):
        raise BenchError(f"--host {host}: the station app serves 127.0.0.1 only for now: another address needs users "
                         "with passwords, roles and TLS, which this version does not have (docs/station-app.md)")
    if not (0 <= port <= 65535):
        raise BenchError(f"--port {port}: expected 0 (a free port) to 65535")
    if not (0.1 <= speed <= 1000):
        raise BenchError(f"--speed {speed}: expected 0.1 to 1000 (times real time, for a simulated station)")
    station = load_station(station_path)
    approvals = load_approvals(approved, station)
    Path(out).mkdir(parents=True, exist_ok=True)
    session = StationSession(station, approvals, Path(out).resolve(), db, speed)
    sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
        sock.listen(128)  # from here a browser's connection waits in the backlog while uvicorn starts
    except OSError as exc:
        raise BenchError(f"cannot listen on {host}:{port}: {exc.strerror or exc}") from None
    bound = sock.getsockname()[1]
    shown = f"[{host}]" if ":" in host else host
    app = create_app(session, shown, bound, station.name)
    print(f"station {station.name}: {len(approvals.tests)} approved test(s) from {approved}; runs in {out}"
          + (f"; simulated at {speed:g}x real time" if station.simulated else ""), flush=True)
    print(f"serving on http://{shown}:{bound}/ (Ctrl-C stops; a run going is aborted first, its data kept)", flush=True)
    # an idle connection is kept longer than Chromium keeps one (5 min): the browser closes it first.
    # With uvicorn's 5 s, a click after a long prompt went out on a connection the server had just
    # closed, and Chromium sat on it for seconds before sending it again (seen in the browser tests)
    # and at Ctrl-C the browsers' open event streams are cut after 2 s rather than waited for
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning", access_log=False, timeout_keep_alive=600,
                                           timeout_graceful_shutdown=2))
    try:
        server.run(sockets=[sock])
    finally:
        if session.running:
            print("stopping: aborting the run in progress", file=sys.stderr, flush=True)
            session.abort("bench serve", "aborted: the station app was stopped (Ctrl-C) during the run")
            session.wait()
        sock.close()
    return 0
