"""The controller service: for every state message, validate, decide (policy, then the shield) and
publish the command that answers it. One controller serves many buildings (a key-expression
wildcard); each building has its own policy memory, shield memory and traffic-context estimate.

A controller commands a building only while it holds the building's lease (lease.py); without
it, it stands by: it follows the states (hot: its memory stays current) and publishes nothing,
and claims the lease when it falls free. It follows only the run the building names in its own
lease messages, so a forged run id or sequence jump can neither reset its shield nor lock the
building out (nor, refused in the callback, push a real state out of the inbox).

Zenoh callbacks check a state (size first, then JSON, schema, bounds, run and sequence: cheap,
no zenoh calls, no blocking) and leave the newest valid one per building in the inbox
(controller/inbox.py). A few worker threads take buildings in turn, never two the same one, so a
building's memory is only ever touched by one thread at a time. A building silent for `idle_s`
is forgotten: its slot, memory, token and metric labels come back.
"""

from __future__ import annotations

import json
import logging
import os
import re
import socket
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass, field

import zenoh
from prometheus_client import Counter as PromCounter, Gauge

from ..errors import USER_ERRORS
from ..shield import derive_promise
from ..sim.config import BuildingConfig, make_config
from ..sim.context import ContextEstimator
from . import protocol as P
from . import qos
from .inbox import Inbox, Pending
from .lease import SEQ_WINDOW, LeaseView
from .policy_source import PolicySource
from .telemetry import ControllerMetrics, Throttle, log

MAX_BUILDINGS = 256  # a wildcard must not let stray keys grow memory without bound
IDLE_S = 30.0  # a building silent this long is forgotten (its slot comes back)
WORKERS = 4  # decision threads: a slow building holds one, the others keep their turn
REFUSED_CONFIGS = 8  # per building: configs its model cannot serve, remembered to refuse cheaply
NOTES = 256  # rejection events waiting for a worker to publish them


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
    last_state: object = None  # the last accepted BuildingState (progress checks)
    last_seen: float = 0.0  # monotonic time of the last accepted state
    skipped: int = 0  # states received since the last accepted one but not decided
    config_key: str = ""
    known: tuple = (None, None)  # (config as sent, BuildingConfig) as one value, for the callbacks
    config: BuildingConfig | None = None
    policy: object = None
    shield: object = None
    model_id: str = ""  # the model this building's policy actually runs
    promise: object = None  # the shield's Promise for this building's shape (shield.promise)
    refused_configs: dict = field(default_factory=dict)  # config json -> why the model cannot serve it
    context: ContextEstimator | None = None
    mode: str = "policy"
    commands: int = 0
    interventions: int = 0
    shield_fallback_steps: int = 0
    shield_plain_steps: int = 0  # of those, the steps the fallback plan ran alone (Shield._drives_help)
    policy_errors: int = 0
    lost: int = 0
    rules: set = field(default_factory=set)  # intervention rules seen (metric labels to remove)
    rejected: Counter = field(default_factory=Counter)
    last_decision_us: float = 0.0
    lease: LeaseView | None = None
    claim_pub: object = None
    lease_sub: object = None
    holder_token: object = None
    pending: Pending | None = None  # the newest state of a run the building has not named yet
    claim_wanted: bool = False  # a callback saw cause to ask the building (a worker claims)
    hot: P.CommandMsg | None = None  # the standby's answer to the latest state, unpublished
    shield_resets: int = 0


class ControllerNode:
    def __init__(self, session: zenoh.Session, source: PolicySource, buildings: list[str] | None = None,
                 metrics: ControllerMetrics | None = None, logger: logging.Logger | None = None,
                 max_buildings: int = MAX_BUILDINGS, idle_s: float = IDLE_S, workers: int = WORKERS,
                 controller_id: str | None = None, standby: bool = False):
        self.session, self.source = session, source
        self.id = P.check_controller_id(controller_id or default_controller_id())
        self.standby = standby
        self.metrics = metrics or ControllerMetrics()
        self.logger = logger or logging.getLogger("liftshield.controller")
        self.max_buildings, self.idle_s, self.workers = max_buildings, idle_s, max(1, workers)
        self.buildings: dict[str, Served] = {}
        self.rejected: Counter[str] = Counter()
        self.dropped = 0
        self.superseded = 0  # valid states replaced by a newer valid one of the same building
        self.internal_errors = 0
        self.started = time.time()
        self._lock = threading.Lock()  # the buildings table and the counters above
        self.inbox = Inbox(max_pending=max_buildings)
        self.throttle = Throttle()
        self._notes: deque = deque()  # (building, reason, detail, suppressed) to publish as events
        self._stop = threading.Event()
        self._next_sweep = 0.0
        # Deploying models (deploy/rollout.py attaches itself): which model drives each building,
        # swaps at step boundaries, shadow, rollback monitors. None: the one --policy everywhere.
        self.deployment = None
        ids = [P.check_building_id(b) for b in buildings] if buildings else None
        self.named = set(ids or [])
        chunks = ids or ["*"]
        self._subs = [session.declare_subscriber(P.key(b, P.STATE), self._on_state) for b in chunks]
        self._queryables = [session.declare_queryable(P.key(b, P.STATUS), self._on_query)
                            for b in chunks]
        self.lease_metrics = LeaseMetrics(self.metrics.registry)
        for b in ids or []:  # named buildings: announce ourselves before their first state
            self._served(b)
        self.metrics.model.labels(source.model_id).set(1)

    # -- zenoh callbacks: cheap checks, no zenoh calls, no blocking -----------------------------
    def _on_state(self, sample: zenoh.Sample) -> None:
        received = time.perf_counter()
        key_expr = str(sample.key_expr)
        bid = P.building_of(key_expr)
        b = None
        try:
            if bid is None or not P.BUILDING_ID.match(bid):
                raise P.Rejected("building_id", f"key {key_expr[:80]!r} names no building")
            b = self.buildings.get(bid)
            size = len(sample.payload)
            if size > P.MAX_PAYLOAD_BYTES:  # refused before it is copied or parsed
                raise P.Rejected("oversized", f"{size} bytes, limit {P.MAX_PAYLOAD_BYTES}")
            msg = P.decode_state(sample.payload.to_bytes(), bid)
            state = None
            if b is None:
                if len(self.buildings) >= self.max_buildings:
                    raise P.Rejected("too_many_buildings", f"already serving {self.max_buildings}")
            else:
                lease = b.lease
                if lease.run_id and msg.run_id != lease.run_id:
                    # Not the run the building names: never in the inbox (it would push the
                    # real state out). A restarted building's first state waits for its answer.
                    b.pending, b.claim_wanted = Pending(msg, None, size, received), True
                    raise P.Rejected("unknown_run", f"run {msg.run_id[:16]!r}, the building's is "
                                                    f"{lease.run_id!r}")
                last = b.last_seq if msg.run_id == b.run_id else 0
                newest = max(last, self.inbox.pending_seq(bid, msg.run_id))
                if msg.seq <= newest:
                    b.claim_wanted = True  # a forged jump may have moved `last`: re-sync
                    raise P.Rejected("duplicate" if msg.seq == newest else "stale",
                                     f"state seq {msg.seq}, newest was {newest}")
                if msg.seq > max(newest, lease.seq) + SEQ_WINDOW:
                    b.claim_wanted = True  # the building's answer says where it really is
                    raise P.Rejected("seq_jump", f"state seq {msg.seq}, newest was {newest}, "
                                                 f"the building said {lease.seq}")
                sent, config = b.known  # one read: a worker may be replacing both
                if config is not None and msg.config == sent:
                    state = P.check_state(msg, config)  # shape too, before it may supersede
        except P.Rejected as r:
            self._reject(bid, b, r)
            return
        outcome = self.inbox.offer(bid, Pending(msg, state, size, received))
        with self._lock:
            if outcome == "superseded":
                self.superseded += 1
                if b is not None:
                    b.skipped += 1
                self.metrics.superseded.inc()
            elif outcome == "full":
                self.dropped += 1
                self.metrics.dropped.labels("state").inc()
        self.metrics.pending_bytes.set(self.inbox.bytes)

    def _on_lease(self, sample: zenoh.Sample) -> None:
        bid = P.building_of(str(sample.key_expr))
        if bid is None or len(sample.payload) > P.LEASE_MAX_BYTES:
            self.metrics.dropped.labels("lease").inc()
            return
        self.inbox.offer_lease(bid, sample.payload.to_bytes())

    def _on_query(self, query: zenoh.Query) -> None:
        if not self.inbox.offer_query(query):
            with self._lock:
                self.dropped += 1
            self.metrics.dropped.labels("query").inc()
            query.drop()

    # -- the workers -----------------------------------------------------------------------------
    def serve(self, until: float | None = None) -> None:
        """Handle messages until stop() (or the monotonic deadline `until`), on `workers` threads
        (this one and workers - 1 more)."""
        helpers = [threading.Thread(target=self._work, args=(until,), name=f"controller-{i}",
                                    daemon=True) for i in range(1, self.workers)]
        for t in helpers:
            t.start()
        try:
            self._work(until)
        finally:
            self._stop.set()
            self.inbox.wake_all()
            for t in helpers:
                t.join(5)

    def _work(self, until: float | None) -> None:
        while not self._stop.is_set() and (until is None or time.monotonic() < until):
            self._publish_notes()
            self._sweep()
            self._lease_tick()
            item = self.inbox.take(timeout=0.05)
            if item is None:
                continue
            try:
                if item[0] == "query":
                    self._answer(item[1])
                elif item[0] == "lease":
                    try:
                        self.handle_lease(item[1], item[2])
                    finally:
                        self.inbox.done(item[1])
                else:
                    try:
                        self.handle(item[1], item[2])
                    finally:
                        self.inbox.done(item[1])
            except Exception as err:  # a bug of ours must not stop every building's service
                with self._lock:
                    self.internal_errors += 1
                log(self.logger, logging.ERROR, "internal error", item=str(item[1])[:80],
                    error=f"{type(err).__name__}: {err}"[:300])
            self.metrics.pending_bytes.set(self.inbox.bytes)

    def start(self) -> threading.Thread:
        t = threading.Thread(target=self.serve, name="controller", daemon=True)
        t.start()
        return t

    def stop(self) -> None:
        self._stop.set()
        self.inbox.wake_all()

    def handle(self, bid: str, p: Pending) -> None:
        """Decide one state that passed the callback's checks (the authoritative checks again)."""
        msg = p.msg
        with self._lock:
            b = self.buildings.get(bid)
        try:
            if b is None:
                if len(self.buildings) >= self.max_buildings:
                    raise P.Rejected("too_many_buildings", f"already serving {self.max_buildings}")
                b = self._served(bid)
            if msg.run_id != b.lease.run_id:
                # A run the building has not named in its own lease messages: ask it (a claim
                # is answered with its run and seq) and keep the state until it answers.
                b.pending = p
                self._claim(b, urgent=True)
                if not b.lease.run_id:
                    return  # nothing heard from the building yet: not a fault
                raise P.Rejected("unknown_run", f"run {msg.run_id[:16]!r}, the building's is "
                                                f"{b.lease.run_id!r}")
            rebuilt = self._configuration(b, msg)
            config = rebuilt[0] if rebuilt else b.config
            last = b.last_seq
            if msg.seq <= last:
                self._claim(b, urgent=True)
                raise P.Rejected("duplicate" if msg.seq == last else "stale",
                                 f"state seq {msg.seq}, last was {last}")
            if msg.seq > max(last, b.lease.seq) + SEQ_WINDOW:
                self._claim(b, urgent=True)
                raise P.Rejected("seq_jump", f"state seq {msg.seq}, last was {last}, the "
                                             f"building said {b.lease.seq}")
            state = p.state if p.state is not None and not rebuilt else P.check_state(msg, config)
            if (not rebuilt and msg.run_id == b.run_id and msg.episode == b.episode
                    and b.last_state is not None):
                P.check_progress(b.last_state, state)
        except P.Rejected as r:
            self._reject(bid, b, r)
            return
        # Only a state that passed every check may change what we remember of the building.
        if rebuilt:
            b.config, b.policy, b.shield, b.config_key = rebuilt
            b.known = (msg.config, b.config)
            b.context, b.episode = ContextEstimator(config), -1
            self._set_model(b, getattr(b.policy, "model_id", self.source.model_id))
            # What the shield can promise this building's shape, said once per config: an operator
            # must see at once when a building lies outside the scope the shield was measured in.
            b.promise = derive_promise(b.config)
            log(self.logger, logging.INFO if b.promise.in_scope else logging.WARNING,
                "building promise", building=bid, promise=b.promise.summary())
        if last and msg.seq > last + 1:  # seqs never received (not merely skipped here)
            gap = max(0, msg.seq - last - 1 - b.skipped)
            if gap:
                b.lost += gap
                self.metrics.lost.inc(gap)
        b.skipped = 0
        b.last_seq, b.last_state, b.last_seen = msg.seq, state, time.monotonic()
        new_episode = msg.episode != b.episode
        if new_episode:  # a new episode: fresh memory, seeded like in-process eval
            b.episode = msg.episode
            b.shield.reset(msg.seed)
            b.shield_resets += 1
            b.context.reset()
        if self.deployment is not None:  # a staged swap or rollback takes effect on this state
            self.deployment.before_decide(b, msg, state, new_episode)
        self._decide(b, msg, state, p.received)

    # -- the lease ---------------------------------------------------------------------------------
    def handle_lease(self, bid: str, raw: bytes) -> None:
        """The building's word on who holds it, its run and its seq."""
        with self._lock:
            b = self.buildings.get(bid)
        if b is None:
            return  # a building we do not serve
        try:
            msg = P.decode_lease(raw, bid)
        except P.Rejected as r:
            self._reject(bid, b, r)
            return
        was_holder = b.lease.holder
        changes = b.lease.update(msg, time.monotonic())
        if "run" in changes:  # a new run (the building restarted): its own word, so follow it
            b.run_id, b.last_seq, b.episode, b.last_state = msg.run_id, 0, -1, None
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
        pending, b.pending = b.pending, None  # the state that waited for the building's word
        if pending is not None and pending.msg.run_id == b.lease.run_id:
            self.handle(bid, pending)

    def _claim(self, b: Served, urgent: bool = False) -> None:
        now = time.monotonic()
        if b.lease.claim_due(now, urgent):
            b.claim_pub.put(b.lease.claim(now, b.building_id))

    def _lease_tick(self) -> None:
        """Heartbeats from the holder, claims from a standby when the lease is free, and the
        claims the callbacks asked for."""
        with self._lock:
            served = list(self.buildings.values())
        for b in served:
            urgent, b.claim_wanted = b.claim_wanted, False
            try:
                self._claim(b, urgent)
            except Exception:  # forgotten meanwhile: its publisher is gone
                pass

    def _publish(self, b: Served, cmd: P.CommandMsg) -> None:
        b.command_pub.put(P.encode(cmd.model_copy(update={"controller_id": self.id,
                                                           "epoch": b.lease.epoch})))

    def _served(self, bid: str) -> Served:
        b = Served(bid, last_seen=time.monotonic(), lease=LeaseView(self.id, self.standby))
        b.command_pub = qos.control_publisher(self.session, P.key(bid, P.COMMAND))
        b.events_pub = qos.telemetry_publisher(self.session, P.key(bid, P.EVENTS))
        b.token = self.session.liveliness().declare_token(P.key(bid, P.TOKEN))
        b.holder_token = self.session.liveliness().declare_token(P.holder_token(bid, self.id))
        b.claim_pub = qos.control_publisher(self.session, P.key(bid, P.LEASE_CLAIM))
        b.lease_sub = self.session.declare_subscriber(P.key(bid, P.LEASE), self._on_lease)
        with self._lock:
            self.buildings[bid] = b
            self.metrics.buildings.set(len(self.buildings))
        log(self.logger, logging.INFO, "serving building", building=bid)
        return b

    def _set_model(self, b: Served, model_id: str) -> None:
        if model_id != b.model_id:
            if b.model_id:
                _forget(self.metrics.building_model, b.building_id, b.model_id)
            b.model_id = model_id
            self.metrics.building_model.labels(b.building_id, model_id).set(1)

    def _sweep(self) -> None:
        """Forget buildings silent for idle_s (not the named ones): slot, memory, token, labels."""
        now = time.monotonic()
        if now < self._next_sweep:
            return
        self._next_sweep = now + min(1.0, self.idle_s / 4)
        with self._lock:
            idle = [b for bid, b in self.buildings.items() if bid not in self.named
                    and now - b.last_seen > self.idle_s and not self.inbox.busy(bid)]
            for b in idle:
                del self.buildings[b.building_id]
            self.metrics.buildings.set(len(self.buildings))
        for b in idle:
            if self.deployment is not None:
                self.deployment.forget(b.building_id)
            for handle in (b.token, b.command_pub, b.events_pub, b.holder_token, b.claim_pub,
                           b.lease_sub):
                try:
                    handle.undeclare()
                except Exception:  # the session may be closing
                    pass
            m = self.metrics
            for metric in (m.commands, m.shield_fallback, m.shield_plain, m.mode, m.policy_errors,
                           self.lease_metrics.holder, self.lease_metrics.grants,
                           self.lease_metrics.refused):
                _forget(metric, b.building_id)
            if b.model_id:
                _forget(m.building_model, b.building_id, b.model_id)
            for rule in b.rules:
                _forget(m.interventions, b.building_id, rule)
            log(self.logger, logging.INFO, "building forgotten", building=b.building_id,
                idle_s=round(now - b.last_seen, 1))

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
        source = self.source if self.deployment is None else self.deployment.source_for(b, config)
        try:
            policy, shield = source.make(config)
        except USER_ERRORS as err:
            if len(b.refused_configs) < REFUSED_CONFIGS:  # remembered so the model is not reloaded each step
                b.refused_configs[key] = str(err)
            if (quiet := self.throttle.allow((b.building_id, "cannot_serve"))) is not None:
                log(self.logger, logging.ERROR, "cannot serve building", building=b.building_id,
                    reason=str(err), suppressed=quiet)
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
            if (quiet := self.throttle.allow((b.building_id, "policy_error"))) is not None:
                log(self.logger, logging.ERROR, "policy error", building=b.building_id,
                    error=f"{type(err).__name__}: {err}"[:200], seq=msg.seq, suppressed=quiet)
        targets = shield.decide_with(state, proposed)
        decision = shield.last_decision  # the Decision behind `targets`: records and mode
        after = shield.stats()
        n_int = after.get("interventions", 0) - before.get("interventions", 0)
        fell_back = after.get("fallback_steps", 0) > before.get("fallback_steps", 0)
        plain = after.get("plain_steps", 0) > before.get("plain_steps", 0)
        b.context.update(state)
        elapsed = time.perf_counter() - received
        cmd = P.CommandMsg(building_id=b.building_id, run_id=msg.run_id, seq=msg.seq,
                           targets=[int(t) for t in targets], mode=decision.mode,
                           model_id=b.model_id or self.source.model_id, shielded=self.source.shield,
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
        b.shield_plain_steps += plain
        b.last_decision_us = elapsed * 1e6
        if fell_back:
            self.metrics.shield_fallback.labels(b.building_id).inc()
        if plain:
            self.metrics.shield_plain.labels(b.building_id).inc()
        if decision.interventions and b.lease.holds:  # a standby's decisions are not applied
            for i in decision.interventions:
                self.metrics.interventions.labels(b.building_id, i.rule).inc()
                b.rules.add(i.rule)
            self._event(b, "interventions", msg.seq,
                        {"records": [i.to_dict() for i in decision.interventions[:32]]})
        standing = _standing(b)
        if standing is not None and b.lease.holds and any(i.rule == "promise" for i in decision.interventions):
            # Cars left or returned to service, or a fire recall began or ended: what is promised now.
            degraded = standing.suspended or standing.cars_in_service < standing.n_elevators
            log(self.logger, logging.WARNING if degraded else logging.INFO, "promise changed", building=b.building_id, promise=standing.summary(),
                seq=msg.seq)
            self._event(b, "promise", msg.seq, standing.to_dict())
        if self.deployment is not None:  # after the command is out: shadow, monitors, drift
            self.deployment.after_decide(b, msg, state, proposed, decision, cmd)
        if decision.mode != b.mode:
            why = next((i.reason for i in decision.interventions if i.rule == "mode"), "")
            log(self.logger, logging.WARNING, "mode change", building=b.building_id,
                mode=decision.mode, was=b.mode, reason=why, seq=msg.seq)
            self._event(b, "mode_change", msg.seq, {"mode": decision.mode, "was": b.mode,
                                                    "reason": why})
            b.mode = decision.mode
            self.metrics.mode.labels(b.building_id).set(decision.mode != "policy")

    def _reject(self, bid: str | None, b: Served | None, r: P.Rejected) -> None:
        """Count every rejection; log it and publish its event at most a few times a second per
        building and reason, saying how many were suppressed since (callbacks call this too:
        the event is left for a worker to publish)."""
        with self._lock:
            self.rejected[r.reason] += 1
            if b is not None:
                b.rejected[r.reason] += 1
                b.skipped += 1
        self.metrics.rejected.labels(r.reason).inc()
        quiet = self.throttle.allow((bid if b is not None else None, r.reason))
        if quiet is None:
            self.metrics.suppressed.labels("log").inc()
            if b is not None:
                self.metrics.suppressed.labels("event").inc()
            return
        log(self.logger, logging.WARNING, "state rejected", building=bid if b else None,
            reason=r.reason, detail=r.detail[:200], suppressed=quiet)
        if b is not None:
            if len(self._notes) < NOTES:
                self._notes.append((b, r.reason, r.detail[:200], quiet))
            else:
                self.metrics.suppressed.labels("event").inc()

    def _publish_notes(self) -> None:
        while self._notes:
            try:
                b, reason, detail, quiet = self._notes.popleft()
            except IndexError:
                return
            try:
                self._event(b, "rejected", 0, {"reason": reason, "detail": detail,
                                               "suppressed": quiet})
            except Exception:  # the building was forgotten meanwhile: its publisher is gone
                self.metrics.suppressed.labels("event").inc()

    def _event(self, b: Served, event: str, seq: int, detail: dict) -> None:
        b.events_pub.put(P.encode(P.EventMsg(building_id=b.building_id, source="controller",
                                             event=event, seq=seq, detail=detail)))

    # -- controller/status ------------------------------------------------------------------------
    def status(self, b: Served) -> dict:
        return {"schema_version": P.SCHEMA_VERSION, "building_id": b.building_id,
                "model_id": b.model_id or self.source.model_id, "policy": self.source.spec,
                "controller_id": self.id, "role": "holder" if b.lease.holds else "standby",
                "lease_holder": b.lease.holder, "epoch": b.lease.epoch,
                "lease_refusals": b.lease.refusals, "shield_resets": b.shield_resets,
                "verified": self.source.verified, "lost": b.lost,
                "shield": self.source.shield,
                "promise": None if b.promise is None else {
                    "max_wait_s": b.promise.max_wait_s, "service_interval_s": b.promise.service_interval_s,
                    "in_scope": b.promise.in_scope, "summary": b.promise.summary()},
                # The promise as it stands with the cars in service (shield/promise.py standing).
                "promise_now": None if (st := _standing(b)) is None else st.to_dict(),
                "mode": b.mode, "run_id": b.run_id,
                "last_seq": b.last_seq, "commands": b.commands, "interventions": b.interventions,
                "shield_fallback_steps": b.shield_fallback_steps,
                "shield_plain_steps": b.shield_plain_steps, "policy_errors": b.policy_errors,
                "refused": list(b.refused_configs.values()), "rejected": dict(b.rejected),
                "rejected_all_buildings": dict(self.rejected), "dropped": self.dropped,
                "superseded": self.superseded, "internal_errors": self.internal_errors,
                "context": b.context.pattern() if b.context else None,
                "last_decision_us": round(b.last_decision_us, 1),
                "deployment": self.deployment.status(b) if self.deployment is not None else None,
                "uptime_s": round(time.time() - self.started, 1)}

    def _answer(self, query: zenoh.Query) -> None:
        asked = zenoh.KeyExpr(str(query.key_expr))
        try:
            for bid, b in list(self.buildings.items()):
                k = P.key(bid, P.STATUS)
                if asked.intersects(zenoh.KeyExpr(k)):
                    query.reply(k, json.dumps(self.status(b)))
        finally:
            query.drop()


def _standing(b):
    """The shield's promise as it stands now, if the building is served with a shield."""
    return getattr(getattr(b.shield, "shield", None), "standing", None)


def _forget(metric, *labels) -> None:
    """Remove one label set of a metric (a forgotten building's), if it was ever set."""
    try:
        metric.remove(*labels)
    except KeyError:
        pass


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
