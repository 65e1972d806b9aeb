"""The controller service: for every state message, validate, decide (policy, then the shield) and
publish the command that answers it. One controller serves many buildings (a key-expression
wildcard); each building has its own policy memory, shield memory and traffic-context estimate.

A controller commands a building only while it holds the building's lease (lease.py); without
it, it stands by: it follows the states (hot: its memory stays current) and publishes nothing,
and claims the lease when it falls free. It follows only the run the building names in its own
lease messages, so a forged run id or sequence jump can neither reset its shield nor lock the
building out.

Zenoh callbacks only put (kind, key, payload) on the inbox; one worker thread owns every building,
so no state is shared between threads and nothing needs a lock.
"""

from __future__ import annotations

import json
import logging
import os
import queue
import re
import socket
import threading
import time
from collections import Counter
from dataclasses import dataclass, field

import zenoh
from prometheus_client import Counter as PromCounter, Gauge

from ..errors import USER_ERRORS
from ..sim.config import BuildingConfig, make_config
from ..sim.context import ContextEstimator
from . import protocol as P
from .lease import SEQ_WINDOW, LeaseView
from .policy_source import PolicySource
from .telemetry import ControllerMetrics, log

MAX_BUILDINGS = 256  # a wildcard must not let stray keys grow memory without bound


@dataclass
class Served:
    """One building as the controller knows it."""

    building_id: str
    token: object = None
    command_pub: object = None
    events_pub: object = None
    run_id: str = ""
    episode: int = -1
    last_seq: int = 0
    config_key: str = ""
    config: BuildingConfig | None = None
    policy: object = None
    shield: object = None
    refused_configs: dict = field(default_factory=dict)  # config json -> why the model cannot serve it
    context: ContextEstimator | None = None
    mode: str = "policy"
    commands: int = 0
    interventions: int = 0
    shield_fallback_steps: int = 0
    policy_errors: int = 0
    rejected: Counter = field(default_factory=Counter)
    last_decision_us: float = 0.0
    lease: LeaseView | None = None
    claim_pub: object = None
    lease_sub: object = None
    holder_token: object = None
    pending: tuple | None = None  # the newest state of a run the building has not named yet
    hot: P.CommandMsg | None = None  # the standby's answer to the latest state, unpublished
    shield_resets: int = 0


class ControllerNode:
    def __init__(self, session: zenoh.Session, source: PolicySource, buildings: list[str] | None = None,
                 metrics: ControllerMetrics | None = None, logger: logging.Logger | None = None,
                 max_buildings: int = MAX_BUILDINGS, controller_id: str | None = None,
                 standby: bool = False):
        self.session, self.source = session, source
        self.id = P.check_controller_id(controller_id or default_controller_id())
        self.standby = standby
        self.metrics = metrics or ControllerMetrics()
        self.logger = logger or logging.getLogger("liftshield.controller")
        self.max_buildings = max_buildings
        self.buildings: dict[str, Served] = {}
        self.rejected: Counter[str] = Counter()
        self.dropped = 0
        self.superseded = 0  # states skipped because a newer one of the same building was queued
        self.internal_errors = 0
        self.started = time.time()
        self._inbox: queue.Queue = queue.Queue(maxsize=4096)
        self._stop = threading.Event()
        ids = [P.check_building_id(b) for b in buildings] if buildings else None
        chunks = ids or ["*"]
        self._subs = [session.declare_subscriber(P.key(b, P.STATE), self._on_state) for b in chunks]
        self._queryables = [session.declare_queryable(P.key(b, P.STATUS), self._on_query)
                            for b in chunks]
        self.lease_metrics = LeaseMetrics(self.metrics.registry)
        for b in ids or []:  # named buildings: announce ourselves before their first state
            self._served(b)
        self.metrics.model.labels(source.model_id).set(1)

    # -- zenoh callbacks: no zenoh calls, no blocking --------------------------------------------
    def _on_state(self, sample: zenoh.Sample) -> None:
        self._put(("state", str(sample.key_expr), sample.payload.to_bytes()))

    def _on_lease(self, sample: zenoh.Sample) -> None:
        self._put(("lease", str(sample.key_expr), sample.payload.to_bytes()))

    def _on_query(self, query: zenoh.Query) -> None:
        self._put(("query", str(query.key_expr), query))

    def _put(self, item) -> None:
        try:
            self._inbox.put_nowait(item)
        except queue.Full:
            self.dropped += 1

    # -- the worker ----------------------------------------------------------------------------
    def serve(self, until: float | None = None) -> None:
        """Handle messages until stop() (or the monotonic deadline `until`)."""
        while not self._stop.is_set() and (until is None or time.monotonic() < until):
            self._lease_tick()
            try:
                batch = [self._inbox.get(timeout=0.05)]
            except queue.Empty:
                continue
            while True:  # take whatever else is waiting, so a backlog can be coalesced
                try:
                    batch.append(self._inbox.get_nowait())
                except queue.Empty:
                    break
            # After a stall (e.g. SIGSTOP) only each building's newest state can still be
            # answered in time: older ones are skipped, not answered late.
            newest = {key_expr: i for i, (kind, key_expr, _) in enumerate(batch) if kind == "state"}
            for i, (kind, key_expr, payload) in enumerate(batch):
                try:
                    if kind == "query":
                        self._answer(payload)
                    elif kind == "lease":
                        self.handle_lease(key_expr, payload)
                    elif newest[key_expr] == i:
                        self.handle_state(key_expr, payload, time.perf_counter())
                    else:
                        self.superseded += 1
                except Exception as err:  # a bug of ours must not stop every building's service
                    self.internal_errors += 1
                    log(self.logger, logging.ERROR, "internal error", key=key_expr,
                        error=f"{type(err).__name__}: {err}"[:300])

    def start(self) -> threading.Thread:
        t = threading.Thread(target=self.serve, name="controller", daemon=True)
        t.start()
        return t

    def stop(self) -> None:
        self._stop.set()

    def handle_state(self, key_expr: str, raw: bytes, received: float) -> None:
        bid = P.building_of(key_expr)
        b = self.buildings.get(bid) if bid else None
        try:
            if bid is None or not P.BUILDING_ID.match(bid):
                raise P.Rejected("building_id", f"key {key_expr[:80]!r} names no building")
            msg = P.decode_state(raw, bid)
            if b is None:
                if len(self.buildings) >= self.max_buildings:
                    raise P.Rejected("too_many_buildings", f"already serving {self.max_buildings}")
                b = self._served(bid)
            if msg.run_id != b.lease.run_id:
                # A run the building has not named in its own lease messages: ask it (a claim
                # is answered with its run and seq) and keep the state until it answers.
                b.pending = (key_expr, raw, received, msg.run_id)
                self._claim(b, urgent=True)
                if not b.lease.run_id:
                    return  # nothing heard from the building yet: not a fault
                raise P.Rejected("unknown_run", f"run {msg.run_id[:16]!r}, the building's is "
                                                f"{b.lease.run_id!r}")
            rebuilt = self._configuration(b, msg)
            config = rebuilt[0] if rebuilt else b.config
            last = b.last_seq
            if msg.seq <= last:
                self._claim(b, urgent=True)  # a forged jump may have moved `last`: re-sync
                raise P.Rejected("duplicate" if msg.seq == last else "stale",
                                 f"state seq {msg.seq}, last was {last}")
            if msg.seq > max(last, b.lease.seq) + SEQ_WINDOW:
                self._claim(b, urgent=True)  # the building's answer says where it really is
                raise P.Rejected("seq_jump", f"state seq {msg.seq}, last was {last}, the "
                                             f"building said {b.lease.seq}")
            state = P.check_state(msg, config)
        except P.Rejected as r:
            self._reject(b, r)
            return
        # Only a state that passed every check may change what we remember of the building.
        if rebuilt:
            b.config, b.policy, b.shield, b.config_key = rebuilt
            b.context, b.episode = ContextEstimator(config), -1
        b.last_seq = msg.seq
        if msg.episode != b.episode:  # a new episode: fresh memory, seeded like in-process eval
            b.episode = msg.episode
            b.shield.reset(msg.seed)
            b.shield_resets += 1
            b.context.reset()
        self._decide(b, msg, state, received)

    # -- the lease ---------------------------------------------------------------------------------
    def handle_lease(self, key_expr: str, raw: bytes) -> None:
        """The building's word on who holds it, its run and its seq."""
        bid = P.building_of(key_expr)
        b = self.buildings.get(bid) if bid else None
        if b is None:
            return  # a building we do not serve
        try:
            msg = P.decode_lease(raw, bid)
        except P.Rejected as r:
            self._reject(b, r)
            return
        was_holder = b.lease.holder
        changes = b.lease.update(msg, time.monotonic())
        if "run" in changes:  # a new run (the building restarted): its own word, so follow it
            b.run_id, b.last_seq, b.episode = msg.run_id, 0, -1
        elif b.last_seq > msg.seq:
            b.last_seq = msg.seq  # a forged state moved us ahead of the building: re-sync
        m = self.lease_metrics
        m.holder.labels(bid).set(int(b.lease.holds))
        if "granted" in changes:
            m.grants.labels(bid).inc()
            log(self.logger, logging.INFO, "lease granted", building=bid, controller_id=self.id,
                epoch=msg.epoch, seq=msg.seq)
            self._event(b, "lease_granted", msg.seq, {"controller_id": self.id, "epoch": msg.epoch})
            if b.hot is not None and b.hot.run_id == b.run_id and b.hot.seq == b.last_seq:
                self._publish(b, b.hot)  # take over the step in progress at once
        if "lost" in changes:
            log(self.logger, logging.WARNING, "lease lost", building=bid, controller_id=self.id,
                holder=msg.controller_id, epoch=msg.epoch)
            self._event(b, "lease_lost", msg.seq, {"holder": msg.controller_id, "epoch": msg.epoch})
        if not b.lease.holds and msg.controller_id and msg.controller_id != was_holder:
            m.refused.labels(bid).inc()
            log(self.logger, logging.INFO if self.standby else logging.WARNING,
                "standing by: another controller holds the building" if self.standby else
                "lease refused: another controller holds the building", building=bid,
                controller_id=self.id, holder=msg.controller_id, epoch=msg.epoch)
            self._event(b, "lease_refused", msg.seq, {"controller_id": self.id,
                                                      "holder": msg.controller_id,
                                                      "epoch": msg.epoch, "standby": self.standby})
        if b.pending is not None:  # the state that waited for the building's word
            (key, raw_state, received, run_id), b.pending = b.pending, None
            if run_id == b.lease.run_id:
                self.handle_state(key, raw_state, received)

    def _claim(self, b: Served, urgent: bool = False) -> None:
        now = time.monotonic()
        if b.lease.claim_due(now, urgent):
            b.claim_pub.put(b.lease.claim(now, b.building_id))

    def _lease_tick(self) -> None:
        """Heartbeats from the holder, claims from a standby when the lease is free."""
        for b in self.buildings.values():
            self._claim(b)

    def _publish(self, b: Served, cmd: P.CommandMsg) -> None:
        b.command_pub.put(P.encode(cmd.model_copy(update={"controller_id": self.id,
                                                           "epoch": b.lease.epoch})))

    def _served(self, bid: str) -> Served:
        b = Served(bid, lease=LeaseView(self.id, self.standby))
        b.command_pub = self.session.declare_publisher(P.key(bid, P.COMMAND))
        b.events_pub = self.session.declare_publisher(P.key(bid, P.EVENTS))
        b.token = self.session.liveliness().declare_token(P.key(bid, P.TOKEN))
        b.holder_token = self.session.liveliness().declare_token(P.holder_token(bid, self.id))
        b.claim_pub = self.session.declare_publisher(P.key(bid, P.LEASE_CLAIM))
        b.lease_sub = self.session.declare_subscriber(P.key(bid, P.LEASE), self._on_lease)
        self.buildings[bid] = b
        self.metrics.buildings.set(len(self.buildings))
        log(self.logger, logging.INFO, "serving building", building=bid)
        return b

    def _configuration(self, b: Served, msg: P.StateMsg):
        """None when the building's config is unchanged, else (config, policy, shield, key) built
        for the new one; Rejected when it is not a config, or the model does not fit it."""
        key = json.dumps(msg.config, sort_keys=True)
        if key == b.config_key:
            return None
        if key in b.refused_configs:
            raise P.Rejected("model_mismatch", b.refused_configs[key])
        try:
            config = make_config(msg.config)
        except USER_ERRORS as err:  # not a building config at all: this message is bad
            raise P.Rejected("invalid", f"config: {err}") from None
        try:
            policy, shield = self.source.make(config)
        except USER_ERRORS as err:
            if len(b.refused_configs) < 8:  # remembered so the model is not reloaded each step
                b.refused_configs[key] = str(err)
            log(self.logger, logging.ERROR, "cannot serve building", building=b.building_id,
                reason=str(err))
            raise P.Rejected("model_mismatch", str(err)) from None
        return config, policy, shield, key

    def _decide(self, b: Served, msg: P.StateMsg, state, received: float) -> None:
        shield = b.shield
        before = shield.stats()
        try:
            proposed = b.policy.decide(state)
        except Exception as err:  # a policy fault must not stop the building: the shield covers
            proposed = None
            b.policy_errors += 1
            self.metrics.policy_errors.labels(b.building_id).inc()
            log(self.logger, logging.ERROR, "policy error", building=b.building_id,
                error=f"{type(err).__name__}: {err}"[:200], seq=msg.seq)
        targets = shield.decide_with(state, proposed)
        decision = shield.last_decision  # the Decision behind `targets`: records and mode
        after = shield.stats()
        n_int = after.get("interventions", 0) - before.get("interventions", 0)
        fell_back = after.get("fallback_steps", 0) > before.get("fallback_steps", 0)
        b.context.update(state)
        elapsed = time.perf_counter() - received
        cmd = P.CommandMsg(building_id=b.building_id, run_id=msg.run_id, seq=msg.seq,
                           targets=[int(t) for t in targets], mode=decision.mode,
                           model_id=self.source.model_id, shielded=self.source.shield,
                           interventions=n_int,
                           shield_fallback=fell_back, decision_us=elapsed * 1e6)
        if b.lease.holds:
            self._publish(b, cmd)
            b.hot = None
        else:  # standing by: ready to answer this step if the lease comes our way
            b.hot = cmd
        self.metrics.decision.observe(time.perf_counter() - received)
        self.metrics.commands.labels(b.building_id).inc(b.lease.holds)
        b.commands += b.lease.holds
        b.interventions += n_int
        b.shield_fallback_steps += fell_back
        b.last_decision_us = elapsed * 1e6
        if fell_back:
            self.metrics.shield_fallback.labels(b.building_id).inc()
        if decision.interventions and b.lease.holds:  # a standby's decisions are not applied
            for i in decision.interventions:
                self.metrics.interventions.labels(b.building_id, i.rule).inc()
            self._event(b, "interventions", msg.seq,
                        {"records": [i.to_dict() for i in decision.interventions[:32]]})
        if decision.mode != b.mode:
            why = next((i.reason for i in decision.interventions if i.rule == "mode"), "")
            log(self.logger, logging.WARNING, "mode change", building=b.building_id,
                mode=decision.mode, was=b.mode, reason=why, seq=msg.seq)
            self._event(b, "mode_change", msg.seq, {"mode": decision.mode, "was": b.mode,
                                                    "reason": why})
            b.mode = decision.mode
            self.metrics.mode.labels(b.building_id).set(decision.mode != "policy")

    def _reject(self, b: Served | None, r: P.Rejected) -> None:
        self.rejected[r.reason] += 1
        self.metrics.rejected.labels(r.reason).inc()
        log(self.logger, logging.WARNING, "state rejected", building=b.building_id if b else None,
            reason=r.reason, detail=r.detail[:200])
        if b is not None:
            b.rejected[r.reason] += 1
            self._event(b, "rejected", 0, {"reason": r.reason, "detail": r.detail[:200]})

    def _event(self, b: Served, event: str, seq: int, detail: dict) -> None:
        b.events_pub.put(P.encode(P.EventMsg(building_id=b.building_id, source="controller",
                                             event=event, seq=seq, detail=detail)))

    # -- controller/status ------------------------------------------------------------------------
    def status(self, b: Served) -> dict:
        return {"schema_version": P.SCHEMA_VERSION, "building_id": b.building_id,
                "model_id": self.source.model_id, "policy": self.source.spec,
                "controller_id": self.id, "role": "holder" if b.lease.holds else "standby",
                "lease_holder": b.lease.holder, "epoch": b.lease.epoch,
                "lease_refusals": b.lease.refusals, "shield_resets": b.shield_resets,
                "shield": self.source.shield, "mode": b.mode, "run_id": b.run_id,
                "last_seq": b.last_seq, "commands": b.commands, "interventions": b.interventions,
                "shield_fallback_steps": b.shield_fallback_steps, "policy_errors": b.policy_errors,
                "refused": list(b.refused_configs.values()), "rejected": dict(b.rejected),
                "rejected_all_buildings": dict(self.rejected), "dropped": self.dropped,
                "superseded": self.superseded, "internal_errors": self.internal_errors,
                "context": b.context.pattern() if b.context else None,
                "last_decision_us": round(b.last_decision_us, 1),
                "uptime_s": round(time.time() - self.started, 1)}

    def _answer(self, query: zenoh.Query) -> None:
        asked = zenoh.KeyExpr(str(query.key_expr))
        try:
            for bid, b in self.buildings.items():
                k = P.key(bid, P.STATUS)
                if asked.intersects(zenoh.KeyExpr(k)):
                    query.reply(k, json.dumps(self.status(b)))
        finally:
            query.drop()


def default_controller_id() -> str:
    """host-pid: unique per process on a site, readable in logs (the lease's holder name)."""
    host = re.sub(r"[^A-Za-z0-9_-]", "-", socket.gethostname())[:40] or "controller"
    return f"{host}-{os.getpid()}"


class LeaseMetrics:
    def __init__(self, registry):
        self.holder = Gauge("liftshield_controller_lease_holder",
                            "1 while this controller holds the building's lease", ["building"],
                            registry=registry)
        self.grants = PromCounter("liftshield_controller_lease_grants_total",
                                  "leases granted to this controller", ["building"], registry=registry)
        self.refused = PromCounter("liftshield_controller_lease_refused_total",
                                   "times told another controller holds the building", ["building"],
                                   registry=registry)
