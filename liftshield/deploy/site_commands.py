"""`liftshield certs make|add`, `liftshield site-config` and `liftshield router`: a secured site."""

from __future__ import annotations

import logging
import time
from pathlib import Path

from ..errors import UsageError


def _names(value: str | None) -> list[str]:
    return [v.strip() for v in (value or "").split(",") if v.strip()]


def register(sub) -> None:
    c = sub.add_parser("certs", help="a development CA and per-identity certificates (mTLS)")
    csub = c.add_subparsers(dest="certs_command", required=True)
    m = csub.add_parser("make", help="issue ca.pem and ROLE.NAME.pem/.key for every identity")
    m.add_argument("--out", required=True, metavar="DIR")
    m.add_argument("--site", required=True, help="site name (in the CA's name)")
    m.add_argument("--buildings", required=True, help="comma list of building ids")
    m.add_argument("--controllers", default="ctl", help="comma list of controller names")
    m.add_argument("--observers", default="ops", help="comma list of status/monitoring clients")
    m.add_argument("--dashboards", default="dash",
                   help="comma list of `liftshield dashboard` identities (read-only)")
    m.add_argument("--operators", default="admin",
                   help="comma list of operators: the only identities that may put deploy requests")
    m.add_argument("--routers", default="r1", help="comma list of router names")
    m.add_argument("--router-hosts", default="localhost,127.0.0.1",
                   help="DNS names and IPs clients dial the routers by (in the routers' certs)")
    m.set_defaults(run=run_certs_make)
    a = csub.add_parser("add", help="issue more identities from an existing site's CA")
    a.add_argument("--out", required=True, metavar="DIR", help="the directory `certs make` wrote")
    a.add_argument("--buildings", default="")
    a.add_argument("--controllers", default="")
    a.add_argument("--observers", default="")
    a.add_argument("--dashboards", default="")
    a.add_argument("--operators", default="")
    a.set_defaults(run=run_certs_add)

    s = sub.add_parser("site-config", help="render the router and client zenoh configs of a site")
    s.add_argument("--certs", metavar="DIR", help="what `certs make` wrote")
    s.add_argument("--example", action="store_true",
                   help="render the shipped example site (liftshield/deploy/zenoh/secure/)")
    s.add_argument("--out", required=True, metavar="DIR")
    s.add_argument("--router", action="append", metavar="ENDPOINT",
                   help="tls/HOST:PORT of each router, in the order of --routers (repeatable)")
    s.add_argument("--cert-path", metavar="DIR",
                   help="where the certificates will live on the hosts (default: --certs)")
    s.set_defaults(run=run_site_config)

    r = sub.add_parser("router", help="run a zenoh router (when zenohd is not installed)")
    r.add_argument("--zenoh-config", required=True, metavar="FILE")
    r.add_argument("--log-format", default="text", choices=["text", "json"])
    r.add_argument("--run-for", type=float, metavar="S", help="exit after S seconds (tests)")
    r.set_defaults(run=run_router)


def run_certs_make(args) -> int:
    from .certs import make_site

    record = make_site(Path(args.out), args.site, _names(args.buildings), _names(args.controllers),
                       _names(args.observers), _names(args.routers), _names(args.router_hosts),
                       _names(args.dashboards), _names(args.operators))
    for e in record["identities"]:
        print(f"{args.out}/{e['common_name']}.pem")
    print(f"{args.out}/ca.pem (the CA key, ca.key, signs new identities: keep it off the hosts)")
    return 0


def run_certs_add(args) -> int:
    from .certs import add_identities

    record = add_identities(Path(args.out), _names(args.buildings), _names(args.controllers),
                            _names(args.observers), _names(args.dashboards), _names(args.operators))
    if not record["identities"]:
        raise UsageError("certs add: name at least one --buildings, --controllers, --observers, "
                         "--dashboards or --operators")
    for e in record["identities"]:
        print(f"{args.out}/{e['common_name']}.pem")
    print("now render the configs again (site-config) and restart the routers")
    return 0


def run_site_config(args) -> int:
    from .certs import load_site
    from .site import EXAMPLE_CERTS, EXAMPLE_ROUTERS, example_identities, render

    if args.example:
        identities, routers, cert_path = example_identities(), EXAMPLE_ROUTERS, EXAMPLE_CERTS
    elif not (args.certs and args.router):
        raise UsageError("site-config: pass --certs DIR and one --router per router (or --example)")
    else:
        certs = Path(args.certs)
        _, identities = load_site(certs)
        routers = args.router
        cert_path = Path(args.cert_path) if args.cert_path else certs.resolve()
    for path in render(identities, routers, cert_path, Path(args.out)):
        print(path)
    return 0


def run_router(args) -> int:
    from ..controller import session as zs
    from ..controller.commands import sigterm_as_interrupt
    from ..controller.telemetry import log, make_logger

    conf = zs.zenoh_config(config_file=args.zenoh_config)
    if zs.mode_of(conf) != "router":
        raise UsageError(f"--zenoh-config {args.zenoh_config}: mode is not \"router\"")
    logger = make_logger("router", args.log_format)
    deadline = None if args.run_for is None else time.monotonic() + args.run_for
    with sigterm_as_interrupt(), zs.open_session(conf, logger) as session:
        log(logger, logging.INFO, "router ready", zid=str(session.zid()),
            listen=zs.endpoints_of(conf, "listen"))
        try:
            while deadline is None or time.monotonic() < deadline:
                time.sleep(0.2)
        except KeyboardInterrupt:
            pass
    return 0
