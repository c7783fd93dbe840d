"""The station app: FastAPI routes over a :class:`StationSession`.

Pages are rendered on the server (Jinja2, station_app/templates); the live
view is pushed to the page by server-sent events (``/api/events``) from the
run's event stream, never by polling the run file; charts are uPlot,
vendored under station_app/static with its licence (station PCs are often
offline).

Every state-changing request (start, abort, a prompt's answer) is a POST
carrying the page's CSRF token in ``X-CSRF-Token``, checked against the
browser's session cookie (HttpOnly, SameSite=Strict), and its Origin, when
the browser sends one, must be this server: a page of another site open in
the same browser can neither start nor stop the table. The Host header must
name this server too (a DNS-rebinding page cannot reach it by another name).
"""

from __future__ import annotations

import asyncio
import hmac
import json
import secrets
from pathlib import Path

from fastapi import FastAPI, HTTPException, Request
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, StreamingResponse
from fastapi.staticfiles import StaticFiles
from jinja2 import Environment, FileSystemLoader, select_autoescape

from common.errors import BenchError
from station_app.history import station_history
from station_app.session import Busy, StationSession

HERE = Path(__file__).resolve().parent
COOKIE = "bench_station_session"
LOCAL_USER = "local"  # who acts on a loopback station without a users file
HEARTBEAT_S = 15.0  # an SSE comment this often keeps proxies and the browser from closing a quiet stream


def create_app(session: StationSession, host: str, port: int, station_label: str) -> FastAPI:
    app = FastAPI(title="bench station", docs_url=None, redoc_url=None, openapi_url=None)
    templates = Environment(loader=FileSystemLoader(HERE / "templates"), autoescape=select_autoescape(["j2", "html"]))
    sessions: dict[str, dict] = {}  # cookie -> {"user", "csrf"}
    allowed_hosts = {f"{h}:{port}" for h in {host, "localhost", "127.0.0.1"}} | ({host, "localhost", "127.0.0.1"}
                                                                               if port == 80 else set())
    app.mount("/static", StaticFiles(directory=HERE / "static"), name="static")

    @app.exception_handler(HTTPException)
    async def refused(request: Request, exc: HTTPException):  # every refusal says why in the same field
        return JSONResponse({"error": exc.detail}, status_code=exc.status_code)

    def who(request: Request) -> dict:
        found = sessions.get(request.cookies.get(COOKIE, ""))
        if found is None:
            raise HTTPException(401, "no session: open the station page first")
        return found

    @app.middleware("http")
    async def checks(request: Request, call_next):
        if request.headers.get("host", "") not in allowed_hosts:
            return JSONResponse({"error": "this station answers to its own address only"}, status_code=421)
        if request.method == "POST":
            origin = request.headers.get("origin")
            if origin is not None and origin.split("://", 1)[-1] not in allowed_hosts:
                return JSONResponse({"error": "a request from another site's page is refused"}, status_code=403)
            found = sessions.get(request.cookies.get(COOKIE, ""))
            token = request.headers.get("x-csrf-token", "")
            if found is None or not hmac.compare_digest(token, found["csrf"]):
                return JSONResponse({"error": "missing or wrong CSRF token: reload the station page"}, status_code=403)
        response = await call_next(request)
        response.headers["X-Frame-Options"] = "DENY"
        response.headers["X-Content-Type-Options"] = "nosniff"
        response.headers["Content-Security-Policy"] = "default-src 'self'; img-src 'self' data:; style-src 'self' 'unsafe-inline'"
        return response

    def page(name: str, request: Request, **context) -> HTMLResponse:
        cookie = request.cookies.get(COOKIE, "")
        found = sessions.get(cookie)
        if found is None:
            cookie = secrets.token_urlsafe(32)
            found = sessions[cookie] = {"user": LOCAL_USER, "csrf": secrets.token_urlsafe(32)}
        html = templates.get_template(name).render(station=station_label, user=found["user"], csrf=found["csrf"], **context)
        response = HTMLResponse(html)
        response.set_cookie(COOKIE, cookie, httponly=True, samesite="strict")
        return response

    @app.get("/", response_class=HTMLResponse)
    async def station_page(request: Request):
        tests = [{"key": t.key, "name": t.name, "procedure": t.plan.procedure.name,
                  "limits": t.limits.name if t.limits else "none", "estimated_s": round(t.estimated_s)}
                 for t in session.approvals.tests]
        return page("station.html.j2", request, tests=tests, imus=[i.name for i in session.station.imus])

    @app.get("/history", response_class=HTMLResponse)
    async def history_page(request: Request, serial: str = ""):
        table, source = await asyncio.to_thread(station_history, session, serial.strip())
        return page("history.html.j2", request, table=table, source=source, serial=serial.strip())

    @app.get("/api/state")
    async def state():
        return session.hub.snapshot()

    @app.get("/api/events")
    async def events(request: Request):
        queue = session.hub.listen()

        async def stream():
            try:
                while True:
                    try:
                        message = await asyncio.wait_for(queue.get(), HEARTBEAT_S)
                    except asyncio.TimeoutError:
                        yield ": still here\n\n"
                        continue
                    yield f"data: {json.dumps(message, separators=(',', ':'), allow_nan=False, default=str)}\n\n"
            finally:
                session.hub.leave(queue)

        return StreamingResponse(stream(), media_type="text/event-stream", headers={"Cache-Control": "no-store"})

    async def body(request: Request) -> dict:
        try:
            found = await request.json()
        except ValueError:
            raise HTTPException(400, "expected a JSON object") from None
        if not isinstance(found, dict):
            raise HTTPException(400, "expected a JSON object")
        return found

    @app.post("/api/start")
    async def start(request: Request):
        user = who(request)["user"]
        data = await body(request)
        try:
            session.start(data.get("test"), data.get("serials"), user)
        except Busy as exc:
            return JSONResponse({"error": str(exc)}, status_code=409)
        except BenchError as exc:
            return JSONResponse({"error": str(exc)}, status_code=400)
        return {"started": True}

    @app.post("/api/abort")
    async def abort(request: Request):
        try:
            session.abort(who(request)["user"])
        except BenchError as exc:
            return JSONResponse({"error": str(exc)}, status_code=409)
        return {"aborting": True}

    @app.post("/api/prompt")
    async def prompt(request: Request):
        user = who(request)["user"]
        data = await body(request)
        try:
            session.answer(str(data.get("id", "")), data.get("answer") == "done", user)
        except BenchError as exc:
            return JSONResponse({"error": str(exc)}, status_code=409)
        return {"answered": True}

    @app.get("/runs/{run_id}/{path:path}")
    async def run_file(run_id: str, path: str):
        """A file of a run's folder (its record, report, calibration files): nothing outside it."""
        folder = (session.out / run_id).resolve()
        target = (folder / path).resolve()
        if (not run_id.replace("-", "").replace("T", "").replace("Z", "").isalnum() or folder.parent != session.out.resolve()
                or not target.is_relative_to(folder) or not target.is_file()):
            raise HTTPException(404, "no such file of a run at this station")
        return FileResponse(target)

    return app
