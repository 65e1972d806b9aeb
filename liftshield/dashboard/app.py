"""The dashboard's web app (Starlette): three pages, their server-sent event streams, the "try it"
API and the dashboard's own Prometheus metrics. Everything it serves is in the package
(static/): no CDN, no network at run time, no build step.

Safe by default: the page can read the site and start in-process simulations, nothing else —
the live side has no publisher at all (live.py). The server checks the Host header (a DNS
rebinding page cannot read it), refuses a cross-origin or non-JSON POST (a foreign page cannot
start simulations), and sends a Content-Security-Policy that allows only its own files.
"""

from __future__ import annotations

import time
from contextlib import asynccontextmanager
from pathlib import Path

from prometheus_client import CollectorRegistry, Counter, Gauge, generate_latest
from pydantic import ValidationError
from starlette.applications import Starlette
from starlette.middleware import Middleware
from starlette.middleware.trustedhost import TrustedHostMiddleware
from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse, Response, StreamingResponse
from starlette.routing import Mount, Route
from starlette.staticfiles import StaticFiles

from ..controller import protocol as P
from .hub import Hub, TooManyClients
from .trial import TrialRefused, TrialRequest, Trials

STATIC = Path(__file__).parent / "static"
MAX_BODY = 4096  # a trial request is ~200 bytes
CSP = ("default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self'; "
       "connect-src 'self'; base-uri 'none'; form-action 'self'; frame-ancestors 'none'")


class DashboardMetrics:
    def __init__(self):
        r = self.registry = CollectorRegistry()
        self.clients = Gauge("liftshield_dashboard_clients", "event streams open", registry=r)
        self.clients_dropped = Counter("liftshield_dashboard_clients_dropped_total",
                                       "streams dropped: the client fell behind (queue full)",
                                       registry=r)
        self.clients_refused = Counter("liftshield_dashboard_clients_refused_total",
                                       "streams refused: too many open", registry=r)
        self.rejected = Counter("liftshield_dashboard_rejected_total",
                                "messages from zenoh refused by the protocol's checks",
                                ["kind", "reason"], registry=r)
        self.dropped = Gauge("liftshield_dashboard_intake_dropped",
                             "messages from zenoh dropped unread: intake full", ["kind"], registry=r)
        self.trials = Counter("liftshield_dashboard_trials_total", "simulations started / refused",
                              ["outcome"], registry=r)


def _error(status: int, message: str) -> JSONResponse:
    return JSONResponse({"error": message}, status_code=status)


def create_app(live, trials: Trials, metrics: DashboardMetrics, allowed_hosts: list[str],
               max_clients: int = 32, on_ready=None) -> Starlette:
    def source(topic: str):
        second = int(time.monotonic())  # ages and "silent" move on even when nothing arrives
        if topic == "site":
            if live is None:
                return 0, lambda: {"kind": "site", "buildings": [], "live": False}
            return f"{live.version}:{second}", live.site_frame
        kind, _, name = topic.partition("/")
        if kind == "building" and live is not None:
            return f"{live.building_version(name)}:{second}", lambda: live.building_frame(name)
        if kind == "trial":
            t = trials.get(name)
            return None if t is None else (t.version, t.frame)
        return None

    hub = Hub(source, metrics, max_clients=max_clients)

    @asynccontextmanager
    async def lifespan(app):
        hub.start()
        if on_ready is not None:
            on_ready()
        try:
            yield
        finally:
            trials.stop_all()
            await hub.stop()

    def page(name: str):
        async def endpoint(request: Request):
            return FileResponse(STATIC / name, headers={"Cache-Control": "no-store"})
        return endpoint

    async def building_page(request: Request):
        if not P.BUILDING_ID.match(request.path_params["bid"]):
            return _error(404, "no such building id (1-64 letters, digits, '_' or '-')")
        return FileResponse(STATIC / "building.html", headers={"Cache-Control": "no-store"})

    async def stream(request: Request, topic: str):
        try:
            client = hub.connect(topic)
        except TooManyClients as err:
            return _error(503, str(err))

        async def frames():
            try:
                while True:
                    data = await client.next()
                    if data is None:  # dropped: too slow; the browser reconnects by itself
                        return
                    yield data
            finally:
                hub.disconnect(client)

        return StreamingResponse(frames(), media_type="text/event-stream",
                                 headers={"Cache-Control": "no-store", "X-Accel-Buffering": "no"})

    async def site_events(request: Request):
        return await stream(request, "site")

    async def building_events(request: Request):
        bid = request.path_params["bid"]
        if live is None:
            return _error(404, "this dashboard runs without the live site (--no-live)")
        if not P.BUILDING_ID.match(bid):
            return _error(404, "no such building id")
        return await stream(request, f"building/{bid}")

    async def trial_events(request: Request):
        tid = request.path_params["tid"]
        if trials.get(tid) is None:
            return _error(404, f"no trial {tid[:16]!r} (finished ones are kept for a while)")
        return await stream(request, f"trial/{tid}")

    async def site_json(request: Request):
        return JSONResponse(source("site")[1]())

    async def building_json(request: Request):
        bid = request.path_params["bid"]
        if live is None or not P.BUILDING_ID.match(bid):
            return _error(404, "no such building")
        return JSONResponse(live.building_frame(bid))

    async def start_trial(request: Request):
        origin = request.headers.get("origin")
        if origin is not None and origin.split("://", 1)[-1] != request.headers.get("host"):
            return _error(403, f"cross-origin request from {origin[:80]!r} refused")
        if request.headers.get("content-type", "").split(";")[0].strip() != "application/json":
            return _error(415, "send the trial as JSON (Content-Type: application/json)")
        body = await request.body()
        if len(body) > MAX_BODY:
            return _error(413, f"request of {len(body)} bytes, limit {MAX_BODY}")
        try:
            req = TrialRequest.model_validate_json(body)
        except ValidationError as err:
            e = err.errors()[0]
            where = ".".join(str(p) for p in e["loc"]) or "request"
            return _error(422, f"{where}: {e['msg']}")
        try:
            trial = trials.start(req)
        except TrialRefused as err:
            return _error(err.status, str(err))
        return JSONResponse({"id": trial.id, "events": f"/events/trial/{trial.id}"}, status_code=201)

    async def trial_json(request: Request):
        t = trials.get(request.path_params["tid"])
        return _error(404, "no such trial") if t is None else JSONResponse(t.frame())

    async def stop_trial(request: Request):
        if request.headers.get("content-type", "").split(";")[0].strip() != "application/json":
            return _error(415, "send an empty JSON object (Content-Type: application/json)")
        t = trials.get(request.path_params["tid"])
        if t is None:
            return _error(404, "no such trial")
        t.stop()
        return JSONResponse({"id": t.id, "stopping": True})

    async def prom(request: Request):
        if live is not None:
            for kind, n in live.intake.dropped.items():
                metrics.dropped.labels(kind).set(n)
        return Response(generate_latest(metrics.registry), media_type="text/plain; version=0.0.4")

    async def health(request: Request):
        return JSONResponse({"ok": True, "live": live is not None, "clients": len(hub.clients),
                             "clients_dropped": hub.dropped, "clients_refused": hub.refused})

    routes = [
        Route("/", page("index.html")),
        Route("/try", page("try.html")),
        Route("/building/{bid}", building_page),
        Route("/events/site", site_events),
        Route("/events/building/{bid}", building_events),
        Route("/events/trial/{tid}", trial_events),
        Route("/api/site", site_json),
        Route("/api/building/{bid}", building_json),
        Route("/api/trials", start_trial, methods=["POST"]),
        Route("/api/trials/{tid}", trial_json),
        Route("/api/trials/{tid}/stop", stop_trial, methods=["POST"]),
        Route("/metrics", prom),
        Route("/healthz", health),
        Mount("/static", StaticFiles(directory=STATIC), name="static"),
    ]
    app = Starlette(routes=routes, lifespan=lifespan,
                    middleware=[Middleware(TrustedHostMiddleware, allowed_hosts=allowed_hosts),
                                Middleware(SecurityHeaders)])
    app.state.hub = hub
    return app


class SecurityHeaders:
    """Pure ASGI (streams pass through untouched): the CSP and friends on every response."""

    HEADERS = [(b"content-security-policy", CSP.encode()), (b"x-content-type-options", b"nosniff"),
               (b"referrer-policy", b"no-referrer"), (b"x-frame-options", b"DENY")]

    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)

        async def send_with_headers(message):
            if message["type"] == "http.response.start":
                message = {**message, "headers": [*message.get("headers", []), *self.HEADERS]}
            await send(message)

        await self.app(scope, receive, send_with_headers)
