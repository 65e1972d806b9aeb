"""`liftshield dashboard`: the live view of every building, and "try it" simulations, in a browser."""

from __future__ import annotations

import ipaddress
import logging
import sys

from ..errors import UsageError

DEFAULT_PORT = 8765
LOOPBACK_NAMES = ["127.0.0.1", "localhost", "::1", "[::1]"]


def register(sub) -> None:
    d = sub.add_parser("dashboard", help="the live site and 'try it' simulations in a browser")
    d.add_argument("--host", default="127.0.0.1",
                   help="address the web server binds (default loopback only; 0.0.0.0 for every "
                        "interface: the page is read-only, but anyone reaching it sees the site)")
    d.add_argument("--port", type=int, default=DEFAULT_PORT)
    d.add_argument("--allowed-host", action="append", default=[], metavar="NAME",
                   help="a Host header to accept besides the bound address and loopback names "
                        "(the name a proxy or another machine uses; repeatable)")
    d.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="zenoh endpoint to listen on (peer mode)")
    d.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="zenoh endpoint to connect to, e.g. the building's tcp/127.0.0.1:7447 "
                        "(opens as a zenoh client, as `liftshield status` does)")
    d.add_argument("--zenoh-config", metavar="FILE",
                   help="zenoh JSON5 config: on a secured site, the dashboard identity's "
                        "(dashboard.NAME.json5 from `liftshield site-config`)")
    d.add_argument("--wait-site", type=float, default=30.0, metavar="S",
                   help="keep trying to reach the zenoh endpoints for S seconds at startup")
    d.add_argument("--no-live", action="store_true",
                   help="no zenoh at all: the 'try it' page only")
    d.add_argument("--max-clients", type=int, default=32, help="event streams open at once")
    d.add_argument("--max-trials", type=int, default=2, help="'try it' simulations running at once")
    d.add_argument("--max-buildings", type=int, default=64, help="buildings shown")
    d.add_argument("--log-format", default="text", choices=["text", "json"])
    d.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])
    d.set_defaults(run=run_dashboard)


def allowed_hosts(host: str, extra: list[str]) -> list[str]:
    """Host headers the server answers: loopback names, the bound address, and any named."""
    try:
        wildcard = ipaddress.ip_address(host).is_unspecified
    except ValueError:
        wildcard = False
    names = LOOPBACK_NAMES + ([] if wildcard else [host]) + list(extra)
    return sorted(set(names))


def _check_bind(host: str, port: int) -> None:
    """Refuse a taken port or a foreign address in one line (uvicorn would exit on its own)."""
    import socket

    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror as err:
        raise UsageError(f"--host {host!r}: {err.strerror}") from None
    family, _, _, _, addr = infos[0]
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(addr)
        except OSError as err:
            raise UsageError(f"the dashboard cannot bind {host}:{port} ({err.strerror})") from None


def _open(zs, conf, logger, wait_s: float):
    """A zenoh client opens only once it reaches a peer or router: try again for `wait_s` (the
    dashboard may start before the building it watches)."""
    import time

    until = time.monotonic() + wait_s
    while True:
        try:
            return zs.open_session(conf, logger)
        except UsageError:
            if time.monotonic() >= until:
                raise
            time.sleep(0.5)


def run_dashboard(args) -> int:
    import uvicorn

    from ..controller import session as zs
    from ..controller.telemetry import log, make_logger
    from .app import DashboardMetrics, create_app
    from .trial import Trials

    if not 0 < args.port < 65536:
        raise UsageError(f"--port must lie in 1..65535, got {args.port}")
    for name, value, top in (("--max-clients", args.max_clients, 1024),
                             ("--max-trials", args.max_trials, 16),
                             ("--max-buildings", args.max_buildings, 1024)):
        if not 1 <= value <= top:
            raise UsageError(f"{name} must lie in 1..{top}, got {value}")
    if not 0 <= args.wait_site <= 3600:
        raise UsageError(f"--wait-site must lie in 0..3600 seconds, got {args.wait_site}")
    if args.no_live and (args.connect or args.listen or args.zenoh_config):
        raise UsageError("--no-live takes no zenoh endpoints or config")
    if not args.no_live and not (args.connect or args.listen or args.zenoh_config):
        raise UsageError("dashboard: pass --connect ENDPOINT (the building's, or a router's), "
                         "--zenoh-config FILE, or --no-live for the 'try it' page alone")
    _check_bind(args.host, args.port)
    logger = make_logger("dashboard", args.log_format, args.log_level)
    hosts = allowed_hosts(args.host, args.allowed_host)
    if args.host not in ("127.0.0.1", "localhost", "::1"):
        log(logger, logging.WARNING, "the dashboard is reachable beyond this host: it is "
            "read-only, but anyone who reaches it sees the site and may run simulations",
            host=args.host)
    metrics = DashboardMetrics()
    trials = Trials(max_running=args.max_trials, metrics=metrics)
    session = live = None
    try:
        if not args.no_live:
            from .live import Live

            # A client when only --connect is given: the peer it dials (the building) routes the
            # controller's events and token to it, as for `liftshield status`.
            mode = "client" if args.connect and not (args.listen or args.zenoh_config) else None
            conf = zs.zenoh_config(args.listen, args.connect, args.zenoh_config, mode=mode)
            session = _open(zs, conf, logger, args.wait_site)
            live = Live(session, metrics, max_buildings=args.max_buildings)
        url = f"http://{'[' + args.host + ']' if ':' in args.host else args.host}:{args.port}/"

        def ready():
            print(f"dashboard: {url}", flush=True)
            log(logger, logging.INFO, "dashboard ready", url=url, live=live is not None,
                allowed_hosts=hosts)

        app = create_app(live, trials, metrics, hosts, args.max_clients, on_ready=ready)
        server = uvicorn.Server(uvicorn.Config(app, host=args.host, port=args.port,
                                               log_level="warning", access_log=False,
                                               lifespan="on", timeout_graceful_shutdown=2))
        server.run()
    except KeyboardInterrupt:
        pass
    finally:
        if live is not None:
            live.close()
        if session is not None:
            session.close()
    sys.stdout.flush()
    return 0
