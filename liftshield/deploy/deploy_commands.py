"""`liftshield deploy swap|canary|shadow|shadow-off|rollback` (the operator's side of a hot swap)
and the controller's deployment flags (`liftshield controller --registry DIR ...`).

A request is one `DeployRequestMsg` put on `liftshield/{id}/deploy/request`; every controller
serving the building answers on `deploy/result`. The put is repeated every second until an answer
comes (the controller answers a repeated request id with its first answer, applied once).
Exit 0: accepted by a controller; 1: refused (the line says why) or no answer; 2: usage error."""

from __future__ import annotations

import os
import secrets
import sys
import threading
import time
from pathlib import Path

from ..controller import protocol as P
from ..errors import UsageError
from .registry import ENV, default_root, user

MAX_REASON = 500


def register(sub) -> None:
    d = sub.add_parser("deploy", help="swap, canary, shadow or roll back a building's model over zenoh")
    verbs = d.add_subparsers(dest="verb", required=True, parser_class=type(d))
    for verb, text in (("swap", "make VERSION drive the building (at a step boundary)"),
                       ("canary", "make VERSION drive a chosen subset of buildings, under the rollback monitors"),
                       ("shadow", "run VERSION beside the driving model, compared, never applied"),
                       ("shadow-off", "stop the building's shadow"),
                       ("rollback", "revert the building to the model that drove before")):
        p = verbs.add_parser(verb, help=text)
        if verb in ("swap", "canary", "shadow"):
            p.add_argument("version", help="a registry version (3 or v3) or an alias, resolved by the controller")
        p.add_argument("--building", "--buildings", dest="buildings", required=True,
                       help="building id (canary: a comma list)")
        p.add_argument("--override", action="store_true",
                       help="serve a version whose gate did not pass (needs --reason; audited)")
        p.add_argument("--reason", default="", help="why (recorded in the audit log)")
        p.add_argument("--timeout", type=float, default=15.0, metavar="S")
        p.add_argument("--connect", action="append", metavar="ENDPOINT",
                       help="zenoh endpoint (the building's, or a router)")
        p.add_argument("--zenoh-config", metavar="FILE", help="on a secured site: the operator's client config")
        p.set_defaults(run=run_deploy, action=verb.replace("-", "_"), listen=None)


def extend_controller(sub) -> None:
    """The controller's deployment flags, and its run command with the deployment attached."""
    c = sub.choices["controller"]
    c.add_argument("--registry", help=f"serve from this model registry (default ${ENV} when set): each "
                                     "building starts on its champion; deploy requests, rollback, drift")
    c.add_argument("--record-arrivals", metavar="DIR",
                   help="write each building's live arrivals as arrival-log CSVs under DIR")
    c.add_argument("--rollback-window", type=int, metavar="STEPS",
                   help="steps of the rollback monitors' rolling window (default 30)")
    c.set_defaults(run=run_controller)


def run_controller(args) -> int:
    from ..controller.commands import run_controller as run

    root = args.registry or os.environ.get(ENV)
    if not root:
        if args.record_arrivals or args.rollback_window:
            raise UsageError("--record-arrivals and --rollback-window need --registry DIR")
        return run(args)
    from .monitors import RedFlagSettings
    from .registry import Registry
    from .rollout import Deployment

    reg = Registry(root)
    if not reg.exists():
        raise UsageError(f"--registry: no registry at {root} (create one with `liftshield registry add`)")
    reg.require()
    settings = RedFlagSettings()
    if args.rollback_window is not None:
        if not 5 <= args.rollback_window <= 10_000:
            raise UsageError(f"--rollback-window must lie in 5..10000, got {args.rollback_window}")
        settings = RedFlagSettings(window_steps=args.rollback_window)
    record = Path(args.record_arrivals) if args.record_arrivals else None

    def attach(node, source, logger):
        dep = Deployment(reg, source, logger, settings, record, shield=source.shield)
        dep.attach(node, sorted(node.named) or None)
        return dep

    return run(args, attach=attach)


def run_deploy(args) -> int:
    from ..controller import session as zs

    reason = (args.reason or "").strip()
    if args.override and not reason:
        raise UsageError("--override needs --reason TEXT (recorded in the audit log)")
    if len(reason) > MAX_REASON or "\n" in reason:
        raise UsageError(f"--reason: one line of at most {MAX_REASON} characters")
    buildings = [b.strip() for b in args.buildings.split(",") if b.strip()]
    if not buildings or (len(buildings) > 1 and args.action != "canary"):
        raise UsageError("--building: one building id (a comma list only for canary)")
    for b in buildings:
        try:
            P.check_building_id(b)
        except ValueError as err:
            raise UsageError(f"--building: {err}") from None
    if not 0 < args.timeout <= 300:
        raise UsageError(f"--timeout must lie in (0, 300] seconds, got {args.timeout}")
    if not (args.connect or args.zenoh_config):
        raise UsageError("deploy: pass --connect ENDPOINT (or --zenoh-config FILE)")
    version = getattr(args, "version", "") or ""
    worst = 0
    with zs.open_session(zs.from_args(args, mode="client")) as session:
        for b in buildings:
            req = P.DeployRequestMsg(building_id=b, request_id=secrets.token_hex(8), action=args.action,
                                     version=version[:40], override=args.override, reason=reason,
                                     operator=user()[:64])
            worst = max(worst, _request(session, req, args.timeout))
    return worst


def _request(session, req, timeout: float) -> int:
    got: list = []
    ready = threading.Event()

    def on_result(sample):
        try:
            r = P.decode_deploy_result(sample.payload.to_bytes(), req.building_id)
        except P.Rejected:
            return
        if r.request_id == req.request_id:
            got.append(r)
            ready.set()

    sub = session.declare_subscriber(P.key(req.building_id, P.DEPLOY_RESULT), on_result)
    try:
        time.sleep(0.3)  # the subscription reaches the controller's side before the request
        until = time.monotonic() + timeout
        payload = P.encode(req)
        while not ready.is_set() and time.monotonic() < until:
            session.put(P.key(req.building_id, P.DEPLOY_REQUEST), payload)
            ready.wait(1.0)
        time.sleep(0.2)  # a second controller's answer (a standby) may follow
    finally:
        sub.undeclare()
    if not got:
        print(f"liftshield: no controller answered the {req.action} request for building "
              f"{req.building_id} within {timeout:g} s", file=sys.stderr)
        return 1
    code = 0
    for r in got:
        what = f"v{r.version}" if r.version else req.version or "-"
        if r.accepted:
            print(f"{r.building_id}: {r.action} {what} accepted by {r.controller_id} at seq {r.seq}"
                  f" (was {r.previous or '-'}, model {r.model_id or '-'}): {r.detail}")
        else:
            print(f"{r.building_id}: {r.action} {what} refused by {r.controller_id}: {r.detail}")
            code = 1
    return code
