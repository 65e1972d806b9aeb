""""Try it": a simulated building in this process, one or two policies on the same seed.

The source chapter's invitation ("switch to Random — notice the chaos"), made honest: both lanes
of a race meet the same passengers (arrivals depend on the seed alone), step for step, and each
finishes the way `liftshield eval` does (the episode, then the drain until everyone is delivered),
so a lane's final figures are `sim.evaluate.run_episode`'s for that policy and seed.

A trial never touches the live service: it builds its own `Building` and dispatchers here. Its
cost is bounded: every field of the request is validated (pydantic) before anything runs, at most
`max_running` trials step at once, and finished ones are forgotten beyond `max_kept`.
"""

from __future__ import annotations

import threading
import time
import uuid
from collections import deque
from dataclasses import asdict
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ..controller import protocol as P
from ..controller.policy_source import PolicySource, default_model
from ..errors import USER_ERRORS
from ..sim.building import Building
from ..sim.config import PATTERNS, BuildingConfig
from ..sim.evaluate import TRAIN_SEED_BASE, drain_building
from ..sim.metrics import VIOLATION_S, episode_metrics, passenger_waits

POLICIES = ("random", "nearest", "scan", "etd", "model", "adversarial")
LABELS = {"random": "Random", "nearest": "Nearest car", "scan": "SCAN (collective)", "etd": "ETD",
          "model": "Shipped model", "adversarial": "Adversary (always_top)"}
ADVERSARY = "adversarial:always_top"  # the adversary of docs/shield.md with the most violations
MAX_RUNNING, MAX_KEPT = 2, 16
MAX_STEPS = 1200  # 40 minutes of building time


class Lane(BaseModel):
    model_config = ConfigDict(extra="forbid")
    policy: Literal[POLICIES]
    shield: bool = True


class TrialRequest(BaseModel):
    """The form of the "try it" page (every field bounded before anything runs)."""

    model_config = ConfigDict(extra="forbid")
    lanes: list[Lane] = Field(min_length=1, max_length=2)
    traffic: Literal[PATTERNS] = "morning_rush"
    seed: int = Field(0, ge=0, lt=TRAIN_SEED_BASE)  # evaluation seeds, never training's
    steps: int = Field(300, ge=10, le=MAX_STEPS)
    # times real time (2 s a step at 1), or as fast as it runs
    speed: Annotated[float, Field(ge=0.5, le=1000, allow_inf_nan=False)] | Literal["max"] = 10.0


class TrialRefused(Exception):
    """Too many trials, or a policy that cannot run here: said to the page as a 4xx."""

    def __init__(self, status: int, message: str):
        super().__init__(message)
        self.status = status


class _LaneRun:
    def __init__(self, lane: Lane, dispatcher, config: BuildingConfig, traffic: str, seed: int):
        self.lane, self.dispatcher = lane, dispatcher
        self.building = Building(config, traffic)
        self.state = self.building.reset(seed)
        dispatcher.reset(seed)
        self.recent: deque = deque(maxlen=20)  # the shield's latest interventions, newest first
        self.interventions = 0
        self.final: dict | None = None

    def step(self) -> None:
        targets = self.dispatcher.decide(self.state)
        decision = getattr(self.dispatcher, "last_decision", None)
        for r in getattr(decision, "interventions", ()):
            if r.car >= 0:
                self.interventions += 1
                self.recent.appendleft({**r.to_dict(), "step": self.building.t})
        self.building.step(targets)
        self.state = self.building.state()

    def figures(self) -> dict:
        b = self.building
        waits = passenger_waits(b)
        counts = b.counts()
        return {"step": b.t, "waiting": counts["waiting"], "riding": counts["riding"],
                "served": counts["delivered"], "spawned": counts["spawned"],
                "avg_wait_s": float(waits.mean()) if waits.size else 0.0,
                "max_wait_s": float(waits.max()) if waits.size else 0.0,
                "p95_wait_s": float(np.percentile(waits, 95)) if waits.size else 0.0,
                "violations": int((waits > VIOLATION_S).sum()), "utilisation": b.utilisation(),
                "interventions": self.interventions}

    def frame(self) -> dict:
        label = LABELS[self.lane.policy] + (" + shield" if self.lane.shield else ", no shield")
        return {"policy": self.lane.policy, "shield": self.lane.shield, "label": label,
                "state": P.state_to_payload(self.state), "figures": self.figures(),
                "interventions": list(self.recent), "final": self.final}


class Trial:
    def __init__(self, request: TrialRequest, lanes: list[_LaneRun], config: BuildingConfig):
        self.id = uuid.uuid4().hex[:12]
        self.request, self.lanes, self.config = request, lanes, config
        self.lock = threading.Lock()
        self.version = 0
        self.step = 0  # steps of the episode run so far (the drain is not counted)
        self.done = False
        self.stopped = False
        self.error = ""
        self.started = time.time()
        self.ended = 0.0
        self._stop = threading.Event()

    def run(self) -> None:
        r = self.request
        period = None if r.speed == "max" else self.config.step_s / float(r.speed)
        next_at = time.monotonic()
        try:
            for _ in range(r.steps):
                if self._stop.is_set():
                    break
                with self.lock:
                    for lane in self.lanes:
                        lane.step()
                    self.step += 1
                    self.version += 1
                if period is not None:
                    next_at += period
                    self._stop.wait(max(0.0, next_at - time.monotonic()))
            if not self._stop.is_set():
                # As `liftshield eval`: drain until everyone is delivered, then the episode's figures.
                with self.lock:
                    for lane in self.lanes:
                        drained = drain_building(lane.building, lane.dispatcher.decide)
                        stats = getattr(lane.dispatcher, "stats", lambda: {})()
                        lane.final = asdict(episode_metrics(lane.building, **stats,
                                                            drain_steps=drained))
                        lane.state = lane.building.state()
        except Exception as err:  # a bug must end this trial visibly, not the server
            self.error = f"{type(err).__name__}: {err}"[:300]
        finally:
            with self.lock:
                self.done, self.stopped = True, self._stop.is_set()
                self.ended = time.time()
                self.version += 1

    def stop(self) -> None:
        self._stop.set()

    def frame(self) -> dict:
        with self.lock:
            r = self.request
            return {"kind": "trial", "id": self.id, "request": r.model_dump(),
                    "steps": r.steps, "step": self.step,
                    "done": self.done, "stopped": self.stopped, "error": self.error,
                    "config": {"n_floors": self.config.n_floors,
                               "n_elevators": self.config.n_elevators,
                               "capacity": self.config.capacity, "step_s": self.config.step_s},
                    "lanes": [lane.frame() for lane in self.lanes]}


class Trials:
    """The running and recently finished trials, bounded both ways."""

    def __init__(self, max_running: int = MAX_RUNNING, max_kept: int = MAX_KEPT,
                 config: BuildingConfig | None = None, metrics=None):
        self.max_running, self.max_kept = max_running, max_kept
        self.config = config or BuildingConfig()
        self.m = metrics
        self.trials: dict[str, Trial] = {}
        self._sources: dict[tuple, PolicySource] = {}  # the shipped model, loaded once per shield flag
        self._lock = threading.Lock()

    def _dispatcher(self, lane: Lane):
        if lane.policy == "model":
            model = default_model()
            if model is None:
                raise TrialRefused(400, "no shipped model (models/default.onnx) in this install")
            spec = str(model)
        else:
            spec = ADVERSARY if lane.policy == "adversarial" else lane.policy
        key = (spec, lane.shield)
        try:
            source = self._sources.get(key)
            if source is None:  # the controller's own path: manifest checked, shape checked
                source = self._sources[key] = PolicySource(spec, shield=lane.shield,
                                                           config=self.config)
            return source.make(self.config)[1]
        except USER_ERRORS as err:
            raise TrialRefused(400, f"{lane.policy}: {err}") from None

    def start(self, request: TrialRequest) -> Trial:
        with self._lock:
            running = sum(not t.done for t in self.trials.values())
            if running >= self.max_running:
                if self.m is not None:
                    self.m.trials.labels("refused").inc()
                raise TrialRefused(429, f"{running} simulations are running (at most "
                                        f"{self.max_running}): stop one or wait for it to end")
            lanes = [_LaneRun(lane, self._dispatcher(lane), self.config, request.traffic,
                              request.seed) for lane in request.lanes]
            trial = Trial(request, lanes, self.config)
            finished = [t for t in self.trials.values() if t.done]
            while len(self.trials) >= self.max_kept and finished:
                del self.trials[finished.pop(0).id]
            self.trials[trial.id] = trial
        threading.Thread(target=trial.run, name=f"trial-{trial.id}", daemon=True).start()
        if self.m is not None:
            self.m.trials.labels("started").inc()
        return trial

    def get(self, trial_id: str) -> Trial | None:
        return self.trials.get(trial_id)

    def stop_all(self) -> None:
        for t in list(self.trials.values()):
            t.stop()

