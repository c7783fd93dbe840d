"""The station app's users, logins, roles and approvals (`bench users`,
`bench serve --users`), and serving beyond loopback over TLS, on real
server processes; every action on record in the journal and the database."""

from __future__ import annotations

import io
import json
import os
import threading

import h5py
import pytest
import sqlalchemy as sa

from bench.cli import main
from common.errors import BenchError
from station_app.users import load_users
from tests.conftest import ROOT
from tests.station_server import ENGINEER, OPERATOR, StationClient, station_server
from tests.test_run import SHORT



def add_user(path, name: str, password: str, role: str, monkeypatch) -> int:
    monkeypatch.setattr("sys.stdin", io.StringIO(password + "\n"))  # not a terminal: one line of standard input
    return main(["users", str(path), "add", name, "--role", role])


def approvals_file(folder):
    procedures = folder / "procedures"
    procedures.mkdir()
    (procedures / "short.yaml").write_text(SHORT)
    path = folder / "approved.yaml"
    path.write_text(f"# hand-written: an engineer's comment\nprocedures_folder: procedures\n"
                    f"limits_folder: {ROOT / 'reports' / 'limits'}\n"
                    "approved:\n  - {name: Short, procedure: procedures/short.yaml, approved_by: eng-kim}\n")
    return path


def test_bench_users_keeps_argon2_hashes_readable_by_its_owner_alone(tmp_path, monkeypatch, capsys):
    path = tmp_path / "users.yaml"
    assert add_user(path, "op-lee", "a good long password", "operator", monkeypatch) == 0
    assert add_user(path, "eng-kim", "another long password", "engineer", monkeypatch) == 0
    assert oct(path.stat().st_mode & 0o777) == "0o600"
    text = path.read_text()
    assert "a good long password" not in text and text.count("$argon2id$") == 2
    users = load_users(path)
    assert users.verify("op-lee", "a good long password").role == "operator"
    assert users.verify("op-lee", "another long password") is None and users.verify("nobody", "x" * 12) is None
    capsys.readouterr()
    # refused, naming what was expected, and the file unchanged
    assert add_user(path, "op-lee", "yet another password", "operator", monkeypatch) == 2
    assert "exists already" in capsys.readouterr().err
    assert add_user(path, "short-pw", "123", "operator", monkeypatch) == 2
    assert "too short: at least 10" in capsys.readouterr().err
    assert add_user(path, "<b>x</b>", "a good long password", "operator", monkeypatch) == 2
    assert "expected 1 to 32 characters" in capsys.readouterr().err
    assert main(["users", str(path), "remove", "nobody"]) == 2 and "no user nobody" in capsys.readouterr().err
    assert path.read_text() == text
    # a new role, a new password, a removal, and the list
    assert main(["users", str(path), "role", "op-lee", "--role", "engineer"]) == 0
    monkeypatch.setattr("sys.stdin", io.StringIO("a brand new password\n"))
    assert main(["users", str(path), "password", "op-lee"]) == 0
    assert load_users(path).verify("op-lee", "a brand new password").role == "engineer"
    assert main(["users", str(path), "remove", "eng-kim"]) == 0
    capsys.readouterr()
    assert main(["users", str(path), "list"]) == 0
    listed = capsys.readouterr().out
    assert "op-lee" in listed and "engineer" in listed and "eng-kim" not in listed
    # a file edited by hand into something else is refused by line and field
    path.write_text("users:\n  op-lee:\n    role: admin\n    hash: x\n")
    assert main(["users", str(path), "list"]) == 2
    err = capsys.readouterr().err
    assert f"{path}:3" in err and "users.op-lee.role" in err


def test_two_changes_at_once_both_land(tmp_path):
    from station_app.users import change_users

    path = tmp_path / "users.yaml"
    errors = []

    def add(i):
        try:
            change_users(path, f"user-{i}", "operator", f"password number {i}", new=True)
        except Exception as exc:  # noqa: BLE001 - reported below
            errors.append(exc)

    threads = [threading.Thread(target=add, args=(i,)) for i in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == [] and sorted(load_users(path).users) == [f"user-{i}" for i in range(6)]


@pytest.fixture(scope="module")
def station(tmp_path_factory, users_file):
    folder = tmp_path_factory.mktemp("station")
    approved = approvals_file(folder)
    with station_server(folder / "runs", "--users", str(users_file), approved=approved, speed=20) as base:
        yield base, folder


def test_everyone_logs_in_and_failed_logins_are_slowed(tmp_path, users_file):
    import httpx

    with station_server(tmp_path / "runs", "--users", str(users_file), approved=approvals_file(tmp_path)) as base:
        with httpx.Client(base_url=base, timeout=30) as anonymous:
            assert anonymous.get("/").status_code == 303 and anonymous.get("/").headers["location"] == "/login"
            for path in ("/history", "/approvals"):
                assert anonymous.get(path).status_code == 303, path
            for path in ("/api/state", "/api/events", "/runs/x/report.html"):
                assert anonymous.get(path).status_code == 401, path
        check_logins(StationClient(base, first="/login"), tmp_path)


def check_logins(page: StationClient, folder) -> None:  # the login page's own session: a CSRF token, nobody logged in
    assert page.post("/api/start", {"test": 0, "serials": ["X1"]}).status_code == 403  # a login page's token is no session
    assert page.http.get("/api/state").status_code == 401
    wrong = page.login("op-lee", "not the password")
    assert wrong.status_code == 401 and wrong.json()["error"] == "wrong user name or password"
    assert page.login("nobody", "not the password").json()["error"] == "wrong user name or password"
    for _ in range(4):
        page.login("op-lee", "still not it")
    limited = page.login(*OPERATOR)  # the right password, after five failures: refused until the window passes
    assert limited.status_code == 429 and "too many failed logins" in limited.json()["error"]
    engineer = page.login(*ENGINEER)
    assert engineer.status_code == 200  # another name from the same address is not locked out
    cookie = engineer.headers["set-cookie"].lower()  # a session cookie no script reads and no other site sends
    assert "httponly" in cookie and "samesite=strict" in cookie
    headers = page.http.get("/").headers
    assert headers["x-frame-options"] == "DENY" and headers["x-content-type-options"] == "nosniff"
    assert "default-src 'self'" in headers["content-security-policy"]
    journal = [json.loads(line) for line in (folder / "runs" / "station-actions.jsonl").read_text().splitlines()]
    refused = [a for a in journal if a["action"] == "login_refused"]
    assert len(refused) == 7 and all("127.0.0.1" in a["detail"] for a in refused)
    assert refused[-1]["detail"].endswith("rate limited") and journal[-1]["action"] == "login"


def test_an_engineer_approves_and_withdraws_and_an_operator_can_start_only_what_is_approved(station):
    base, folder = station
    approved = folder / "approved.yaml"
    before = approved.read_text()
    engineer = StationClient(base, ENGINEER)
    operator = StationClient(base, first="/login")
    op_answer = operator.login(*OPERATOR)
    assert op_answer.status_code == 200 and op_answer.json()["role"] == "operator"
    assert operator.http.get("/approvals").status_code == 403
    refused = operator.post("/api/approve", {"name": "Mine", "procedure": "short.yaml"})
    assert refused.status_code == 403 and "engineer" in refused.json()["error"]
    assert operator.post("/api/start", {"test": 7, "serials": ["X1"]}).status_code == 400
    # an engineer approves a pair the station offers: names, never paths
    for bad in ({"name": "x", "procedure": "../../etc/passwd"}, {"name": "x", "procedure": "short.yaml", "limits": "/etc/passwd"},
                {"name": "<b>x</b>", "procedure": "short.yaml"}, {"name": "Short", "procedure": "short.yaml"}):
        assert engineer.post("/api/approve", bad).status_code == 400, bad
    assert approved.read_text() == before
    page = engineer.http.get("/approvals")
    assert page.status_code == 200 and "short.yaml" in page.text and "tactical-mems.yaml" in page.text
    done = engineer.post("/api/approve", {"name": "Short, tactical", "procedure": "short.yaml", "limits": "tactical-mems.yaml"})
    assert done.status_code == 200 and done.json()["approved"] == 1
    assert (folder / "approved.yaml.before-station-app").read_text() == before  # the hand-written original is kept
    assert "Short, tactical" in operator.http.get("/").text
    assert engineer.post("/api/withdraw", {"test": 0}).status_code == 200
    refused = operator.post("/api/start", {"test": 0, "serials": ["X1"]})
    assert refused.status_code == 400 and "withdrawn by eng-kim" in refused.json()["error"]
    assert 'value="0"' not in operator.http.get("/").text
    # the operator starts the approved one: who, under whose approval, on record in the run file
    assert operator.post("/api/start", {"test": 1, "serials": ["OP-UNIT-1"]}).status_code == 200
    result = operator.follow()[-1]["result"]
    assert result["status"] == "complete"
    with h5py.File(folder / "runs" / result["run_file"]) as f:
        assert f.attrs["station_app_started_by"] == "op-lee" and f.attrs["station_app_started_role"] == "operator"
        assert f.attrs["station_app_approved_by"] == "eng-kim" and f.attrs["station_app_approved_utc"].startswith("20")
    # an edit by hand while the station runs is never overwritten
    approved.write_text(approved.read_text() + "\n# edited by hand\n")
    clash = engineer.post("/api/approve", {"name": "Another", "procedure": "short.yaml"})
    assert clash.status_code == 400 and "changed on disk" in clash.json()["error"]
    assert approved.read_text().endswith("# edited by hand\n")
    # every action on record: the journal, and the database's station_actions
    journal = [json.loads(line) for line in (folder / "runs" / "station-actions.jsonl").read_text().splitlines()]
    actions = {(a["user_name"], a["action"]) for a in journal}
    assert {("eng-kim", "login"), ("eng-kim", "approve"), ("eng-kim", "withdraw"), ("op-lee", "start")} <= actions
    engine = sa.create_engine(f"sqlite:///{folder / 'runs' / 'bench.sqlite'}")
    with engine.connect() as c:
        rows = set(c.execute(sa.text("SELECT user_name, action FROM station_actions")).all())
    engine.dispose()
    assert ("eng-kim", "approve") in rows and ("op-lee", "start") in rows
    # the user logs out: the session is gone
    assert operator.post("/api/logout").status_code == 200
    assert operator.http.get("/api/state").status_code == 401


def test_beyond_loopback_it_needs_users_and_tls_and_then_refuses_the_unauthenticated(tmp_path, users_file, capsys):
    import httpx
    import trustme

    approved = approvals_file(tmp_path)
    assert main(["serve", "--approved", str(approved), "--host", "0.0.0.0", "--users", str(users_file)]) == 2
    assert "--tls-cert" in capsys.readouterr().err
    assert main(["serve", "--approved", str(approved), "--users", str(users_file), "--tls-cert", str(users_file)]) == 2
    assert "go together" in capsys.readouterr().err
    assert main(["serve", "--approved", str(approved), "--users", str(users_file), "--tls-cert", str(users_file),
                 "--tls-key", str(users_file)]) == 2
    assert "not a certificate and its key in PEM" in capsys.readouterr().err
    ca = trustme.CA()
    issued = ca.issue_cert("127.0.0.1", "localhost")
    pem = tmp_path / "station.pem"
    issued.private_key_and_cert_chain_pem.write_to_path(str(pem))
    context = __import__("ssl").create_default_context()
    ca.configure_trust(context)
    with station_server(tmp_path / "runs", "--users", str(users_file), "--host", "0.0.0.0", "--tls-cert", str(pem),
                        "--tls-key", str(pem), approved=approved) as base:
        assert base.startswith("https://0.0.0.0:")
        url = base.replace("0.0.0.0", "127.0.0.1")
        with httpx.Client(base_url=url, verify=context, timeout=30) as http:
            assert http.get("/api/state").status_code == 401
            assert http.get("/").status_code == 303
            csrf_less = http.post("/api/start", json={"test": 0, "serials": ["X"]})
            assert csrf_less.status_code == 403
        client = StationClient(url, ENGINEER, verify=context)
        cookie = client.http.cookies.jar
        assert all(c.secure for c in cookie) and len(list(cookie)) == 1
        assert client.http.get("/api/state").status_code == 200
        assert client.http.get("/").headers["strict-transport-security"].startswith("max-age=")
        with httpx.Client(base_url=url.replace("https", "http"), timeout=10) as plain:
            with pytest.raises(httpx.HTTPError):
                plain.get("/api/state")  # no plain HTTP on that port
    assert os.path.exists(tmp_path / "runs" / "station-actions.jsonl")


def test_sessions_end_when_idle_and_only_logins_make_them(monkeypatch):
    from station_app import auth

    now = [1000.0]
    monkeypatch.setattr(auth.time, "monotonic", lambda: now[0])
    sessions = auth.Sessions(idle_s=60)
    cookie, found = sessions.new("op-lee", "operator", "$argon2id$...")
    now[0] += 59
    assert sessions.get(cookie, touch=False) is found
    now[0] += 2
    assert sessions.get(cookie) is None  # not touched: idle for 61 s
    cookie, found = sessions.new("op-lee", "operator", "$argon2id$...")
    for _ in range(3):
        now[0] += 50
        assert sessions.get(cookie) is found  # each request keeps it alive
    tokens = auth.LoginTokens()
    nonce, token = tokens.new()
    assert tokens.valid(nonce, token) and not tokens.valid(tokens.new()[0], token) and not tokens.valid(None, token)
    assert not auth.LoginTokens().valid(nonce, token)  # another server process's key


def test_the_login_limit_counts_attempts_as_they_start_in_a_sliding_window(monkeypatch):
    from station_app import auth

    now = [0.0]
    monkeypatch.setattr(auth.time, "monotonic", lambda: now[0])
    limiter = auth.LoginLimiter(failures=3, failures_from=5, window_s=100)
    for i in range(3):  # three at once: each counts from its start, before any has failed
        assert limiter.attempt("op", "10.0.0.1")[0] == 0
        now[0] += 10
    assert limiter.attempt("op", "10.0.0.1")[0] == pytest.approx(70)  # the first leaves the window at 100
    assert limiter.attempt("op", "10.0.0.2")[0] == pytest.approx(70)  # per name, from anywhere
    wait, stamp = limiter.attempt("eng", "10.0.0.1")  # another name from that address: 4 of its 5
    assert wait == 0
    limiter.succeeded("eng", "10.0.0.1", stamp)  # a success is not held against the address
    assert limiter.attempt("eng", "10.0.0.1")[0] == 0 and limiter.attempt("x", "10.0.0.1")[0] == 0
    assert limiter.attempt("someone", "10.0.0.1")[0] > 0  # 5 from the address, over any names
    now[0] = 101
    assert limiter.attempt("op", "10.0.0.3")[0] == 0


@pytest.mark.slow
def test_beyond_the_basics_hostile_requests_get_clear_refusals(tmp_path, users_file):
    """Guesses in parallel, a forged X-Forwarded-For, a flood of login pages, a changed users file,
    streams left open after logout: each as the docs promise (docs/station-app.md)."""
    import concurrent.futures
    import shutil
    import time as clock

    import httpx

    users = tmp_path / "users.yaml"
    shutil.copy(users_file, users)
    with station_server(tmp_path / "runs", "--users", str(users), approved=approvals_file(tmp_path)) as base:
        early = StationClient(base, first="/login")  # a login page opened before a flood of others
        for _ in range(300):
            httpx.get(base + "/login")
        # guesses sent at once are counted as they arrive: at most 5 of a name get checked
        pages = [StationClient(base, first="/login") for _ in range(12)]
        with concurrent.futures.ThreadPoolExecutor(12) as pool:
            codes = sorted(pool.map(lambda p: p.login("ghost", "a guess at it").status_code, pages))
        assert codes.count(401) == 5 and codes.count(429) == 7, codes
        forged = early.post("/api/login", {"name": "ghost", "password": "x"}, headers={"X-Forwarded-For": "203.0.113.9"})
        assert forged.status_code == 429  # the header changes nothing
        journal = (tmp_path / "runs" / "station-actions.jsonl").read_text()
        assert "203.0.113.9" not in journal and journal.count("login_refused") == 13
        # the early page's token still works after 300 other login pages
        engineer = early
        assert engineer.login(*ENGINEER).status_code == 200
        operator = StationClient(base, OPERATOR)
        # an event stream ends at logout (within about a second), and a session holds at most 8
        ended = []

        def follow():
            with operator.http.stream("GET", "/api/events", timeout=30) as stream:
                for _ in stream.iter_lines():
                    pass
            ended.append(clock.monotonic())

        with concurrent.futures.ThreadPoolExecutor(1) as pool:
            waiting = pool.submit(follow)
            clock.sleep(1.0)
            assert engineer.post("/api/logout").status_code == 200  # another's logout: operator's stream goes on
            clock.sleep(1.5)
            assert not ended
            logged_out = clock.monotonic()
            assert operator.post("/api/logout").status_code == 200
            waiting.result(10)
        assert ended[0] - logged_out < 3.0
        operator = StationClient(base, OPERATOR)
        from contextlib import ExitStack
        with ExitStack() as open_streams:
            for _ in range(8):
                assert open_streams.enter_context(operator.http.stream("GET", "/api/events")).status_code == 200
            with operator.http.stream("GET", "/api/events") as ninth:
                assert ninth.status_code == 429
        # the users file changed on disk takes effect at once, without a restart
        engineer = StationClient(base, ENGINEER)
        assert engineer.http.get("/approvals").status_code == 200
        assert main(["users", str(users), "role", "eng-kim", "--role", "operator"]) == 0
        assert engineer.http.get("/approvals").status_code == 403  # the same session, its new role
        import io
        import sys
        stdin, sys.stdin = sys.stdin, io.StringIO("a brand new password\n")
        try:
            assert main(["users", str(users), "password", "op-lee"]) == 0
        finally:
            sys.stdin = stdin
        assert operator.http.get("/api/state").status_code == 401  # a new password ends the sessions
        assert StationClient(base, first="/login").login(*OPERATOR).status_code == 401
        assert StationClient(base, first="/login").login("op-lee", "a brand new password").status_code == 200
        assert main(["users", str(users), "remove", "eng-kim"]) == 0
        assert engineer.http.get("/api/state").status_code == 401
        users.write_text("users: [not, a, mapping]\n")
        broken = StationClient(base, first="/login").login("op-lee", "a brand new password")
        assert broken.status_code == 503 and "users file cannot be used" in broken.json()["error"]


def test_an_approval_keeps_every_version_written_by_hand(tmp_path):
    from bench.station import load_station
    from station_app.approvals import approve, load_approvals

    station = load_station()
    path = approvals_file(tmp_path)
    original = path.read_text()
    found = approve(load_approvals(path, station), station, "First", "short.yaml", None, "eng-kim")
    assert (tmp_path / "approved.yaml.before-station-app").read_text() == original
    found = approve(found, station, "Second", "short.yaml", None, "eng-kim")  # as the server wrote it: nothing kept
    assert not (tmp_path / "approved.yaml.before-station-app.2").exists()
    edited = path.read_text() + "# a note added by hand, the server stopped\n"
    path.write_text(edited)
    found = approve(load_approvals(path, station), station, "Third", "short.yaml", "tactical-mems.yaml", "eng-kim")
    assert (tmp_path / "approved.yaml.before-station-app.2").read_text() == edited
    assert [t.name for t in found.active] == ["Short", "First", "Second", "Third"]
    with pytest.raises(BenchError, match="approved already"):
        approve(found, station, "  Third ", "short.yaml", None, "eng-kim")
    with pytest.raises(BenchError, match="not one of the limits sets"):
        approve(found, station, "Fourth", "short.yaml", 0, "eng-kim")
