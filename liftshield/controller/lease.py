"""One authority per building: the lease (docs/protocol.md, "One authority per building").

The building grants control to one controller at a time. A controller claims on
`liftshield/{id}/lease/claim`; the building answers on `liftshield/{id}/lease` with who holds the
building and under which epoch (a grant, a renewal or a refusal). The holder's commands carry its
controller id and epoch and renew the lease; so do its heartbeat claims when commands are rarer.
The lease ends when the holder's own liveliness token goes (killed: at once; hung: the zenoh
session lease, ~1 s) or after LEASE_S without a command or heartbeat; the next claim is granted
under a new epoch. A command from anyone else, or under an old epoch, is refused and counted.

`BuildingAuthority` is the building's side (zenoh callbacks only queue; the building's thread
calls `tick`); `LeaseView` is one building's lease as one controller sees it (pure state, the
controller node does the I/O).
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections import Counter

import zenoh
from prometheus_client import CollectorRegistry, Counter as PromCounter, Gauge

from . import protocol as P
from .telemetry import log

LEASE_S = 1.0  # the lease lasts this long without a command or heartbeat from the holder
HEARTBEAT_S = 0.25  # the holder renews this often (commands renew it too)
CLAIM_EVERY_S = 0.25  # a controller without the lease claims at most this often
STANDBY_DELAY_S = 0.5  # a standby's first claim waits this long: the active one, if up, wins
REFUSAL_REPLY_S = 0.1  # the building answers refused claims at most this often (a claim flood)
SEQ_WINDOW = 64  # a state may run this far ahead of what the building last said (lease messages)
CLAIM_QUEUE = 256  # claims and token changes waiting for the building's thread
REMEMBERED_IDS = 64  # claimant ids remembered for once-per-id refusal logs


class BuildingAuthority:
    """The building's lease: who may command it, under which epoch, until when."""

    def __init__(self, session: zenoh.Session, building_id: str, logger: logging.Logger,
                 registry: CollectorRegistry, event, wake, lease_s: float = LEASE_S):
        self.id, self.logger, self._event, self._wake = building_id, logger, event, wake
        self.lease_s = lease_s
        self.holder: str | None = None
        self.epoch = 0
        self.renewed = 0.0  # monotonic time of the holder's last command or heartbeat
        self.grants = 0
        self.refused_claims = 0
        self.revoked: Counter[str] = Counter()  # why leases ended: token_lost, expired
        self.invalid_claims = 0
        self.queue_full = 0
        self.alive: set[str] = set()  # controllers whose own token is up
        self._logged_refusals: set[str] = set()
        self._last_refusal_reply = -math.inf
        self._last_refusal_event = -math.inf
        self._run_id, self._seq = "", 0
        self._queue: queue.Queue = queue.Queue(maxsize=CLAIM_QUEUE)
        self._signal = threading.Event()
        self.m_grants = PromCounter("liftshield_building_lease_grants_total",
                                    "leases granted (each a new epoch)", registry=registry)
        self.m_refused = PromCounter("liftshield_building_lease_refused_total",
                                     "claims refused: another controller holds the building",
                                     registry=registry)
        self.m_revoked = PromCounter("liftshield_building_lease_revoked_total",
                                     "leases ended", ["reason"], registry=registry)
        self.m_epoch = Gauge("liftshield_building_lease_epoch", "the current lease epoch (0: none)",
                             registry=registry)
        self._pub = session.declare_publisher(P.key(building_id, P.LEASE))
        self._claims = session.declare_subscriber(P.key(building_id, P.LEASE_CLAIM), self._on_claim)
        self._tokens = session.liveliness().declare_subscriber(
            P.holder_token(building_id, "*"), self._on_token, history=True)

    # -- zenoh callbacks: queue only ---------------------------------------------------------------
    def _on_claim(self, sample: zenoh.Sample) -> None:
        self._put(("claim", sample.payload.to_bytes()))

    def _on_token(self, sample: zenoh.Sample) -> None:
        cid = str(sample.key_expr).rsplit("/", 1)[-1]
        self._put(("token", cid, sample.kind == zenoh.SampleKind.PUT))

    def _put(self, item) -> None:
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            self.queue_full += 1
        self._signal.set()
        self._wake()

    # -- the building's thread ---------------------------------------------------------------------
    def tick(self, run_id: str, seq: int) -> None:
        """Handle queued claims and token changes, and expire a lease that was not renewed."""
        self._run_id, self._seq = run_id, seq
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                break
            if item[0] == "claim":
                self._claim(item[1])
            else:
                self._token(item[1], item[2])
        if self.holder is not None and time.monotonic() - self.renewed > self.lease_s:
            self._end("expired", f"no command or heartbeat for {self.lease_s:.1f} s")

    def wait(self, until: float, run_id: str, seq: int) -> None:
        """Sleep until the monotonic time `until`, answering claims meanwhile (a slow step rate
        must not slow a takeover)."""
        while True:
            self.tick(run_id, seq)
            remaining = until - time.monotonic()
            if remaining <= 0:
                return
            self._signal.wait(min(remaining, HEARTBEAT_S))
            self._signal.clear()

    def check(self, cmd: P.CommandMsg) -> tuple[str, str] | None:
        """(reason, detail) when the command does not come from the holder under its epoch."""
        if self.holder is None:
            return "no_lease", f"from {cmd.controller_id[:64]!r}: no controller holds the lease"
        if cmd.controller_id != self.holder:
            return "not_holder", f"from {cmd.controller_id[:64]!r}; {self.holder!r} holds epoch {self.epoch}"
        if cmd.epoch != self.epoch:
            return "old_epoch", f"epoch {cmd.epoch}, the lease is at {self.epoch}"
        return None

    def tell(self) -> None:
        """Say who holds the building (rate-limited): a refused command's sender learns at once
        that its lease is gone instead of at its next heartbeat."""
        now = time.monotonic()
        if now - self._last_refusal_reply >= REFUSAL_REPLY_S:
            self._last_refusal_reply = now
            self._publish()

    def renew(self) -> None:
        self.renewed = time.monotonic()

    def summary(self) -> dict:
        return {"holder": self.holder, "epoch": self.epoch, "grants": self.grants,
                "refused_claims": self.refused_claims, "revoked": dict(self.revoked),
                "invalid_claims": self.invalid_claims, "claims_dropped": self.queue_full}

    # -- the rules ---------------------------------------------------------------------------------
    def _claim(self, raw: bytes) -> None:
        try:
            claim = P.decode_lease_claim(raw, self.id)
        except P.Rejected:
            self.invalid_claims += 1
            return
        cid, now = claim.controller_id, time.monotonic()
        if self.holder == cid:
            self.renewed = now
            self._publish()
        elif self.holder is None:
            self.holder, self.renewed = cid, now
            self.epoch += 1
            self.grants += 1
            self.m_grants.inc()
            self.m_epoch.set(self.epoch)
            log(self.logger, logging.INFO, "lease granted", building=self.id, controller_id=cid,
                epoch=self.epoch, seq=self._seq)
            self._event("lease_granted", self._seq, {"controller_id": cid, "epoch": self.epoch})
            self._publish()
        else:
            self.refused_claims += 1
            self.m_refused.inc()
            if cid not in self._logged_refusals and len(self._logged_refusals) < REMEMBERED_IDS:
                self._logged_refusals.add(cid)
                log(self.logger, logging.INFO if claim.standby else logging.WARNING,
                    "lease claim refused", building=self.id, controller_id=cid, holder=self.holder,
                    epoch=self.epoch, standby=claim.standby)
            if now - self._last_refusal_event >= 1.0:  # an event a second at most
                self._last_refusal_event = now
                self._event("lease_refused", self._seq, {"controller_id": cid, "holder": self.holder,
                                                         "epoch": self.epoch,
                                                         "refused_total": self.refused_claims})
            if now - self._last_refusal_reply >= REFUSAL_REPLY_S:
                self._last_refusal_reply = now
                self._publish(refused=cid)

    def _token(self, cid: str, alive: bool) -> None:
        if alive:
            if len(self.alive) < REMEMBERED_IDS:
                self.alive.add(cid)
            return
        self.alive.discard(cid)
        if cid == self.holder:
            self._end("token_lost", "the holder's liveliness token is gone")

    def _end(self, reason: str, detail: str) -> None:
        was = self.holder
        self.holder = None
        self.revoked[reason] += 1
        self.m_revoked.labels(reason).inc()
        self.m_epoch.set(0)
        log(self.logger, logging.WARNING, "lease ended", building=self.id, controller_id=was,
            epoch=self.epoch, reason=reason, seq=self._seq)
        self._event("lease_ended", self._seq, {"controller_id": was, "epoch": self.epoch,
                                               "reason": reason, "detail": detail})
        self._publish()  # "free": a standby claims at once

    def _publish(self, refused: str = "") -> None:
        if not self._run_id:
            return  # no state published yet: nothing to name
        msg = P.LeaseMsg(building_id=self.id, run_id=self._run_id, seq=self._seq,
                         controller_id=self.holder or "", epoch=self.epoch,
                         expires_s=self.lease_s if self.holder else 0.0, refused=refused)
        self._pub.put(P.encode(msg))


class LeaseView:
    """One building's lease as one controller sees it: whether it holds it, and the building's
    own word on its run and sequence (the only source a controller re-syncs on)."""

    def __init__(self, controller_id: str, standby: bool = False):
        self.me, self.standby = controller_id, standby
        self.run_id = ""  # the building's run, from its lease messages
        self.seq = 0  # the building's seq in its latest lease message
        self.holder = ""
        self.epoch = 0
        self.heard = -math.inf  # monotonic time of the latest lease message
        self.last_claim = -math.inf
        self.refusals = 0
        self.since = time.monotonic()

    @property
    def holds(self) -> bool:
        return self.holder == self.me and self.epoch > 0

    def claim_due(self, now: float, urgent: bool = False) -> bool:
        if self.holds:
            return now - self.last_claim >= HEARTBEAT_S
        if now - self.last_claim < CLAIM_EVERY_S:
            return False
        if self.standby and self.last_claim == -math.inf and now - self.since < STANDBY_DELAY_S:
            return False
        # Claim when the lease is free, when the holder has not been heard of for a lease, at
        # the start, or when a state names a run the building has not confirmed to us.
        return urgent or not self.holder or now - self.heard > LEASE_S or self.last_claim == -math.inf

    def claim(self, now: float, building_id: str) -> bytes:
        self.last_claim = now
        return P.encode(P.LeaseClaimMsg(building_id=building_id, controller_id=self.me,
                                        epoch=self.epoch if self.holds else 0, standby=self.standby))

    def update(self, msg: P.LeaseMsg, now: float) -> set[str]:
        """Take in a lease message; what changed: run, granted, lost, refused."""
        changes = set()
        held, epoch = self.holds, self.epoch
        if msg.run_id != self.run_id:
            changes.add("run")
        self.run_id, self.seq, self.heard = msg.run_id, msg.seq, now
        self.holder, self.epoch = msg.controller_id, msg.epoch
        if self.holds and (not held or "run" in changes or self.epoch != epoch):
            changes.add("granted")
        elif held and not self.holds:
            changes.add("lost")
        if msg.refused == self.me:
            self.refusals += 1
            changes.add("refused")
        return changes
