"""The simulated building as a zenoh peer: publish the state, wait for the command that answers it
until the deadline, apply it, step. One controller holds it at a time (the lease, lease.py); only
the holder's commands count. Every command passes the gateway's own shield (gateway.py), which
repairs what the shield would change. Its own safety net: a missing, late, stale, duplicate,
invalid or unauthorised command, or a vanished controller, and the building serves that step with
the shield's trusted fallback under its gateway shield, counts it and says so on `events`.
Control returns with the next good command.

Zenoh callbacks only hand payloads to a queue; this class's own thread does everything else.
"""

from __future__ import annotations

import json
import logging
import queue
import threading
import time
import uuid
from collections import Counter, deque
from dataclasses import asdict, dataclass, field

import numpy as np
import zenoh

from ..sim.building import Building
from ..sim.config import BuildingConfig
from ..sim.evaluate import drain_building
from ..sim.faults import FaultSchedule
from ..sim.metrics import STARVATION_S, VIOLATION_S, aggregate, episode_metrics, passenger_waits
from . import protocol as P
from . import qos
from .gateway import Gateway
from .lease import BuildingAuthority
from .telemetry import BuildingMetrics, Throttle, log

ROLLING_PASSENGERS = 200  # rolling wait figures cover the most recent passengers
GAUGE_EVERY = 10  # steps between updates of the rolling wait gauges
WAIT_BIN_S, WAIT_HIST_TOP = 10, 130  # the rolling wait histogram: 0-10 s, ..., 120-130 s, 130 s+
RECENT_SEQS = 256  # remembered applied / fallen-back seqs, to name a stray command's fault
INBOX_BYTES = 4 * 1024 * 1024  # commands waiting to be read, in bytes (each at most MAX_PAYLOAD_BYTES)


@dataclass
class BuildingOptions:
    building_id: str = "b1"
    traffic: list[str] = field(default_factory=lambda: ["morning_rush"])
    seeds: list[int] = field(default_factory=lambda: [0])
    steps: int | None = None  # per episode; default the config's episode_steps
    speed: float | None = 1.0  # times real time; None = lockstep, as fast as commands come
    deadline_s: float | None = None  # default: 0.5 s, or 80% of the step period when shorter
    wait_controller_s: float = 10.0  # the first state of a run waits this long for a controller
    progress_every: int = 50
    log: dict | None = None  # a replayed arrival log
    drain: bool = False  # follow each episode past its end until its passengers are delivered

    def deadline(self, step_s: float) -> float:
        if self.deadline_s is not None:
            return self.deadline_s
        if self.speed is None:
            return 0.5
        return min(0.5, 0.8 * step_s / self.speed)


class BuildingNode:
    def __init__(self, session: zenoh.Session, config: BuildingConfig, options: BuildingOptions,
                 metrics: BuildingMetrics | None = None, logger: logging.Logger | None = None,
                 progress=None, faults: FaultSchedule | None = None):
        self.config, self.opt = config, options
        self.faults = faults  # a fault scenario (sim/faults.py); the config's random rates apply too
        self.overridden_car_steps = 0  # commands for cars not in normal service, overridden
        self.id = P.check_building_id(options.building_id)
        self.metrics = metrics or BuildingMetrics()
        self.logger = logger or logging.getLogger("liftshield.building")
        self.progress = progress
        self.run_id = uuid.uuid4().hex[:12]
        self.seq = 0
        self.episode = 0
        self._config_dump = config.model_dump(mode="json")
        self._inbox: queue.Queue = queue.Queue(maxsize=4096)
        self._inbox_bytes = 0  # bytes of the commands queued (bounded by INBOX_BYTES)
        self._bytes_lock = threading.Lock()
        self.controller_alive = False
        self.controller_seen = False
        self._token_was = False  # the token state last logged
        # Counters: the one source for the summary, the events and the Prometheus mirror.
        self.rejected: Counter[str] = Counter()
        self.fallback: Counter[str] = Counter()
        self.applied = 0
        self.control_returns = 0  # times control came back to a controller after local control
        self.dropped = 0
        self.round_trips: deque[float] = deque(maxlen=100_000)  # bounded: a service runs for days
        self._applied_seqs: deque[int] = deque(maxlen=RECENT_SEQS)
        self._fallback_seqs: deque[int] = deque(maxlen=RECENT_SEQS)
        self._local = False  # serving itself right now (for mode-change events)
        self.last_model_id = ""
        self.last_shielded = True
        self.started_at = self.ended_at = 0.0  # wall clock of the first state and the last step
        self._throttle = Throttle()  # rejection log lines and events (every one is counted)
        self._state_pub = qos.control_publisher(session, P.key(self.id, P.STATE))
        self.subscribed = False  # someone subscribes to our state key (a controller, or an observer)
        self._matching = self._state_pub.declare_matching_listener(self._on_matching)
        self.subscribed = self._state_pub.matching_status.matching
        # A subscriber alone is no controller: observers (the dashboard) subscribe to states too.
        # Only a controller declares the status queryable of our key (at its start, whether it
        # serves us by name or by wildcard) or its liveliness token: see `controller_present`.
        self._status_querier = session.declare_querier(P.key(self.id, P.STATUS))
        self._status_matching = self._status_querier.declare_matching_listener(self._on_status)
        self.status_served = self._status_querier.matching_status.matching
        self._events_pub = qos.telemetry_publisher(session, P.key(self.id, P.EVENTS))
        self._metrics_pub = qos.telemetry_publisher(session, P.key(self.id, P.METRICS))
        self._cmd_sub = session.declare_subscriber(P.key(self.id, P.COMMAND), self._on_command)
        self._token_sub = session.liveliness().declare_subscriber(
            P.key(self.id, P.TOKEN), self._on_token, history=True)
        self.authority = BuildingAuthority(session, self.id, self.logger, self.metrics.registry,
                                           self._event, self._wake)
        self.gateway = Gateway(config, self.metrics.registry)
        promise = self.gateway.shield.promise  # what the gateway shield keeps for this shape
        log(self.logger, logging.INFO if promise.in_scope else logging.WARNING,
            "gateway shield promise", building=self.id, promise=promise.summary())

    # -- zenoh callbacks: no zenoh calls, no blocking ------------------------------------------
    def _on_command(self, sample: zenoh.Sample) -> None:
        size = len(sample.payload)
        if size > P.MAX_PAYLOAD_BYTES:  # refused before it is copied: the thread counts it
            item = size
        else:
            with self._bytes_lock:
                if self._inbox_bytes + size > INBOX_BYTES:
                    self.dropped += 1
                    self.metrics.dropped.inc()
                    return
                self._inbox_bytes += size
            item = sample.payload.to_bytes()
        try:
            self._inbox.put_nowait(item)
        except queue.Full:
            self.dropped += 1
            self.metrics.dropped.inc()
            if isinstance(item, bytes):
                with self._bytes_lock:
                    self._inbox_bytes -= size

    def _on_matching(self, status: zenoh.MatchingStatus) -> None:
        self.subscribed = status.matching
        try:
            self._inbox.put_nowait(None)
        except queue.Full:
            pass

    def _on_status(self, status: zenoh.MatchingStatus) -> None:
        self.status_served = status.matching
        self._wake()

    def controller_present(self) -> bool:
        """A controller can hear our states: a subscriber matches, and a controller's status
        queryable, its token or a lease holder is there (a dashboard subscribing alone must not
        make the first state wait for a command nobody will send)."""
        return self.subscribed and (self.status_served or self.controller_alive
                                    or self.authority.holder is not None)

    def _on_token(self, sample: zenoh.Sample) -> None:
        alive = sample.kind == zenoh.SampleKind.PUT
        self.controller_alive = alive
        self.controller_seen = self.controller_seen or alive
        self._wake()  # a waiting step acts on a lost token at once

    def _wake(self) -> None:
        try:
            self._inbox.put_nowait(None)
        except queue.Full:
            pass

    # -- the run --------------------------------------------------------------------------------
    def wait_for_controller(self) -> bool:
        """Block until a controller can hear our states (up to wait_controller_s)."""
        until = time.monotonic() + self.opt.wait_controller_s
        while not self.controller_present():
            if time.monotonic() >= until:
                return False
            time.sleep(0.01)
        return True

    def run(self) -> list[dict]:
        """Every traffic pattern on every seed; one record per pattern, shaped like `eval`'s."""
        found = self.wait_for_controller()
        log(self.logger, logging.INFO if found else logging.WARNING,
            "controller found" if found else "no controller yet: serving with local control",
            building=self.id, run_id=self.run_id)
        records = []
        self.started_at = time.time()
        for pattern in self.opt.traffic:
            episodes, extra = [], Counter()
            for seed in self.opt.seeds:
                m, info = self.run_episode(pattern, seed)
                episodes.append(m)
                extra.update(info)
            agg = aggregate(episodes)
            self.ended_at = time.time()
            served = extra["commands_applied"] > 0  # else the building ran on its own
            records.append({"policy": f"zenoh:{self.last_model_id}" if served else "local:gateway",
                            "traffic": pattern,
                            "shield": "on",  # the gateway's, whatever the controller ran
                            "controller_shield": "on" if served and self.last_shielded else "off",
                            "seed": self.opt.seeds[0], **agg,
                            "local_fallback_steps": extra["local_fallback_steps"],
                            "commands_applied": extra["commands_applied"],
                            "conserved": extra["conserved"] == len(self.opt.seeds),
                            "uncensored": self.opt.drain})
        return records

    def run_episode(self, pattern: str, seed: int):
        c, opt = self.config, self.opt
        building = Building(c, pattern, opt.log, self.faults)
        state = building.reset(seed)
        self._mode_events(building)
        self.gateway.reset()
        steps = opt.steps or c.episode_steps
        deadline = opt.deadline(c.step_s)
        period = None if opt.speed is None else c.step_s / opt.speed
        tally: Counter[str] = Counter()

        def serve(state) -> list[int]:
            """One step's targets: the holder's command through the gateway, or its fallback."""
            self.seq += 1
            first = self.seq == 1
            wait = max(deadline, opt.wait_controller_s) if first else deadline
            sent = time.perf_counter()
            self._state_pub.put(self._state_payload(state, seed))
            cmd, why = self._await(self.seq, sent + wait)
            if cmd is not None:
                self.round_trips.append(time.perf_counter() - sent)
                self.metrics.round_trip.observe(self.round_trips[-1])
                tally.update(interventions=cmd.interventions, shield_fallback=cmd.shield_fallback,
                             applied=1)
                targets = self._through_gateway(state, cmd)
                self._on_applied(cmd)
                return targets
            decision = self.gateway.local(state)
            self._gateway_mode(decision, state.step)
            tally["local"] += 1
            self._on_fallback(why, state.step)
            return decision.targets

        next_at = time.monotonic()
        for _ in range(steps):
            building.step(serve(state))
            self._mode_events(building)
            state = building.state()
            if building.t % opt.progress_every == 0 or building.t == steps:
                self._report(building, pattern, seed, steps, final=False)
            elif building.t % GAUGE_EVERY == 0:  # observers (the dashboard) see it every 10 steps
                self._report(building, pattern, seed, steps, final=False, progress=False)
            if period is not None:
                next_at += period
                now = time.monotonic()
                if next_at < now:  # a step ran long (a waited-out deadline): no rush to catch up
                    next_at = now
                else:  # meanwhile, answer lease claims (a takeover must not wait for a step)
                    self.authority.wait(next_at, self.run_id, self.seq)
        # The drain (--drain): no new arrivals, the same service (in lockstep) until the episode's
        # passengers are delivered, so the waits that judge the promise are uncensored.
        drained = drain_building(building, serve) if opt.drain else 0
        interventions, shield_fallback = tally["interventions"], tally["shield_fallback"]
        applied, local = tally["applied"], tally["local"]
        m = episode_metrics(building, interventions, shield_fallback, drain_steps=drained)
        counts = building.counts()
        conserved = counts["spawned"] == (counts["waiting"] + counts["riding"] + counts["delivered"]
                                          + counts["evacuated"] + counts["refused"])
        self._report(building, pattern, seed, steps, final=True, metrics=m,
                     extra={"local_fallback_steps": local, "commands_applied": applied,
                            "conserved": conserved, **counts})
        self.episode += 1
        return m, {"local_fallback_steps": local, "commands_applied": applied,
                   "conserved": int(conserved)}

    # -- one step's command ---------------------------------------------------------------------
    def _state_payload(self, state, seed: int) -> bytes:
        # Built as a plain dict for speed; tests check it validates as a StateMsg.
        return json.dumps({
            "schema_version": P.SCHEMA_VERSION, "kind": "state", "building_id": self.id,
            "run_id": self.run_id, "seq": self.seq, "episode": self.episode, "seed": seed,
            "deadline_ms": self.opt.deadline(self.config.step_s) * 1000, "config": self._config_dump,
            "state": P.state_to_payload(state)}).encode()

    def _await(self, seq: int, until: float):
        """The command answering `seq`, or (None, why) at the deadline or when the token is gone."""
        bad = None
        while True:
            self._note_liveliness()
            self.authority.tick(self.run_id, seq)
            # Nobody to answer: no subscriber, or a controller whose token vanished (killed, hung
            # past the lease), or (after the first state) no lease holder and no controller's
            # token at all. Serve locally now rather than wait out the deadline every step.
            nobody = self.authority.holder is None and not self.controller_alive and seq > 1
            if (not self.controller_present() or (self.controller_seen and not self.controller_alive)
                    or nobody):
                try:  # what did come is still judged and counted, never left unread
                    raw = self._inbox.get_nowait()
                except queue.Empty:
                    return None, "no_controller"
            else:
                remaining = until - time.perf_counter()
                if remaining <= 0:
                    return None, bad or "timeout"
                try:
                    raw = self._inbox.get(timeout=remaining)
                except queue.Empty:
                    continue
            if raw is None:  # liveliness changed
                continue
            if isinstance(raw, int):  # an oversized command, refused unread by the callback
                self._reject("oversized", f"{raw} bytes, limit {P.MAX_PAYLOAD_BYTES}", seq)
                bad = "invalid"
                continue
            with self._bytes_lock:
                self._inbox_bytes -= len(raw)
            try:
                cmd = P.decode_command(raw, self.id, self.config)
            except P.Rejected as r:
                self._reject(r.reason, r.detail, seq)
                bad = "invalid"
                continue
            refused = self.authority.check(cmd) if cmd.run_id == self.run_id else None
            if cmd.run_id != self.run_id:
                self._reject("unknown_run", f"run {cmd.run_id[:16]!r}, ours is {self.run_id}", seq)
            elif refused:
                self._reject(*refused, seq)
                self.authority.tell()
            elif cmd.seq == seq:
                self.authority.renew()
                return cmd, None
            elif cmd.seq > seq:
                self._reject("future", f"seq {cmd.seq} answers no state yet (at {seq})", seq)
            elif cmd.seq in self._applied_seqs:
                self._reject("duplicate", f"seq {cmd.seq} was already applied", seq)
            elif cmd.seq in self._fallback_seqs:
                self._reject("late", f"seq {cmd.seq} came after its deadline", seq)
            else:
                self._reject("stale", f"seq {cmd.seq} is older than {seq}", seq)

    def _note_liveliness(self) -> None:
        """Log the controller's token coming and going (seen by this thread, not the callback)."""
        alive = self.controller_alive
        if alive != self._token_was:
            self._token_was = alive
            log(self.logger, logging.INFO if alive else logging.WARNING,
                "controller token back" if alive else "controller token lost", building=self.id,
                seq=self.seq)
            self._event("controller_token", self.seq, {"alive": alive})

    def _reject(self, reason: str, detail: str, seq: int) -> None:
        self.rejected[reason] += 1
        self.metrics.rejected.labels(reason).inc()
        quiet = self._throttle.allow(reason)
        if quiet is None:
            self.metrics.suppressed.inc()
            return
        log(self.logger, logging.WARNING, "command rejected", building=self.id, reason=reason,
            detail=detail[:200], seq=seq, suppressed=quiet)
        self._event("rejected", seq, {"reason": reason, "detail": detail[:200], "suppressed": quiet})

    def _through_gateway(self, state, cmd: P.CommandMsg) -> list[int]:
        """The command's targets after the gateway shield: repaired where it would change them."""
        decision = self.gateway.command(state, cmd.targets)
        changed = [r for r in decision.interventions if r.car >= 0]
        if changed:
            self._event("gateway_repair", cmd.seq, {
                "controller_id": cmd.controller_id, "proposed": list(cmd.targets),
                "applied": list(decision.targets),
                "records": [r.to_dict() for r in changed[:32]]})
        self._gateway_mode(decision, state.step)
        return decision.targets  # a sim.targets.Command: the express cars go with the targets

    def _gateway_mode(self, decision, step: int) -> None:
        g = self.gateway
        if g.mode_changed():
            why = next((i.reason for i in decision.interventions if i.rule == "mode"), "")
            log(self.logger, logging.WARNING, "gateway shield mode change", building=self.id,
                mode=g.shield.mode, was=g.mode, seq=self.seq, step=step)
            self._event("gateway_mode_change", self.seq, {"mode": g.shield.mode, "was": g.mode,
                                                          "reason": why})
            g.mode = g.shield.mode

    def _on_applied(self, cmd: P.CommandMsg) -> None:
        self.applied += 1
        self._applied_seqs.append(cmd.seq)
        self.metrics.commands.inc()
        self.metrics.interventions.inc(cmd.interventions)
        self.last_shielded = cmd.shielded
        if cmd.model_id != self.last_model_id:
            self.metrics.model.clear()
            self.metrics.model.labels(cmd.model_id).set(1)
            self.last_model_id = cmd.model_id
        if self._local:
            self._local = False
            self.control_returns += 1
            self.metrics.mode.set(0)
            log(self.logger, logging.INFO, "control returned to the controller", building=self.id,
                seq=cmd.seq)
            self._event("control_returned", cmd.seq, {"model_id": cmd.model_id})

    def _on_fallback(self, why: str, step: int) -> None:
        self.fallback[why] += 1
        self._fallback_seqs.append(self.seq)
        self.metrics.fallback.labels(why).inc()
        if not self._local:
            self._local = True
            self.metrics.mode.set(1)
            log(self.logger, logging.WARNING, "local control (gateway shield)", building=self.id,
                reason=why, seq=self.seq, step=step)
        self._event("fallback", self.seq, {"reason": why, "step": step})

    def _mode_events(self, building: Building) -> None:
        """A car's mode change is an event (`car_mode`), and so is a fire recall's start and end;
        the step's overridden commands (cars not in normal service) are counted."""
        if building.overridden:
            self.overridden_car_steps += len(building.overridden)
        for car, was, mode in building.mode_changes:
            log(self.logger, logging.WARNING if mode != "normal" else logging.INFO, "car mode change",
                building=self.id, car=car, mode=mode, was=was, step=building.t)
            self._event("car_mode", self.seq, {"car": car, "mode": mode, "was": was, "step": building.t,
                                               "commands_overridden": mode != "normal"})
        recall = building.recall_floor >= 0
        if recall != getattr(self, "_recall", False):
            self._recall = recall
            self._event("fire_recall", self.seq, {"active": recall, "floor": building.recall_floor,
                                                  "step": building.t})

    def _event(self, event: str, seq: int, detail: dict) -> None:
        self._events_pub.put(P.encode(P.EventMsg(building_id=self.id, source="building",
                                                 event=event, seq=seq, detail=detail)))

    # -- figures ----------------------------------------------------------------------------------
    def _report(self, building: Building, pattern: str, seed: int, steps: int, final: bool,
                metrics=None, extra: dict | None = None, progress: bool = True) -> None:
        figures = self._figures(building)
        if final:
            figures = {"episode": asdict(metrics), **(extra or {})}
        msg = P.MetricsMsg(building_id=self.id, traffic=pattern, episode=self.episode, seed=seed,
                           step=building.t, final=final, figures=figures)
        self._metrics_pub.put(P.encode(msg))
        if self.progress and progress:
            self.progress(msg, steps)

    def _figures(self, building: Building) -> dict:
        """Rolling figures, mirrored into the Prometheus gauges."""
        waits = passenger_waits(building)
        recent = waits[-ROLLING_PASSENGERS:]
        figures = {
            "avg_wait_s": float(recent.mean()) if recent.size else 0.0,
            "p95_wait_s": float(np.percentile(recent, 95)) if recent.size else 0.0,
            "max_wait_s": float(recent.max()) if recent.size else 0.0,
            "starvation": int((waits > STARVATION_S).sum()),
            "violations": int((waits > VIOLATION_S).sum()),
            "served": sum(1 for p in building.passengers if p.alight >= 0),
            "spawned": len(building.passengers),
            "waiting": int(sum(building.state().waiting)),
            "utilisation": building.utilisation(),
            # The recent passengers' waits in 10 s bins (the last bin: WAIT_HIST_TOP s and over).
            "wait_hist": wait_histogram(recent),
            "commands_applied": self.applied, "local_fallback_steps": sum(self.fallback.values()),
            "car_modes": [car.mode for car in building.cars], "recall_floor": building.recall_floor,
            "overridden_car_steps": self.overridden_car_steps,
            **self.gateway.figures(), "lease_holder": self.authority.holder or "",
            "lease_epoch": self.authority.epoch,
        }
        for stat in ("avg", "p95", "max"):
            self.metrics.wait.labels(stat).set(figures[f"{stat}_wait_s"])
        self.metrics.starvation.set(figures["starvation"])
        self.metrics.violations.set(figures["violations"])
        return figures

    def summary(self) -> dict:
        rt = np.array(self.round_trips) * 1e3
        return {"building_id": self.id, "run_id": self.run_id, "states": self.seq,
                "commands_applied": self.applied, "local_fallback": dict(self.fallback),
                "control_returns": self.control_returns,
                "rejected": dict(self.rejected), "dropped": self.dropped,
                "gateway": self.gateway.figures(), "lease": self.authority.summary(),
                "started_at": self.started_at, "ended_at": self.ended_at,
                "round_trip_ms": {"p50": float(np.percentile(rt, 50)) if rt.size else None,
                                  "p99": float(np.percentile(rt, 99)) if rt.size else None}}


def wait_histogram(waits: np.ndarray) -> list[int]:
    """Counts of `waits` in WAIT_BIN_S bins from 0 to WAIT_HIST_TOP, the last bin open-ended."""
    n = WAIT_HIST_TOP // WAIT_BIN_S
    bins = np.minimum((np.asarray(waits) // WAIT_BIN_S).astype(int), n)
    return [int(c) for c in np.bincount(bins, minlength=n + 1)]
