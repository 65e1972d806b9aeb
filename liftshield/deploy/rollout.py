"""Deploying models to live buildings: shadow, canary, hot swap, automatic rollback and drift
(docs/deployment.md). Attached to a ControllerNode (`attach`), which calls three hooks:

- `source_for(b, config)` which PolicySource drives building b (its champion from the registry
                     at first sight, if it verifies and fits the building, else the
                     controller's --policy);
- `before_decide(..)` at each step boundary, before the policy runs: installs a staged swap
                     (an operator's request, verified on the deploy thread), so the state
                     decided next is the first the new model answers — no step goes unanswered;
- `after_decide(..)`  once the command is published: the shadow's comparison, the red-flag
                     monitors (a flag rolls the building back at once: the next state is decided
                     by the previous model, then ETD), drift, the arrival log.

Requests arrive on `liftshield/{id}/deploy/request` (a zenoh callback only checks their size and
queues them, bounded) and are served by one deploy thread: resolve the version in the registry,
verify the file's sha256, its shape against the building's live config, and its gate evidence
(a pass, or the request's explicit override and reason), load it, stage it, and answer on
`deploy/result` once the swap is applied. Every change is an event and a line in the registry's
append-only audit log (what, when, why, which evidence), written by the deploy thread so a
decision never waits on the disk.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import OrderedDict, deque
from dataclasses import dataclass, field
from pathlib import Path

from prometheus_client import Counter as PromCounter, Gauge

from ..controller import protocol as P
from ..controller import qos
from ..controller.policy_source import PolicySource
from ..controller.telemetry import log
from ..errors import USER_ERRORS, UsageError
from ..sim.config import BuildingConfig, make_config
from ..sim.context import ContextEstimator
from .arrivals import ArrivalRecorder
from .monitors import Drift, RedFlags, RedFlagSettings, training_distribution
from .registry import GATED, Registry, check_alias, parse_version
from .shadow import Shadow

QUEUE = 64  # deploy requests waiting for the deploy thread; more are dropped, counted
REMEMBERED = 256  # answered request ids (a retried put gets the same answer, applied once)
APPLY_TIMEOUT_S = 10.0  # how long a result waits for the building's next state
SHADOW_EVERY = 10  # steps between shadow messages


@dataclass
class Slot:
    """A model that can drive a building: what it is and what it is judged against."""
    label: str  # "v3", "etd", or the --policy spec
    version: int | None
    source: PolicySource
    role: str  # champion, canary, swap, rollback, fallback, policy
    evidence: str | None = None  # the gate evidence it was admitted on (registry-relative)
    reference_p95: dict = field(default_factory=dict)  # pattern -> call-wait p95 its champion predicts
    distribution: list = field(default_factory=list)  # its training traffic (drift)


@dataclass
class Live:
    """One building's deployment: the stack of models that drove it (the last drives)."""
    stack: list
    flags: RedFlags
    drift: Drift
    traffic: object = None  # a ContextEstimator over the drift window (the policy's is shorter)
    staged: tuple | None = None  # (kind, slot or None, request, done Event, answer dict)
    shadow: Shadow | None = None
    shadow_pub: object = None
    recorder: ArrivalRecorder | None = None
    inherited_fallback: bool = False  # the shield was in fallback when this model took over
    installed_seq: int = 0
    last_seq: int = 0
    seed: int = 0
    swaps: int = 0
    rollbacks: list = field(default_factory=list)  # {from, to, flag_seq, seq, steps, monitors}
    pending_flag: dict | None = None  # a rollback decided at flag_seq, applied at the next state
    events: deque = field(default_factory=lambda: deque(maxlen=32))


class DeployMetrics:
    def __init__(self, registry):
        def c(name, doc, labels):
            return PromCounter(name, doc, labels, registry=registry)

        def g(name, doc, labels):
            return Gauge(name, doc, labels, registry=registry)

        self.requests = c("liftshield_controller_deploy_requests_total", "deploy requests by outcome", ["outcome"])
        self.swaps = c("liftshield_controller_model_swaps_total", "models installed on a building", ["building", "kind"])
        self.flags = c("liftshield_controller_red_flags_total", "rollback monitors raised", ["building", "monitor"])
        self.rollbacks = c("liftshield_controller_rollbacks_total", "automatic rollbacks", ["building"])
        self.driving = g("liftshield_controller_driving_version", "registry version driving (0: not a registry model)", ["building"])
        self.drift = g("liftshield_controller_drift", "1 while live traffic is outside the training distribution", ["building"])
        self.drift_events = c("liftshield_controller_drift_events_total", "drift raised", ["building"])
        self.shadow_agreement = g("liftshield_controller_shadow_agreement", "share of steps the challenger agrees on every car", ["building"])
        self.shadow_car_agreement = g("liftshield_controller_shadow_car_agreement", "share of cars the challenger agrees on", ["building"])
        self.shadow_repaired = g("liftshield_controller_shadow_repaired_steps", "share of the challenger's steps its shield changed", ["building"])
        self.shadow_interventions = c("liftshield_controller_shadow_interventions_total", "repairs the challenger's shield made", ["building"])
        self.shadow_predicted = g("liftshield_controller_shadow_predicted_worst_wait_seconds",
                                  "forward-model worst wait, mean over predictions", ["building", "model"])
        self.arrival_rows = c("liftshield_controller_arrival_log_rows_total", "arrival-log rows written", ["building"])
        self.arrival_dropped = c("liftshield_controller_arrival_log_dropped_total", "arrival-log rows past the bounds", ["building"])
        self.audit_errors = c("liftshield_controller_audit_errors_total", "audit lines that could not be written", [])


class Deployment:
    def __init__(self, registry: Registry, fallback: PolicySource, logger: logging.Logger | None = None,
                 settings: RedFlagSettings | None = None, record_dir: Path | None = None,
                 shield: bool = True):
        self.registry, self.fallback_source = registry, fallback
        self.settings = settings or RedFlagSettings()
        self.record_dir = record_dir
        self.shield = shield
        self.logger = logger or logging.getLogger("liftshield.deploy")
        self.node = None
        self.live: dict[str, Live] = {}
        self._sources: dict[int, PolicySource] = {}  # one onnxruntime session per version
        self._etd = PolicySource("etd", shield=shield)
        self._lock = threading.Lock()  # live table and staged swaps (held for an assignment only)
        self._load_lock = threading.Lock()  # loading a version's file (held while onnxruntime loads)
        self._queue: deque = deque()
        self._wake = threading.Event()
        self._audit: deque = deque()
        self._answered: OrderedDict = OrderedDict()
        self.dropped = 0
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._sub = None

    # -- wiring -----------------------------------------------------------------------------
    def attach(self, node, buildings: list[str] | None = None) -> None:
        self.node = node
        self.metrics = DeployMetrics(node.metrics.registry)
        node.deployment = self
        chunks = buildings or ["*"]
        self._subs = [node.session.declare_subscriber(P.key(b, P.DEPLOY_REQUEST), self._on_request)
                      for b in chunks]
        self._result_pub = {}
        self._thread = threading.Thread(target=self._serve, name="deploy", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(5)
        self._flush_audit()

    def _on_request(self, sample) -> None:  # a zenoh callback: size check and queue, nothing else
        bid = P.building_of(str(sample.key_expr))
        if bid is None or len(sample.payload) > P.DEPLOY_MAX_BYTES or len(self._queue) >= QUEUE:
            self.dropped += 1
            self.metrics.requests.labels("dropped").inc()
            return
        self._queue.append((bid, sample.payload.to_bytes()))
        self._wake.set()

    # -- hooks the controller calls (its worker thread, one building at a time) ----------------
    def source_for(self, b, config: BuildingConfig | None = None) -> PolicySource:
        live = self.live.get(b.building_id)
        if live is None:
            slot = self._initial_slot(b.building_id, config or b.config)
            live = Live(stack=[slot], flags=self._flags(slot), drift=Drift(slot.distribution))
            with self._lock:
                self.live[b.building_id] = live
            self.metrics.driving.labels(b.building_id).set(slot.version or 0)
            log(self.logger, logging.INFO, "building model", building=b.building_id, model=slot.label,
                role=slot.role, evidence=slot.evidence)
        return live.stack[-1].source

    def before_decide(self, b, msg, state, new_episode: bool) -> None:
        live = self.live.get(b.building_id)
        if live is None:
            return
        if new_episode:
            live.flags.new_episode()
            if live.traffic is not None:
                live.traffic.reset()
            live.seed = msg.seed
            if live.shadow is not None:
                live.shadow.new_episode(msg.seed)
            if self.record_dir is not None:
                if live.recorder is None or live.recorder.run_id != msg.run_id[:16]:
                    live.recorder = ArrivalRecorder(self.record_dir, b.building_id, msg.run_id)
                live.recorder.new_episode(msg.episode, msg.seed)
        if live.pending_flag is not None:  # the rollback decided on the last state: now
            flag, live.pending_flag = live.pending_flag, None
            self._rollback(b, live, msg, flag)
        with self._lock:
            staged, live.staged = live.staged, None
        if staged is not None:
            self._apply(b, live, msg, staged)

    def after_decide(self, b, msg, state, proposed, decision, cmd) -> None:
        live = self.live.get(b.building_id)
        if live is None:
            return
        live.last_seq = msg.seq
        bid = b.building_id
        if live.shadow is not None:
            live.shadow.step(state, cmd.targets)
            if live.shadow.steps % SHADOW_EVERY == 0:
                self._publish_shadow(b, live, msg.seq)
        if live.recorder is not None:
            wrote = live.recorder.update(state)
            if wrote:
                self.metrics.arrival_rows.labels(bid).inc(wrote)
            if live.recorder.dropped:
                self.metrics.arrival_dropped.labels(bid).inc(live.recorder.dropped)
                live.recorder.dropped = 0
        repaired = decision.mode == "fallback" or any(i.car >= 0 for i in decision.interventions)
        if decision.mode != "fallback":
            live.inherited_fallback = False
        elif live.inherited_fallback:
            repaired = False  # the previous model's fallback stretch is not this model's doing
        pattern = b.context.pattern() if b.context else "quiet"
        flags = live.flags.update(state, repaired, pattern)
        if live.traffic is None:
            live.traffic = ContextEstimator(b.config, live.drift.s.window_steps)
        live.traffic.update(state)
        change = live.drift.update(live.traffic.window())
        if change:
            self._drift(b, live, msg.seq, change)
        if flags and live.pending_flag is None and b.lease.holds:
            driving = live.stack[-1]
            for monitor, reason, figures in flags:
                self.metrics.flags.labels(bid, monitor).inc()
            detail = {"model": driving.label, "version": driving.version, "role": driving.role,
                      "monitors": [f[0] for f in flags], "reasons": [f[1] for f in flags],
                      "figures": {f[0]: f[2] for f in flags}, "window": dict(live.flags.last),
                      "steps_since_install": msg.seq - live.installed_seq}
            self.node._event(b, "red_flag", msg.seq, detail)
            log(self.logger, logging.WARNING, "red flag", building=bid, model=driving.label,
                monitors=",".join(detail["monitors"]), reason=detail["reasons"][0], seq=msg.seq)
            if driving.role == "fallback":
                self._audit_line("red_flag", building=bid, model=driving.label, why=detail["reasons"],
                                 note="ETD flagged: nothing further to roll back to")
                live.flags.reset()
            else:
                live.pending_flag = {**detail, "flag_seq": msg.seq}

    def forget(self, bid: str) -> None:
        with self._lock:
            live = self.live.pop(bid, None)
        if live is not None:
            if live.recorder is not None:
                live.recorder.close()
            for pub in (live.shadow_pub, self._result_pub.pop(bid, None)):
                if pub is not None:
                    try:
                        pub.undeclare()
                    except Exception:  # noqa: BLE001 - the session may be closing
                        pass

    def status(self, b) -> dict | None:
        live = self.live.get(b.building_id)
        if live is None:
            return None
        d = live.stack[-1]
        return {"driving": {"label": d.label, "version": d.version, "role": d.role, "evidence": d.evidence},
                "stack": [s.label for s in live.stack], "swaps": live.swaps,
                "monitors": dict(live.flags.last), "reference_p95_s": d.reference_p95,
                "rollbacks": live.rollbacks[-8:],
                "drift": {"drifting": live.drift.drifting, "live": live.drift.live,
                          "training": [x.get("pattern") for x in live.drift.distribution]},
                "shadow": None if live.shadow is None else {
                    "label": live.shadow.slot.label, "version": live.shadow.slot.version,
                    **live.shadow.summary()},
                "arrival_log": None if live.recorder is None else {
                    "path": str(live.recorder.path), "rows": live.recorder.rows}}

    # -- installing models (worker thread, at a step boundary) -------------------------------
    def _install(self, b, live: Live, slot: Slot, msg, kind: str) -> str:
        """Make `slot` drive building b from this state on; the shield (its commitments, its
        mode) carries over, so a swap never leaves a promise half-kept. The previous label."""
        policy = slot.source.policy(b.config)
        policy.reset(live.seed)
        previous = live.stack[-1].label if live.stack else ""
        b.policy = policy
        b.shield.dispatcher = policy
        self.node._set_model(b, getattr(policy, "model_id", slot.source.model_id))
        live.flags = self._flags(slot)
        live.drift = Drift(slot.distribution)
        live.inherited_fallback = b.mode == "fallback"
        live.installed_seq = msg.seq
        live.swaps += 1
        self.metrics.swaps.labels(b.building_id, kind).inc()
        self.metrics.driving.labels(b.building_id).set(slot.version or 0)
        return previous

    def _apply(self, b, live: Live, msg, staged: tuple) -> None:
        kind, slot, req, done, answer = staged
        bid = b.building_id
        if kind == "shadow":
            if live.shadow_pub is None:
                live.shadow_pub = qos.telemetry_publisher(self.node.session, P.key(bid, P.SHADOW))
            previous = live.shadow.slot.label if live.shadow else ""
            live.shadow = Shadow(slot, b.config, live.seed)
            event = ("shadow_started", {"model": slot.label, "version": slot.version, "previous": previous,
                                        "driving": live.stack[-1].label})
        elif kind == "shadow_off":
            previous = live.shadow.slot.label if live.shadow else ""
            summary = live.shadow.summary() if live.shadow else {}
            live.shadow = None
            event = ("shadow_stopped", {"model": previous, "summary": summary})
        elif kind == "rollback":
            flag = {"monitors": ["operator"], "reasons": [req.reason or "operator rollback"],
                    "flag_seq": msg.seq, "figures": {}}
            self._rollback(b, live, msg, flag, req)
            answer.update(seq=msg.seq, previous=live.rollbacks[-1]["from"] if live.rollbacks else "")
            done.set()
            return
        else:  # swap or canary: the slot drives from this state on
            previous = self._install(b, live, slot, msg, kind)
            live.stack.append(slot)
            event = ("model_swap", {"kind": kind, "from": previous, "to": slot.label, "version": slot.version,
                                    "model_id": b.model_id, "evidence": slot.evidence,
                                    "override": req.override, "reason": req.reason,
                                    "operator": req.operator, "request_id": req.request_id})
        self.node._event(b, event[0], msg.seq, event[1])
        live.events.append((msg.seq, event[0]))
        log(self.logger, logging.WARNING if req.override else logging.INFO, event[0].replace("_", " "),
            building=bid, seq=msg.seq, **{k: v for k, v in event[1].items() if k in ("from", "to", "model")})
        self._audit_line(event[0], building=bid, seq=msg.seq, model=slot.label if slot else None,
                         version=slot.version if slot else None, previous=previous,
                         why=req.reason or f"operator request ({req.action})", operator=req.operator,
                         override=req.override, evidence=slot.evidence if slot else None,
                         request_id=req.request_id)
        answer.update(seq=msg.seq, previous=previous, model_id=b.model_id)
        done.set()

    def _rollback(self, b, live: Live, msg, flag: dict, req=None) -> None:
        bad = live.stack.pop() if live.stack else None
        if not live.stack:
            live.stack.append(self._etd_slot())
        target = live.stack[-1]
        self._install(b, live, target, msg, "rollback")
        steps = msg.seq - flag["flag_seq"]
        record = {"from": bad.label if bad else "", "to": target.label, "flag_seq": flag["flag_seq"],
                  "seq": msg.seq, "steps_from_flag": steps, "monitors": flag["monitors"]}
        live.rollbacks.append(record)
        self.metrics.rollbacks.labels(b.building_id).inc()
        detail = {**record, "reasons": flag["reasons"], "figures": flag.get("figures", {}),
                  "automatic": req is None, "evidence": target.evidence}
        self.node._event(b, "rollback", msg.seq, detail)
        log(self.logger, logging.WARNING, "rollback", building=b.building_id, frm=record["from"],
            to=target.label, monitors=",".join(flag["monitors"]), steps_from_flag=steps, seq=msg.seq)
        self._audit_line("rollback", building=b.building_id, seq=msg.seq, model=target.label,
                         version=target.version, previous=record["from"], why=flag["reasons"],
                         monitors=flag["monitors"], figures=flag.get("figures", {}),
                         flag_seq=flag["flag_seq"], steps_from_flag=steps, evidence=target.evidence,
                         automatic=req is None, request_id=getattr(req, "request_id", None))

    def _drift(self, b, live: Live, seq: int, change: str) -> None:
        bid = b.building_id
        detail = {"state": change, "live": live.drift.live, "model": live.stack[-1].label,
                  "training": live.drift.distribution}
        self.metrics.drift.labels(bid).set(change == "raised")
        if change == "raised":
            self.metrics.drift_events.labels(bid).inc()
        self.node._event(b, "drift", seq, detail)
        log(self.logger, logging.WARNING if change == "raised" else logging.INFO, f"drift {change}",
            building=bid, seq=seq, **live.drift.live)
        self._audit_line("drift", building=bid, seq=seq, state=change, live=live.drift.live,
                         model=live.stack[-1].label, evidence=live.stack[-1].evidence)

    def _publish_shadow(self, b, live: Live, seq: int) -> None:
        s = live.shadow.summary()
        bid = b.building_id
        msg = P.ShadowMsg(building_id=bid, seq=seq, version=live.shadow.slot.version,
                          model_id=live.shadow.slot.source.model_id[:128], driving=live.stack[-1].label[:64],
                          steps=s["steps"], agreement=s["agreement"], car_agreement=s["car_agreement"],
                          interventions=s["interventions"], repaired_steps=s["repaired_steps"],
                          fallback_steps=s["fallback_steps"], predicted=s["predicted"])
        live.shadow_pub.put(P.encode(msg))
        m = self.metrics
        m.shadow_agreement.labels(bid).set(s["agreement"])
        m.shadow_car_agreement.labels(bid).set(s["car_agreement"])
        m.shadow_repaired.labels(bid).set(s["repaired_steps"])
        m.shadow_predicted.labels(bid, "challenger").set(s["predicted"]["challenger_worst_wait_mean_s"])
        m.shadow_predicted.labels(bid, "driving").set(s["predicted"]["driving_worst_wait_mean_s"])
        new = s["interventions"] - live.shadow.counted
        if new > 0:
            m.shadow_interventions.labels(bid).inc(new)
        live.shadow.counted = s["interventions"]

    # -- slots --------------------------------------------------------------------------------
    def _flags(self, slot: Slot) -> RedFlags:
        return RedFlags(self.settings, slot.reference_p95)

    def _etd_slot(self) -> Slot:
        return Slot("etd", None, self._etd, "fallback")

    def _initial_slot(self, bid: str, config: BuildingConfig | None) -> Slot:
        try:
            v = self.registry.resolve(GATED, bid) if self.registry.exists() else None
        except USER_ERRORS:
            v = None
        if v is not None:
            try:  # a champion that does not verify or fit this building: --policy serves, said once
                return self._slot(v, bid, "champion", config)
            except USER_ERRORS as err:
                log(self.logger, logging.ERROR, "champion cannot serve", building=bid, version=v,
                    reason=str(err)[:300])
        src = self.fallback_source
        return Slot(src.label, None, src, "policy", reference_p95=self._reference(bid, None))

    def _source(self, version: int) -> PolicySource:
        with self._load_lock:
            return self._load(version)

    def _load(self, version: int) -> PolicySource:
        if version not in self._sources:
            entry = self.registry.entry(self.registry.require(), version)
            path = self.registry.model_path(version)  # its bytes against the sha256 it is named by
            self._sources[version] = PolicySource(str(path), shield=self.shield, sha256=entry["sha256"],
                                                  label=f"v{version}")
        return self._sources[version]

    def _slot(self, version: int, bid: str, role: str, config: BuildingConfig | None = None) -> Slot:
        self.registry.model_path(version)  # the file verified at every request, loaded or not
        source = self._source(version)
        manifest = self.registry.manifest(version)
        if config is not None:
            if (manifest["building"]["n_floors"], manifest["building"]["n_elevators"]) != \
                    (config.n_floors, config.n_elevators):
                raise UsageError(f"v{version} is for {manifest['building']['n_floors']}x"
                                 f"{manifest['building']['n_elevators']}, building {bid} is "
                                 f"{config.n_floors}x{config.n_elevators}")
            source.check(config)  # observation layout, sizes, graph: refused here, not mid-step
        gate = self.registry.entry(self.registry.require(), version).get("gate") or {}
        dist = manifest.get("training_distribution")
        if dist is None:
            dist = training_distribution(manifest.get("train_config"), make_config(manifest["building"]))
        return Slot(f"v{version}", version, source, role, gate.get("evidence"),
                    self._reference(bid, version if role == "champion" else None), dist)

    def _reference(self, bid: str, version: int | None) -> dict:
        """pattern -> call-wait p95 the building's champion's evidence predicts (its latest pass)."""
        try:
            v = version or (self.registry.resolve(GATED, bid) if self.registry.exists() else None)
            if v is None:
                return {}
            gate = self.registry.entry(self.registry.require(), v).get("gate") or {}
            if not gate.get("evidence"):
                return {}
            ev = json.loads((self.registry.root / gate["evidence"]).read_text())
        except (OSError, ValueError, *USER_ERRORS):
            return {}
        for ch in ev.get("checks", []):
            if ch.get("name") == "paired-evaluation":
                pred = (ch.get("detail") or {}).get("predicted") or {}
                return {p: f["call_wait_p95_s"] for p, f in pred.items() if f.get("calls")}
        return {}

    # -- the deploy thread ---------------------------------------------------------------------
    def _serve(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(0.2)
            self._wake.clear()
            self._flush_audit()
            while self._queue:
                bid, raw = self._queue.popleft()
                try:
                    self._handle(bid, raw)
                except Exception as err:  # noqa: BLE001 - a bug of ours must not stop deployment
                    log(self.logger, logging.ERROR, "deploy request failed", building=bid,
                        error=f"{type(err).__name__}: {err}"[:300])
                self._flush_audit()

    def _handle(self, bid: str, raw: bytes) -> None:
        try:
            req = P.decode_deploy_request(raw, bid)
        except P.Rejected as r:
            self.metrics.requests.labels("rejected").inc()
            log(self.logger, logging.WARNING, "deploy request rejected", building=bid, reason=r.reason,
                detail=r.detail[:200])
            return
        if req.request_id in self._answered:  # a retried put: the same answer, nothing applied twice
            self._reply(bid, self._answered[req.request_id])
            return
        answer = {"building_id": bid, "request_id": req.request_id, "controller_id": self.node.id,
                  "action": req.action, "accepted": False}
        try:
            slot, note = self._verify(bid, req)
            answer["version"] = slot.version if slot else None
            done = threading.Event()
            live = self.live[bid]
            with self._lock:
                if live.staged is not None:
                    raise UsageError("another change is staged for this building: retry after it applies")
                live.staged = (req.action, slot, req, done, answer)
            applied = done.wait(APPLY_TIMEOUT_S)
            answer["accepted"] = True
            answer["detail"] = (note + ("applied" if applied else "staged: applies at the building's next state"))
            self.metrics.requests.labels("accepted").inc()
        except USER_ERRORS as err:
            answer["detail"] = str(err)[:500]
            self.metrics.requests.labels("refused").inc()
            b = self.node.buildings.get(bid)
            if b is not None:
                self.node._event(b, "deploy_refused", 0, {"request_id": req.request_id, "action": req.action,
                                                         "version": req.version, "reason": answer["detail"],
                                                         "operator": req.operator})
            log(self.logger, logging.WARNING, "deploy refused", building=bid, action=req.action,
                version=req.version, reason=answer["detail"])
            self._audit_line("deploy_refused", building=bid, request=req.action, version=req.version,
                             why=answer["detail"], operator=req.operator, request_id=req.request_id,
                             override=req.override)
        self._answered[req.request_id] = answer
        while len(self._answered) > REMEMBERED:
            self._answered.popitem(last=False)
        self._reply(bid, answer)

    def _verify(self, bid: str, req) -> tuple[Slot | None, str]:
        """The slot a request stages, after every check; UsageError names the first that fails."""
        b = self.node.buildings.get(bid)
        live = self.live.get(bid)
        if b is None or live is None or b.config is None:
            raise UsageError(f"building {bid} is not served by controller {self.node.id} (no state yet)")
        if req.override and not req.reason.strip():
            raise UsageError("an override needs a reason (recorded in the audit log)")
        if req.action == "shadow_off":
            if live.shadow is None:
                raise UsageError(f"no shadow runs on building {bid}")
            return None, ""
        if req.action == "rollback":
            if len(live.stack) < 2 and live.stack[-1].role == "fallback":
                raise UsageError(f"building {bid} already runs ETD: nothing to roll back to")
            return None, ""
        version = self._lookup(req.version, bid)
        role = {"shadow": "shadow", "canary": "canary", "swap": "swap"}[req.action]
        slot = self._slot(version, bid, role, b.config)  # sha256, shape, layout
        note = ""
        if req.action != "shadow":  # a shadow is never applied: trying a challenger is its point
            gate = self.registry.entry(self.registry.require(), version).get("gate")
            if not gate or not (self.registry.root / gate["evidence"]).is_file():
                if not req.override:
                    raise UsageError(f"v{version} has no gate evidence (run `liftshield promote {version}`"
                                     " first, or --override --reason)")
                note = "OVERRIDE: no gate evidence; "
            elif gate["verdict"] != "pass":
                if not req.override:
                    raise UsageError(f"v{version}'s gate verdict is {gate['verdict']} ({gate['evidence']}): "
                                     "it serves only with --override --reason")
                note = f"OVERRIDE of gate verdict {gate['verdict']}; "
            if live.stack[-1].version == version:
                raise UsageError(f"v{version} already drives building {bid}")
        slot.reference_p95 = live.stack[0].reference_p95 or self._reference(bid, None)
        return slot, note

    def _lookup(self, text: str, bid: str) -> int:
        text = (text or "").strip()
        if not text:
            raise UsageError("the request names no version")
        if text.lstrip("v").isdigit():
            v = parse_version(text)
            self.registry.entry(self.registry.require(), v)
            return v
        check_alias(text)
        v = self.registry.resolve(text, bid)
        if v is None:
            raise UsageError(f"unknown alias {text!r} for building {bid} or the site")
        return v

    def _reply(self, bid: str, answer: dict) -> None:
        fields = {k: v for k, v in answer.items() if k in P.DeployResultMsg.model_fields}
        payload = P.encode(P.DeployResultMsg(**fields))
        if bid not in self.live:  # a building we do not serve (a forged id): no publisher kept
            self.node.session.put(P.key(bid, P.DEPLOY_RESULT), payload)
            return
        pub = self._result_pub.get(bid)
        if pub is None:
            pub = self._result_pub[bid] = qos.telemetry_publisher(self.node.session, P.key(bid, P.DEPLOY_RESULT))
        pub.put(payload)

    # -- the audit log ---------------------------------------------------------------------------
    def _audit_line(self, action: str, **fields) -> None:
        self._audit.append((action, {"controller_id": self.node.id if self.node else None, **fields}))
        self._wake.set()

    def _flush_audit(self) -> None:
        while self._audit:
            action, fields = self._audit.popleft()
            try:
                self.registry.audit(action, **fields)
            except OSError as err:
                self.metrics.audit_errors.inc()
                log(self.logger, logging.ERROR, "audit log not written", action=action, error=str(err)[:200])
