"""Opening a zenoh session: embedded peer mode on explicit endpoints by default, or a site file.

The lease is short (1 s, keep-alive every 250 ms) so a hung peer's liveliness token disappears
within about a second. Multicast and gossip scouting are off: peers find each other only by the
endpoints given, and a peer listens only where --listen says (zenoh's own default for a peer is
a random port on every interface).

`--listen` / `--connect` on the command line replace the endpoint lists of `--zenoh-config`
(the command line wins, as for every other setting); everything else in the file stays.

Peer mode over plain TCP is the trusted-host mode (docs/security.md): whoever reaches an endpoint
may publish and subscribe anything. A session that opens without TLS says so in its log.
"""

from __future__ import annotations

import json
import logging
import socket
from pathlib import Path

import zenoh

from ..errors import UsageError

LEASE_MS = 1000
KEEP_ALIVE = 4  # keep-alive messages per lease
SECURE_PROTOCOLS = ("tls", "quic")  # links that authenticate both ends under a site's mTLS


def free_port() -> int:
    """A TCP port on loopback that was free a moment ago (tests and the demo)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _endpoints(values: list[str] | None) -> list[str]:
    out = []
    for v in values or []:
        for e in v.split(","):
            e = e.strip()
            if not e:
                continue
            if "/" not in e:  # bare host:port means TCP
                e = f"tcp/{e}"
            out.append(e)
    return out


def zenoh_config(listen: list[str] | None = None, connect: list[str] | None = None,
                 config_file: str | None = None, lease_ms: int = LEASE_MS,
                 mode: str | None = None) -> zenoh.Config:
    """Peer mode, explicit endpoints, no multicast; `config_file` (JSON5) replaces the defaults;
    `listen`/`connect` replace the file's lists; `mode` the file's mode."""
    if config_file:
        path = Path(config_file)
        if not path.is_file():
            raise UsageError(f"--zenoh-config: no file at {config_file}")
        try:
            conf = zenoh.Config.from_file(str(path))
        except Exception as err:  # zenoh raises its own ZError with a long message
            raise UsageError(f"--zenoh-config: {config_file} is not a valid zenoh config "
                             f"({str(err).splitlines()[0][:120]})") from None
    else:
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("scouting/gossip/enabled", "false")
        if not listen:  # not zenoh's peer default (tcp/[::]:0: any interface, any port)
            conf.insert_json5("listen/endpoints", "[]")
    try:
        if mode:
            conf.insert_json5("mode", json.dumps(mode))
        if listen:
            conf.insert_json5("listen/endpoints", json.dumps(_endpoints(listen)))
        if connect:
            conf.insert_json5("connect/endpoints", json.dumps(_endpoints(connect)))
        conf.insert_json5("transport/link/tx/lease", str(int(lease_ms)))
        conf.insert_json5("transport/link/tx/keep_alive", str(KEEP_ALIVE))
    except Exception as err:
        raise UsageError(f"zenoh endpoints: {str(err).splitlines()[0][:160]}") from None
    return conf


def mode_of(conf: zenoh.Config) -> str:
    return json.loads(conf.get_json("mode") or '"peer"') or "peer"


def endpoints_of(conf: zenoh.Config, which: str) -> list[str]:
    """`which` = listen | connect; a per-mode table ({router: [...], peer: [...]}) is resolved."""
    value = json.loads(conf.get_json(f"{which}/endpoints") or "[]") or []
    if isinstance(value, dict):
        value = value.get(mode_of(conf)) or []
    return [str(e) for e in value]


def is_secured(conf: zenoh.Config) -> bool:
    """Every endpoint is TLS/QUIC and a CA is named: the peer at the other end is authenticated."""
    ends = endpoints_of(conf, "listen") + endpoints_of(conf, "connect")
    ca = json.loads(conf.get_json("transport/link/tls/root_ca_certificate") or "null")
    return bool(ends) and bool(ca) and all(e.split("/", 1)[0] in SECURE_PROTOCOLS for e in ends)


def open_session(conf: zenoh.Config, logger: logging.Logger | None = None) -> zenoh.Session:
    try:
        session = zenoh.open(conf)
    except Exception as err:  # e.g. the listen port is taken
        raise UsageError(f"cannot open the zenoh session ({str(err).splitlines()[0][:160]})") from None
    if logger is not None and not is_secured(conf):
        logger.warning("zenoh without TLS: trusted-host mode, anyone who reaches these endpoints "
                       "can publish and subscribe (docs/security.md)",
                       extra={"fields": {"mode": mode_of(conf),
                                         "listen": endpoints_of(conf, "listen"),
                                         "connect": endpoints_of(conf, "connect")}})
    return session


def from_args(args, mode: str | None = None) -> zenoh.Config:
    return zenoh_config(args.listen, args.connect, args.zenoh_config, mode=mode)
