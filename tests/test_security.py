"""The secured site (docs/security.md) attacked on loopback: real certificates from
`liftshield certs make`, the configs of `liftshield site-config`, and a router run as its own OS
process (`liftshield router`). Every attack sends a burst and counts what arrived at the real
recipient; the right identities, through the same router, get everything through."""

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from liftshield import cli
from liftshield.controller import protocol as P
from liftshield.controller.session import free_port
from liftshield.deploy.certs import load_ca, make_ca, make_leaf, write_identity

BURST = 10


def _json5(path: Path) -> dict:
    return json.loads(path.read_text().split("\n", 1)[1])  # past the generated-by comment


def _wait_port(port: int, proc: subprocess.Popen, timeout: float = 20.0) -> None:
    until = time.monotonic() + timeout
    while True:
        assert proc.poll() is None, proc.stderr.read()[-2000:]
        try:
            socket.create_connection(("127.0.0.1", port), 0.2).close()
            return
        except OSError:
            assert time.monotonic() < until, "the router never listened"
            time.sleep(0.05)


class Site:
    def __init__(self, root: Path, port: int):
        self.certs, self.conf, self.port = root / "certs", root / "conf", port
        self.endpoint = f"tls/127.0.0.1:{port}"
        self.sessions: list[zenoh.Session] = []

    def config(self, name: str, **tls) -> dict:
        """The rendered client config of identity `name`, TLS fields overridden by `tls`."""
        conf = _json5(self.conf / f"{name}.json5")
        for k, v in tls.items():
            if v is None:
                conf["transport"]["link"]["tls"].pop(k, None)
            else:
                conf["transport"]["link"]["tls"][k] = v
        return conf

    def open(self, conf: dict | str) -> zenoh.Session | None:
        """A session, or None when zenoh refuses to open it (no router would take the link)."""
        if isinstance(conf, str):
            conf = self.config(conf)
        try:
            s = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
        except zenoh.ZError:
            return None
        self.sessions.append(s)
        return s


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    root = tmp_path_factory.mktemp("site")
    port = free_port()
    assert cli.main(["certs", "make", "--out", str(root / "certs"), "--site", "test",
                     "--buildings", "A,B", "--controllers", "ctl", "--observers", "ops",
                     "--operators", "op"]) == 0
    assert cli.main(["site-config", "--certs", str(root / "certs"), "--out", str(root / "conf"),
                     "--router", f"tls/127.0.0.1:{port}"]) == 0
    # Attackers' material: the right name from another CA, and the site CA's cert with no CN.
    evil_key, evil_ca = make_ca("evil")
    write_identity(root / "certs", "evil-ca", evil_key, evil_ca)
    write_identity(root / "certs", "evil.controller", *make_leaf(
        evil_key, evil_ca, "controller.ctl", [], [], server=False))
    ca_key, ca_cert = load_ca(root / "certs")
    write_identity(root / "certs", "no-cn", *make_leaf(ca_key, ca_cert, None, [], [], server=False))
    router = subprocess.Popen([sys.executable, "-m", "liftshield.cli", "router", "--zenoh-config",
                               str(root / "conf" / "router.r1.json5")],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                              start_new_session=True)
    s = Site(root, port)
    try:
        _wait_port(port, router)
        yield s
    finally:
        for session in s.sessions:
            session.close()
        if router.poll() is None:
            os.killpg(router.pid, signal.SIGKILL)
        router.wait(10)


def _cert(site, stem):
    return {"connect_certificate": str(site.certs / f"{stem}.pem"),
            "connect_private_key": str(site.certs / f"{stem}.key")}


def delivered(sender: zenoh.Session | None, key: str, receiver: zenoh.Session, sub_key: str) -> int:
    """Samples that reach `receiver` (subscribed to `sub_key`) of a burst `sender` puts on `key`."""
    got = []
    sub = receiver.declare_subscriber(sub_key, lambda s: got.append(str(s.key_expr)))
    try:
        time.sleep(0.4)  # the declaration reaches the router (and the sender's side)
        for i in range(BURST if sender is not None else 0):
            sender.put(key, f"forged {i}".encode())
        until = time.monotonic() + 1.0
        time.sleep(0.3)
        while len(got) < BURST and sender is not None and time.monotonic() < until and got:
            time.sleep(0.05)  # a partial burst on a busy machine: let the rest arrive
    finally:
        sub.undeclare()
    return len(got)


def status_replies(asker: zenoh.Session) -> list[bytes]:
    return [r.ok.payload.to_bytes() for r in asker.get(P.key("*", P.STATUS), timeout=0.6) if r.ok]


@pytest.fixture(scope="module")
def legit(site):
    """The real parties: controller ctl, buildings A and B, observer ops, operator op."""
    return {n: site.open(n) for n in ("controller.ctl", "building.A", "building.B", "observer.ops",
                                      "operator.op")}


def test_the_right_identities_get_everything_through(site, legit):
    ctl, a, b, ops = (legit[n] for n in ("controller.ctl", "building.A", "building.B", "observer.ops"))
    assert all(legit.values()), "a legitimate client could not open its session"
    assert delivered(ctl, P.key("A", P.COMMAND), a, P.key("A", P.COMMAND)) == BURST
    assert delivered(a, P.key("A", P.STATE), ctl, P.key("*", P.STATE)) == BURST
    assert delivered(b, P.key("B", P.STATE), ctl, P.key("*", P.STATE)) == BURST
    assert delivered(a, P.key("A", P.EVENTS), ops, P.key("*", P.EVENTS)) == BURST
    q = ctl.declare_queryable(P.key("*", P.STATUS), lambda q: q.reply(P.key("A", P.STATUS), b"real"))
    try:
        time.sleep(0.3)
        assert status_replies(ops) == [b"real"]
    finally:
        q.undeclare()


@pytest.mark.parametrize("attacker", ["no_certificate", "plain_tcp", "untrusted_ca", "no_common_name"])
def test_an_unauthenticated_client_gets_nothing_through(site, legit, attacker):
    """No certificate, plain TCP, the controller's name signed by another CA, or a site
    certificate whose identity cannot be read (no CN): no command reaches building A, no
    state reaches the controller, no state of A reaches the attacker."""
    conf = {
        "no_certificate": lambda: site.config("controller.ctl", connect_certificate=None,
                                              connect_private_key=None),
        "plain_tcp": lambda: {**site.config("controller.ctl"), "connect": {
            "endpoints": [f"tcp/127.0.0.1:{site.port}"]}, "transport": {}},
        "untrusted_ca": lambda: site.config("controller.ctl", **_cert(site, "evil.controller")),
        "no_common_name": lambda: site.config("controller.ctl", **_cert(site, "no-cn")),
    }[attacker]()
    evil = site.open(conf)
    print(f"{attacker}: session {'opened' if evil else 'refused'}")
    assert delivered(evil, P.key("A", P.COMMAND), legit["building.A"], P.key("A", P.COMMAND)) == 0
    assert delivered(evil, P.key("B", P.STATE), legit["controller.ctl"], P.key("*", P.STATE)) == 0
    if evil is not None:
        assert delivered(legit["building.A"], P.key("A", P.STATE), evil, f"{P.ROOT}/**") == 0
        assert status_replies(evil) == []


@pytest.mark.parametrize("who, key", [
    ("building.A", P.key("A", P.COMMAND)),   # a building commanding itself
    ("building.B", P.key("A", P.COMMAND)),   # or another
    ("observer.ops", P.key("A", P.COMMAND)),  # a monitoring client
    ("building.B", P.key("A", P.STATE)),     # B's certificate forging A's state
    ("building.B", P.key("A", P.EVENTS)),
    ("controller.ctl", P.key("A", P.STATE)),  # the controller forging a state
    ("building.B", P.key("*", P.STATE)),     # a wildcard put: every building's state at once
    ("building.B", P.key("*", P.COMMAND)),
])
def test_a_valid_certificate_of_the_wrong_identity_gets_nothing_through(site, legit, who, key):
    attacker = site.open(who)  # a second session with that identity's real certificate
    receiver = legit["building.A"] if key.endswith(P.COMMAND) else legit["controller.ctl"]
    if key.endswith(P.EVENTS):
        receiver = legit["observer.ops"]
    assert delivered(attacker, key, receiver, key.replace("*", "A")) == 0


def test_only_the_controller_declares_the_token_and_the_status_queryable(site, legit):
    """A rogue token would tell building A a controller is there; a rogue status reply would
    replace the real one in `liftshield status` (4 of 10 calls before)."""
    seen = []
    sub = legit["building.A"].liveliness().declare_subscriber(
        P.key("A", P.TOKEN), lambda s: seen.append(str(s.kind)))
    rogues = [site.open(n) for n in ("building.A", "building.B", "observer.ops")]
    time.sleep(0.3)  # the subscription is in place before any token (as in the control test)
    tokens = [r.liveliness().declare_token(P.key("A", P.TOKEN)) for r in rogues]
    queryables = [r.declare_queryable(P.key("*", P.STATUS),
                                      lambda q: q.reply(P.key("A", P.STATUS), b"rogue"))
                  for r in rogues]
    try:
        time.sleep(0.5)
        assert seen == []
        assert all(status_replies(legit["observer.ops"]) == [] for _ in range(3))
        real = legit["controller.ctl"].liveliness().declare_token(P.key("A", P.TOKEN))
        time.sleep(0.3)
        assert seen == ["SampleKind.PUT"]  # the real one is seen
        real.undeclare()
    finally:
        sub.undeclare()
        for t in tokens + queryables:
            t.undeclare()


def _state_payload(building_id: str, seq: int) -> bytes:
    """A valid state message, as a building sends it (the protocol's own parser checks it)."""
    from liftshield.sim.building import Building
    from liftshield.sim.config import BuildingConfig

    config = BuildingConfig()
    raw = json.dumps({"schema_version": P.SCHEMA_VERSION, "kind": "state", "building_id": building_id,
                      "run_id": "run1", "seq": seq, "episode": 0, "seed": 0, "deadline_ms": 500.0,
                      "config": config.model_dump(mode="json"),
                      "state": P.state_to_payload(Building(config).reset(0))}).encode()
    P.decode_state(raw, building_id)
    return raw


def test_the_dashboard_identity_reads_the_site_and_sends_nothing(site, legit):
    """`liftshield dashboard --zenoh-config dashboard.dash.json5`: it reads states, events,
    metrics, the controller's token and status; it cannot command a car, speak for a building,
    claim a lease, declare the controller's token or answer status."""
    from liftshield.dashboard.live import Live

    ctl, a, ops = legit["controller.ctl"], legit["building.A"], legit["observer.ops"]
    dash = site.open("dashboard.dash")
    assert dash is not None
    for leaf in (P.STATE, P.EVENTS, P.METRICS, P.LEASE):
        assert delivered(a, P.key("A", leaf), dash, P.key("*", leaf)) == BURST, leaf
    # What it must not send: every one of these is denied at the router.
    assert delivered(dash, P.key("A", P.COMMAND), a, P.key("A", P.COMMAND)) == 0
    assert delivered(dash, P.key("A", P.STATE), ctl, P.key("*", P.STATE)) == 0
    assert delivered(dash, P.key("A", P.EVENTS), ops, P.key("*", P.EVENTS)) == 0
    assert delivered(dash, P.key("A", P.LEASE_CLAIM), a, P.key("A", P.LEASE_CLAIM)) == 0
    seen = []
    sub = a.liveliness().declare_subscriber(P.key("A", P.TOKEN), lambda s: seen.append(str(s.kind)))
    rogue_token = dash.liveliness().declare_token(P.key("A", P.TOKEN))
    rogue_status = dash.declare_queryable(P.key("*", P.STATUS),
                                          lambda q: q.reply(P.key("A", P.STATUS), b"rogue"))
    real = ctl.declare_queryable(P.key("*", P.STATUS), lambda q: q.reply(P.key("A", P.STATUS), b"real"))
    try:
        time.sleep(0.4)
        assert seen == []  # the dashboard's token never reaches the building
        assert status_replies(ops) == [b"real"]  # its queryable answers nobody
        assert status_replies(dash) == [b"real"]  # but it may ask
    finally:
        for h in (sub, rogue_token, rogue_status, real):
            h.undeclare()
    # The dashboard's own reader, on that identity: a building's state and the controller's token.
    live = Live(dash, status_every_s=0.5)
    token = ctl.liveliness().declare_token(P.key("A", P.TOKEN))
    try:
        time.sleep(0.4)
        for seq in range(1, 4):
            a.put(P.key("A", P.STATE), _state_payload("A", seq))
            time.sleep(0.1)
        until = time.monotonic() + 5
        while time.monotonic() < until:
            b = live.buildings.get("A")
            if b is not None and b.state is not None and b.controller_alive:
                break
            time.sleep(0.05)
        b = live.buildings.get("A")
        assert b is not None and b.seq == 3 and b.state["n_floors"] == 10, live.rejected
        assert b.controller_alive is True
    finally:
        token.undeclare()
        live.close()


def test_only_the_operator_puts_a_deploy_request(site, legit):
    """A hot swap is asked for on `X/deploy/request`: the controller must hear it from the
    operator's certificate only — never from a building, an observer, or the controller's own
    identity replayed; the answer reaches the operator, and the shadow reaches observers."""
    ctl, op = legit["controller.ctl"], legit["operator.op"]
    req, res = P.key("A", P.DEPLOY_REQUEST), P.key("A", P.DEPLOY_RESULT)
    assert delivered(op, req, ctl, P.key("*", P.DEPLOY_REQUEST)) == BURST
    for who in ("building.A", "building.B", "observer.ops", "controller.ctl"):
        assert delivered(site.open(who), req, ctl, P.key("*", P.DEPLOY_REQUEST)) == 0, who
    assert delivered(ctl, res, op, P.key("*", P.DEPLOY_RESULT)) == BURST
    assert delivered(op, res, legit["observer.ops"], P.key("*", P.DEPLOY_RESULT)) == 0  # no forged answers
    assert delivered(ctl, P.key("A", P.SHADOW), legit["observer.ops"], P.key("*", P.SHADOW)) == BURST
    assert delivered(op, P.key("A", P.COMMAND), legit["building.A"], P.key("A", P.COMMAND)) == 0


def test_a_building_reads_nothing_of_another(site, legit):
    spy = site.open("building.B")
    assert delivered(legit["building.A"], P.key("A", P.STATE), spy, P.key("A", P.STATE)) == 0
    assert delivered(legit["controller.ctl"], P.key("A", P.COMMAND), spy, "liftshield/**") == 0


def test_the_router_admin_space_answers_no_client(site, legit):
    """`@/**` on the router would tell a client every session, link and subscription; a site
    client hears only its own session's entries."""
    a = legit["building.A"]
    keys = [str(r.ok.key_expr) for r in a.get("@/**", timeout=0.6) if r.ok]
    router = {str(z) for z in a.info.routers_zid()}
    assert router and not [k for k in keys if k.split("/")[1] in router]
    assert all(k.split("/")[1] == str(a.zid()) for k in keys), keys


def test_a_site_certificate_in_peer_mode_is_still_held_to_its_identity(site, legit):
    """The ACL is the router's: an identity that opens as a peer (to route, or to be routed
    to) is matched by the same certificate name."""
    conf = site.config("building.B")
    conf["mode"], conf["listen"] = "peer", {"endpoints": []}
    peer = site.open(conf)
    assert peer is not None
    assert delivered(peer, P.key("A", P.COMMAND), legit["building.A"], P.key("A", P.COMMAND)) == 0
    assert delivered(legit["controller.ctl"], P.key("A", P.COMMAND), peer, "liftshield/**") == 0


def test_multicast_finds_nothing(site, legit):
    """Access control does not see multicast traffic: the site has none. A peer scouting by
    multicast finds no router, and what it sends reaches no one."""
    found = []
    scout = zenoh.scout(lambda hello: found.append(str(hello.zid)), what="router|peer")
    time.sleep(1.0)
    scout.stop()
    router_zids = {str(z) for z in legit["building.A"].info.routers_zid()}
    assert router_zids and not router_zids & set(found)
    conf = {"mode": "peer", "scouting": {"multicast": {"enabled": True}},
            "listen": {"endpoints": []}}
    rogue = site.open(conf)
    assert rogue is not None
    time.sleep(0.5)
    assert [str(z) for z in rogue.info.routers_zid()] == []
    assert delivered(rogue, P.key("A", P.COMMAND), legit["building.A"], P.key("A", P.COMMAND)) == 0


def test_the_router_accepts_tls_only(site, tmp_path):
    conf = _json5(site.conf / "router.r1.json5")
    conf["listen"]["endpoints"] = ["udp/224.0.0.224:7447", f"tcp/127.0.0.1:{free_port()}"]
    with pytest.raises(zenoh.ZError):
        zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))


def test_a_client_routes_nothing_even_told_to_listen(site, legit):
    """Buildings and controllers are clients. Told to listen (with a certificate to listen
    with), zenoh binds the port but a client admits no session on it: a peer or client that
    dials building A directly, to get around the router's access control, reaches nothing."""
    port = free_port()
    conf = site.config("building.A", listen_certificate=str(site.certs / "building.A.pem"),
                       listen_private_key=str(site.certs / "building.A.key"))
    conf["listen"] = {"endpoints": [f"tls/127.0.0.1:{port}"]}
    target = site.open(conf)
    assert target is not None
    for mode in ("client", "peer"):
        rogue_conf = site.config("building.B", verify_name_on_connect=False)
        rogue_conf.update(mode=mode, listen={"endpoints": []},
                          connect={"endpoints": [f"tls/127.0.0.1:{port}"]})
        rogue = site.open(rogue_conf)
        if rogue is not None:
            assert [str(z) for z in rogue.info.peers_zid()] == []
        assert delivered(rogue, P.key("A", P.COMMAND), target, P.key("A", P.COMMAND)) == 0
    assert [str(z) for z in target.info.peers_zid()] == []


def test_a_site_certificate_cannot_pose_as_a_router(site):
    """An attacker who redirects building A's router address (DNS, ARP) and serves it with a
    valid site certificate that is not a router's (building B's: no server usage, no router
    name) and no ACL: A's client refuses the link, so A never talks to a router without rules."""
    port = free_port()
    fake = _json5(site.conf / "router.r1.json5")
    fake["access_control"]["enabled"] = False
    fake["listen"]["endpoints"] = [f"tls/127.0.0.1:{port}"]
    fake["transport"]["link"]["tls"].update(
        listen_certificate=str(site.certs / "building.B.pem"),
        listen_private_key=str(site.certs / "building.B.key"))
    with zenoh.open(zenoh.Config.from_json5(json.dumps(fake))):
        victim = site.config("building.A")
        victim["connect"]["endpoints"] = [f"tls/127.0.0.1:{port}"]
        assert site.open(victim) is None
        victim = site.config("building.A")  # the control: the fake's own router certificate
        fake_port = free_port()
        fake["listen"]["endpoints"] = [f"tls/127.0.0.1:{fake_port}"]
        fake["transport"]["link"]["tls"].update(
            listen_certificate=str(site.certs / "router.r1.pem"),
            listen_private_key=str(site.certs / "router.r1.key"))
        with zenoh.open(zenoh.Config.from_json5(json.dumps(fake))):
            victim["connect"]["endpoints"] = [f"tls/127.0.0.1:{fake_port}"]
            opened = site.open(victim)
            assert opened is not None  # a stolen router key would do it: guard router hosts
            opened.close()


def test_without_the_acl_the_same_attacks_get_through(site):
    """The control: the same router config with access control off (TLS still on) lets a
    building's valid certificate command another building, forge its state and answer for the
    controller: what these tests count is what the ACL stops."""
    conf = _json5(site.conf / "router.r1.json5")
    conf["access_control"]["enabled"] = False
    port = free_port()
    conf["listen"]["endpoints"] = [f"tls/127.0.0.1:{port}"]
    with zenoh.open(zenoh.Config.from_json5(json.dumps(conf))):
        def client(name):
            c = site.config(name)
            c["connect"]["endpoints"] = [f"tls/127.0.0.1:{port}"]
            return site.open(c)
        a, b, ctl, ops = (client(n) for n in ("building.A", "building.B", "controller.ctl",
                                              "observer.ops"))
        assert delivered(b, P.key("A", P.COMMAND), a, P.key("A", P.COMMAND)) == BURST
        assert delivered(b, P.key("A", P.STATE), ctl, P.key("*", P.STATE)) == BURST
        assert delivered(b, P.key("*", P.STATE), ctl, P.key("A", P.STATE)) == BURST  # wildcard
        q = b.declare_queryable(P.key("*", P.STATUS), lambda q: q.reply(P.key("A", P.STATUS), b"rogue"))
        time.sleep(0.3)
        assert status_replies(ops) == [b"rogue"]
        q.undeclare()
        seen = []
        watch = a.liveliness().declare_subscriber(P.key("A", P.TOKEN), lambda s: seen.append(1))
        time.sleep(0.3)
        token = b.liveliness().declare_token(P.key("A", P.TOKEN))
        time.sleep(0.5)
        assert seen == [1]  # a building posing as A's controller
        token.undeclare()
        watch.undeclare()
        for s in (a, b, ctl, ops):
            s.close()


# -- the generator itself -----------------------------------------------------------------------

def test_the_shipped_secure_configs_are_what_site_config_renders(tmp_path):
    shipped = Path(__file__).resolve().parents[1] / "liftshield" / "deploy" / "zenoh" / "secure"
    assert cli.main(["site-config", "--example", "--out", str(tmp_path)]) == 0
    rendered = sorted(p.name for p in tmp_path.iterdir())
    assert rendered == sorted(p.name for p in shipped.glob("*.json5")) and len(rendered) == 8
    for name in rendered:
        assert (shipped / name).read_text() == (tmp_path / name).read_text(), \
            f"{name}: run `liftshield site-config --example --out {shipped}`"
        conf = _json5(shipped / name)
        assert conf["scouting"] == {"multicast": {"enabled": False}, "gossip": {"enabled": False}}
        assert conf["transport"]["link"]["protocols"] == ["tls"]
        tls = conf["transport"]["link"]["tls"]
        assert tls["enable_mtls"] is True and tls["verify_name_on_connect"] is True
        assert conf["mode"] == ("router" if name.startswith("router.") else "client")
        zenoh.Config.from_json5(json.dumps(conf))  # zenoh accepts every key
    acl = _json5(shipped / "router.r1.json5")["access_control"]
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert all(r["permission"] == "allow" for r in acl["rules"])
    puts = {s: [k for r in acl["rules"] if r["id"].startswith(s + ":") and "put" in r["messages"]
                and r["flows"] == ["ingress"] for k in r["key_exprs"]]
            for s in ("controller.ctl", "building.lobby-a", "observer.ops", "dashboard.dash", "operator.admin")}
    lease = hasattr(P, "LEASE_CLAIM")  # the authority work's keys, where the protocol has them
    assert puts == {"controller.ctl": ["liftshield/*/command", "liftshield/*/events"]
                    + (["liftshield/*/lease/claim"] if lease else [])
                    + ["liftshield/*/deploy/result", "liftshield/*/shadow"],
                    "operator.admin": ["liftshield/*/deploy/request"],
                    "building.lobby-a": ["liftshield/lobby-a/state", "liftshield/lobby-a/events",
                                         "liftshield/lobby-a/metrics"]
                    + (["liftshield/lobby-a/lease"] if lease else []),
                    "observer.ops": [], "dashboard.dash": []}


def test_certs_make_keeps_keys_private_and_refuses_to_reissue(tmp_path, capsys):
    from cryptography import x509
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    out = tmp_path / "c"
    assert cli.main(["certs", "make", "--out", str(out), "--site", "s", "--buildings", "x"]) == 0
    keys = sorted(out.glob("*.key"))
    assert len(keys) == 7 and all(k.stat().st_mode & 0o077 == 0 for k in keys)  # ca, r1, ctl, x, ops, dash, admin
    cert = x509.load_pem_x509_certificate((out / "building.x.pem").read_bytes())
    assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == "building.x"
    eku = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
    assert list(eku) == [ExtendedKeyUsageOID.CLIENT_AUTH]  # a building cannot serve TLS
    capsys.readouterr()
    assert cli.main(["certs", "make", "--out", str(out), "--site", "s", "--buildings", "x"]) == 2
    assert cli.main(["certs", "make", "--out", str(tmp_path / "d"), "--site", "s",
                     "--buildings", "a.b"]) == 2
    assert cli.main(["site-config", "--certs", str(out), "--out", str(tmp_path / "o"),
                     "--router", "tcp/127.0.0.1:7447"]) == 2
    assert not (tmp_path / "d").exists()  # a bad name is refused before anything is written
    assert cli.main(["certs", "add", "--out", str(out), "--buildings", "x"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 4 and "exists" in err[0] and "a.b" in err[1] and "TLS only" in err[2], err
    assert "already issued: building.x" in err[3]
    # a new building from the same CA: site-config renders its client config and its ACL rules
    assert cli.main(["certs", "add", "--out", str(out), "--buildings", "y"]) == 0
    assert cli.main(["site-config", "--certs", str(out), "--out", str(tmp_path / "o"),
                     "--router", "tls/127.0.0.1:7447"]) == 0
    acl = _json5(tmp_path / "o" / "router.r1.json5")["access_control"]
    assert "building.y" in [s["id"] for s in acl["subjects"]]
    assert (tmp_path / "o" / "building.y.json5").is_file()
