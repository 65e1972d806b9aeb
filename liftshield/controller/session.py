"""Opening a zenoh session: embedded peer mode on explicit endpoints by default, or a site file.

The lease is short (1 s, keep-alive every 250 ms) so a hung peer's liveliness token disappears
within about a second. Multicast scouting is off: peers find each other only by the endpoints given.
"""

from __future__ import annotations

import json
import socket
from pathlib import Path

import zenoh

from ..errors import UsageError

LEASE_MS = 1000
KEEP_ALIVE = 4  # keep-alive messages per lease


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
                 config_file: str | None = None, lease_ms: int = LEASE_MS) -> zenoh.Config:
    """Peer mode, explicit endpoints, no multicast; `config_file` (JSON5) replaces the defaults."""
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
    try:
        if listen:
            conf.insert_json5("listen/endpoints", json.dumps(_endpoints(listen)))
        if connect:
            conf.insert_json5("connect/endpoints", json.dumps(_endpoints(connect)))
        conf.insert_json5("transport/link/tx/lease", str(int(lease_ms)))
        conf.insert_json5("transport/link/tx/keep_alive", str(KEEP_ALIVE))
    except Exception as err:
        raise UsageError(f"zenoh endpoints: {str(err).splitlines()[0][:160]}") from None
    return conf


def open_session(conf: zenoh.Config) -> zenoh.Session:
    try:
        return zenoh.open(conf)
    except Exception as err:  # e.g. the listen port is taken
        raise UsageError(f"cannot open the zenoh session ({str(err).splitlines()[0][:160]})") from None


def from_args(args) -> zenoh.Config:
    return zenoh_config(args.listen, args.connect, args.zenoh_config)
