"""The live side of the dashboard: every building's state, events and metrics over zenoh, read-only.

It declares subscribers, a liveliness subscriber and status queries, nothing else: no publisher,
no put, no token, no queryable (tests/test_dashboard.py holds it to that), so nothing on the page
can reach a car; on a secured site its identity's ACL says the same (deploy/site.py).

Zenoh callbacks only check a payload's size and hand it to the bounded `Intake` (the newest
state per building wins; events, metrics and lease messages queue up to a byte budget, and what
does not fit is dropped and counted). One thread decodes them with the protocol's own parsers
(controller/protocol.py) and updates the `BuildingLive` records; the web side reads frames of
them. Unknown fields in a detail dict are ignored, unknown events are listed by name, and
optional fields of the car (a per-car mode, say) pass through to the page as they come.
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass, field

import zenoh

from ..controller import protocol as P
from ..errors import USER_ERRORS
from ..sim.config import make_config

MAX_BUILDINGS = 64  # buildings shown; more are refused and counted (`too_many_buildings`)
IDLE_S = 600.0  # a building silent this long is forgotten
SILENT_S = 10.0  # a building whose last state is older than this shows as silent
INTAKE_BYTES = 8 * 1024 * 1024  # events, metrics and lease messages waiting to be decoded
KEPT = 40  # interventions and events kept per building
HISTORY = 240  # rolling-metric points kept per building (p95 over time)
STATUS_EVERY_S = 2.0  # how often the controllers' status is asked
LOOP_S = 0.1  # the decoder's pace: at most one state a building per loop (the newest wins)


class Intake:
    """Bounded hand-off from zenoh callbacks (no blocking, no zenoh calls) to the decoder."""

    def __init__(self, max_bytes: int = INTAKE_BYTES, max_buildings: int = MAX_BUILDINGS):
        self.max_bytes, self.max_buildings = max_bytes, max_buildings
        self._states: dict[str, bytes] = {}  # building -> its newest state, not yet decoded
        self._queue: deque = deque()  # (kind, building, payload)
        self._bytes = 0
        self._cond = threading.Condition()
        self.dropped: Counter[str] = Counter()  # what did not fit, by kind
        self.superseded = 0  # states replaced by a newer one before they were decoded

    @property
    def bytes(self) -> int:
        return self._bytes

    def offer_state(self, bid: str, raw: bytes) -> None:
        with self._cond:
            old = self._states.get(bid)
            if old is None and len(self._states) >= 2 * self.max_buildings:
                self.dropped["state"] += 1
                return
            if old is not None:
                self.superseded += 1
                self._bytes -= len(old)
            self._states[bid] = raw
            self._bytes += len(raw)
            self._cond.notify()

    def offer(self, kind: str, bid: str, raw) -> None:
        size = len(raw) if isinstance(raw, bytes) else 0
        with self._cond:
            if self._bytes + size > self.max_bytes or len(self._queue) >= 65536:
                self.dropped[kind] += 1
                return
            self._queue.append((kind, bid, raw))
            self._bytes += size
            self._cond.notify()

    def take(self, timeout: float) -> list:
        with self._cond:
            if not self._states and not self._queue:
                self._cond.wait(timeout)
            items = list(self._queue) + [("state", b, raw) for b, raw in self._states.items()]
            self._queue.clear()
            self._states.clear()
            self._bytes = 0
            return items


@dataclass
class BuildingLive:
    """One building as the dashboard last heard of it."""

    building_id: str
    run_id: str = ""
    seq: int = 0
    episode: int = 0
    seed: int = 0
    config: dict = field(default_factory=dict)  # the BuildingConfig the building sent
    config_key: str = ""
    checked: object = None  # that config, validated (BuildingConfig)
    state: dict | None = None  # the last valid snapshot, field for field
    state_at: float = 0.0  # wall time it was decoded
    seen_at: float = 0.0  # monotonic time of any valid message
    traffic: str = ""
    figures: dict = field(default_factory=dict)  # the last rolling figures the building published
    metrics_step: int = -1
    metrics_episode: int = -1
    last_episode: dict | None = None  # the figures of the last finished episode
    history: deque = field(default_factory=lambda: deque(maxlen=HISTORY))
    interventions: deque = field(default_factory=lambda: deque(maxlen=KEPT))
    events: deque = field(default_factory=lambda: deque(maxlen=KEPT))
    intervention_count: int = 0  # records seen on `events` since the dashboard started
    controller_mode: str = ""  # the controller's shield: policy / fallback
    gateway_mode: str = "policy"
    local: bool = False  # the building serves itself (no usable controller)
    local_reason: str = ""
    controller_alive: bool | None = None  # its liveliness token (None: not heard of)
    lease_holder: str = ""
    lease_epoch: int = 0
    status: dict | None = None  # the controller's status reply (StatusView)
    status_at: float = 0.0
    rejected: Counter = field(default_factory=Counter)
    version: int = 0
    last_decode: float = 0.0

    def mode(self, now: float) -> str:
        """What the page's banner says: local control, fallback, policy, silent or waiting."""
        if self.state is None:
            return "waiting"
        if now - self.seen_at > SILENT_S:
            return "silent"
        if self.local:
            return "local control"
        if "fallback" in (self.controller_mode, self.gateway_mode, self.figures.get("gateway_mode")):
            return "fallback"
        return "policy"

    def health(self, now: float) -> str:
        if self.controller_alive is False or (self.controller_alive is None and self.local):
            return "no controller"
        if self.status is None or now - self.status_at > 3 * STATUS_EVERY_S + 1:
            return "no status" if self.controller_alive else "unknown"
        if self.status.get("policy_errors"):
            return "policy errors"
        return "ok"


def _num(v, lo: float = 0.0, hi: float = 1e12):
    """A finite number within bounds, else None (figures are free-form dicts on the wire)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v if lo <= v <= hi else None


def _text(v, n: int = 200) -> str:
    return v[:n] if isinstance(v, str) else ""


FIGURES = ("avg_wait_s", "p95_wait_s", "max_wait_s", "starvation", "violations", "served",
           "spawned", "waiting", "commands_applied", "local_fallback_steps", "utilisation",
           "gateway_commands", "gateway_repaired_commands", "gateway_repairs",
           "gateway_local_steps", "lease_epoch")
EPISODE = ("avg_wait_s", "p50_wait_s", "p95_wait_s", "max_wait_s", "time_to_destination_s",
           "served", "spawned", "energy_floors", "utilisation", "starvation", "violations",
           "interventions", "fallback_steps", "drain_steps", "censored", "undelivered")


def clean_figures(f: dict, names=FIGURES) -> dict:
    out = {k: v for k in names if (v := _num(f.get(k))) is not None}
    for k in ("gateway_mode", "lease_holder"):
        if isinstance(f.get(k), str):
            out[k] = f[k][:64]
    hist = f.get("wait_hist")
    if isinstance(hist, list) and len(hist) <= 64 and all(_num(c) is not None for c in hist):
        out["wait_hist"] = hist
    return out


def clean_record(r, source: str, seq: int) -> dict | None:
    """A shield intervention record (shield/records.py) as the page shows it."""
    if not isinstance(r, dict):
        return None
    car = r.get("car")
    if isinstance(car, bool) or not isinstance(car, int) or not -1 <= car < 64:
        return None
    proposed = r.get("proposed")
    return {"car": car, "rule": _text(r.get("rule"), 32), "reason": _text(r.get("reason")),
            "applied": r.get("applied") if _num(r.get("applied"), -1, 1000) is not None else None,
            "proposed": proposed if _num(proposed, -1e9, 1e9) is not None else _text(str(proposed), 40),
            "time_s": _num(r.get("time_s")), "source": source, "seq": seq}


class Live:
    """The site as heard over one zenoh session (subscribers and status queries only)."""

    def __init__(self, session, metrics=None, max_buildings: int = MAX_BUILDINGS,
                 idle_s: float = IDLE_S, status_every_s: float = STATUS_EVERY_S):
        self.session, self.m = session, metrics
        self.max_buildings, self.idle_s, self.status_every_s = max_buildings, idle_s, status_every_s
        self.buildings: dict[str, BuildingLive] = {}
        self.lock = threading.Lock()
        self.intake = Intake(max_buildings=max_buildings)
        self.rejected: Counter[str] = Counter()  # by "kind:reason"
        self.version = 0
        self._stop = threading.Event()
        any_ = "*"
        self._subs = [
            session.declare_subscriber(P.key(any_, P.STATE), self._on(P.STATE)),
            session.declare_subscriber(P.key(any_, P.EVENTS), self._on(P.EVENTS)),
            session.declare_subscriber(P.key(any_, P.METRICS), self._on(P.METRICS)),
            session.declare_subscriber(P.key(any_, P.LEASE), self._on(P.LEASE)),
            session.liveliness().declare_subscriber(P.key(any_, P.TOKEN), self._on_token,
                                                    history=True),
        ]
        self._threads = [threading.Thread(target=self._decode_loop, name="dashboard-live", daemon=True),
                         threading.Thread(target=self._status_loop, name="dashboard-status", daemon=True)]
        for t in self._threads:
            t.start()

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(5)
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:  # the session may be closing
                pass

    # -- zenoh callbacks: size first, then hand over ------------------------------------------
    def _on(self, kind: str):
        limit = P.LEASE_MAX_BYTES if kind == P.LEASE else P.MAX_PAYLOAD_BYTES

        def callback(sample) -> None:
            bid = P.building_of(str(sample.key_expr))
            size = len(sample.payload)
            if bid is None or not P.BUILDING_ID.match(bid) or size > limit:
                self.intake.offer("refused", bid or "", size)  # counted by the decoder
                return
            raw = sample.payload.to_bytes()
            if kind == P.STATE:
                self.intake.offer_state(bid, raw)
            else:
                self.intake.offer(kind, bid, raw)
        return callback

    def _on_token(self, sample) -> None:
        bid = P.building_of(str(sample.key_expr))
        if bid is not None and P.BUILDING_ID.match(bid):
            self.intake.offer("token", bid, sample.kind == zenoh.SampleKind.PUT)

    # -- the decoder thread ---------------------------------------------------------------------
    def _decode_loop(self) -> None:
        next_sweep = 0.0
        while not self._stop.is_set():
            items = self.intake.take(0.2)
            for kind, bid, raw in items:
                try:
                    self.handle(kind, bid, raw)
                except P.Rejected as r:
                    self._reject(kind, bid, r.reason)
            if time.monotonic() >= next_sweep:
                next_sweep = time.monotonic() + 5.0
                self._sweep()
            # A flood of valid states costs at most 1 / LOOP_S decodes a building a second.
            self._stop.wait(LOOP_S)

    def _reject(self, kind: str, bid: str, reason: str) -> None:
        with self.lock:
            self.rejected[f"{kind}:{reason}"] += 1
            b = self.buildings.get(bid)
            if b is not None:
                b.rejected[reason] += 1
        if self.m is not None:
            self.m.rejected.labels(kind, reason).inc()

    def _building(self, bid: str) -> BuildingLive:
        b = self.buildings.get(bid)
        if b is None:
            if len(self.buildings) >= self.max_buildings:
                raise P.Rejected("too_many_buildings", f"already showing {self.max_buildings}")
            b = self.buildings[bid] = BuildingLive(bid, seen_at=time.monotonic())
        return b

    def handle(self, kind: str, bid: str, raw) -> None:
        """One message from zenoh, checked by the protocol's parsers before anything is kept."""
        if kind == "refused":
            raise P.Rejected("oversized" if bid else "building_id", f"{raw} bytes")
        if kind == "token":
            with self.lock:
                b = self.buildings.get(bid)
                if b is None and raw and len(self.buildings) < self.max_buildings:
                    b = self.buildings[bid] = BuildingLive(bid, seen_at=time.monotonic())
                if b is not None:
                    b.controller_alive = bool(raw)
                    self._changed(b)
            return
        if kind == P.STATE:
            return self._state(bid, raw)
        if kind == P.EVENTS:
            msg = P.decode_event(raw, bid)
        elif kind == P.METRICS:
            msg = P.decode_metrics(raw, bid)
        elif kind == P.LEASE:
            msg = P.decode_lease(raw, bid)
        else:
            return
        with self.lock:
            b = self._building(bid)
            if kind == P.EVENTS:
                self._event(b, msg)
            elif kind == P.METRICS:
                self._metrics(b, msg)
            else:
                b.lease_holder, b.lease_epoch = msg.controller_id, msg.epoch
            b.seen_at = time.monotonic()
            self._changed(b)

    def _state(self, bid: str, raw: bytes) -> None:
        msg = P.decode_state(raw, bid)
        with self.lock:
            b = self._building(bid)
            if msg.run_id == b.run_id and msg.seq <= b.seq:
                raise P.Rejected("stale", f"seq {msg.seq}, last was {b.seq}")
            key = json.dumps(msg.config, sort_keys=True)
            checked = b.checked if key == b.config_key else None
        if checked is None:
            try:
                checked = make_config(msg.config)
            except USER_ERRORS as err:
                raise P.Rejected("invalid", f"config: {err}") from None
        P.check_state(msg, checked)  # shape and ranges against the config it carries
        with self.lock:
            b.config_key, b.checked = key, checked
            b.config = {"n_floors": checked.n_floors, "n_elevators": checked.n_elevators,
                        "capacity": checked.capacity, "step_s": checked.step_s}
            b.run_id, b.seq, b.episode, b.seed = msg.run_id, msg.seq, msg.episode, msg.seed
            b.state = msg.state.model_dump(mode="json", exclude={"schema_version"})
            b.state_at, b.seen_at = time.time(), time.monotonic()
            self._changed(b)

    def _event(self, b: BuildingLive, msg: P.EventMsg) -> None:
        d, ev = msg.detail, msg.event
        if ev in ("interventions", "gateway_repair"):
            source = "controller shield" if ev == "interventions" else "gateway shield"
            records = d.get("records") if isinstance(d.get("records"), list) else []
            for r in records[:32]:
                rec = clean_record(r, source, msg.seq)
                if rec is not None:
                    rec["at"] = time.time()
                    b.interventions.appendleft(rec)
                    b.intervention_count += rec["car"] >= 0
        elif ev == "mode_change" and _text(d.get("mode"), 32):
            b.controller_mode = _text(d.get("mode"), 32)
        elif ev == "gateway_mode_change" and _text(d.get("mode"), 32):
            b.gateway_mode = _text(d.get("mode"), 32)
        elif ev == "fallback":
            b.local, b.local_reason = True, _text(d.get("reason"), 32)
        elif ev == "control_returned":
            b.local = False
        elif ev == "controller_token" and isinstance(d.get("alive"), bool):
            b.controller_alive = d["alive"]
        if ev not in ("interventions", "fallback") or not b.events or b.events[0]["event"] != ev:
            summary = {k: v for k, v in d.items() if k != "records"}
            b.events.appendleft({"event": ev, "source": msg.source, "seq": msg.seq, "at": time.time(),
                                 "detail": json.dumps(summary, default=str)[:200]})

    def _metrics(self, b: BuildingLive, msg: P.MetricsMsg) -> None:
        b.traffic = msg.traffic
        if msg.final:
            episode = msg.figures.get("episode")
            b.last_episode = clean_figures(episode, EPISODE) if isinstance(episode, dict) else None
            return
        before, b.figures = b.figures, clean_figures(msg.figures)
        # Events may drop (telemetry is DROP): the counters say who served the last 10 steps.
        moved = [b.figures.get(k, 0) - before.get(k, 0)
                 for k in ("commands_applied", "local_fallback_steps")]
        if before and moved[0] > 0 and moved[1] == 0:
            b.local = False
        elif before and moved[1] > 0 and moved[0] == 0:
            b.local = True
        b.metrics_step, b.metrics_episode = msg.step, msg.episode
        b.history.append({"episode": msg.episode, "step": msg.step,
                          "p95": b.figures.get("p95_wait_s"), "max": b.figures.get("max_wait_s"),
                          "avg": b.figures.get("avg_wait_s")})

    def _changed(self, b: BuildingLive) -> None:
        b.version += 1
        self.version += 1

    def _sweep(self) -> None:
        now = time.monotonic()
        with self.lock:
            for bid in [k for k, b in self.buildings.items() if now - b.seen_at > self.idle_s]:
                del self.buildings[bid]
                self.version += 1

    # -- status: asked every few seconds (a query, never a publication) -------------------------
    def _status_loop(self) -> None:
        while not self._stop.wait(self.status_every_s):
            try:
                replies = self.session.get(P.key("*", P.STATUS), timeout=1.0)
                for reply in replies:
                    if reply.ok is None:
                        continue
                    bid = P.building_of(str(reply.ok.key_expr))
                    try:
                        if bid is None or not P.BUILDING_ID.match(bid):
                            raise P.Rejected("building_id", "status key names no building")
                        view = P.decode_status(reply.ok.payload.to_bytes(), bid)
                    except P.Rejected as r:
                        self._reject("status", bid or "", r.reason)
                        continue
                    with self.lock:
                        b = self.buildings.get(bid)
                        if b is not None:  # a status alone never adds a building
                            b.status, b.status_at = view.model_dump(), time.monotonic()
                            if view.mode:
                                b.controller_mode = view.mode
                            self._changed(b)
            except Exception:  # the session is closing, or a query failed: ask again later
                if self._stop.is_set():
                    return

    # -- frames for the page --------------------------------------------------------------------
    def summary(self, b: BuildingLive, now: float) -> dict:
        f, s = b.figures, b.status or {}
        return {"building_id": b.building_id, "mode": b.mode(now), "health": b.health(now),
                "local_reason": b.local_reason if b.local else "",
                "controller_alive": b.controller_alive, "model_id": s.get("model_id", ""),
                "policy": s.get("policy", ""), "shield": s.get("shield"),
                "controller_id": s.get("controller_id", ""), "role": s.get("role", ""),
                "lease_holder": b.lease_holder, "lease_epoch": b.lease_epoch,
                "traffic": b.traffic, "episode": b.episode, "seq": b.seq,
                "step": (b.state or {}).get("step"), "config": b.config,
                "metrics_step": b.metrics_step, "metrics_episode": b.metrics_episode,
                "figures": f, "interventions": s.get("interventions", b.intervention_count),
                "intervention_records": b.intervention_count,
                "gateway_repairs": f.get("gateway_repairs", 0),
                "violations": f.get("violations", 0), "last_episode": b.last_episode,
                "age_s": round(now - b.seen_at, 1) if b.seen_at else None,
                "rejected": sum(b.rejected.values())}

    def site_frame(self) -> dict:
        now = time.monotonic()
        with self.lock:
            rows = [self.summary(b, now) for b in sorted(self.buildings.values(),
                                                         key=lambda b: b.building_id)]
            return {"kind": "site", "buildings": rows, "rejected": dict(self.rejected),
                    "dropped": dict(self.intake.dropped)}

    def building_frame(self, bid: str) -> dict:
        now = time.monotonic()
        with self.lock:
            b = self.buildings.get(bid)
            if b is None:
                return {"kind": "building", "building_id": bid, "missing": True}
            return {"kind": "building", **self.summary(b, now), "state": b.state,
                    "status": b.status, "history": list(b.history),
                    "intervention_log": list(b.interventions), "events": list(b.events),
                    "rejected_by_reason": dict(b.rejected)}

    def building_version(self, bid: str) -> int:
        b = self.buildings.get(bid)
        return -1 if b is None else b.version
