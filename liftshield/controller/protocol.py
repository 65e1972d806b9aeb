"""The wire protocol between a building and its controller (docs/protocol.md is the reference).

Every message is a pydantic model with `schema_version`, sent as one JSON object. Key expressions
live under `liftshield/{building_id}/`. A command answers exactly one state, named by its `seq`.
`decode_*` never raise anything but `Rejected`, whose `reason` is the label counted and published.
"""

from __future__ import annotations

import json
import re
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from ..sim import limits as L
from ..sim.config import BuildingConfig
from ..sim.faults import CAR_MODES
from ..sim.state import BuildingState, CarState
from ..sim.targets import target_floor

SCHEMA_VERSION = 1
MAX_PAYLOAD_BYTES = L.MAX_PAYLOAD_BYTES  # refused before parsing
ROOT = "liftshield"
BUILDING_ID = re.compile(r"^[A-Za-z0-9_-]{1,64}$")  # no '/', no wildcards: one key chunk

# Key expressions (leaves under liftshield/{building_id}/).
STATE, COMMAND, EVENTS, METRICS, TOKEN, STATUS = (
    "state", "command", "events", "metrics", "controller", "controller/status")

# Rejection reasons: the label set of every `rejected` counter.
REASONS = ("oversized", "malformed", "schema", "building_id", "invalid", "car_count",
           "out_of_range", "stale", "duplicate", "late", "future", "unknown_run",
           "model_mismatch", "too_many_buildings")


def key(building_id: str, leaf: str) -> str:
    return f"{ROOT}/{building_id}/{leaf}"


def building_of(key_expr: str) -> str | None:
    """The building id in `liftshield/{id}/...`, or None when the key is not ours."""
    parts = str(key_expr).split("/")
    return parts[1] if len(parts) >= 3 and parts[0] == ROOT else None


def check_building_id(building_id: str) -> str:
    if not BUILDING_ID.match(building_id):
        raise ValueError(f"building id {building_id!r} must be 1-64 letters, digits, '_' or '-'")
    return building_id


class Rejected(Exception):
    """A message that must not be applied; `reason` is one of REASONS."""

    def __init__(self, reason: str, detail: str):
        super().__init__(f"{reason}: {detail}")
        self.reason, self.detail = reason, detail


# Bounded field types (the numbers: sim/limits.py). A value outside them is `out_of_range`.
Seq = Annotated[int, Field(ge=1, le=L.MAX_COUNT)]
Floors = Annotated[list[bool], Field(max_length=L.MAX_FLOORS)]
Waits = Annotated[list[Annotated[float, Field(ge=0, le=L.MAX_TIME_S)]], Field(max_length=L.MAX_FLOORS)]
Waiting = Annotated[list[Annotated[int, Field(ge=0, le=L.MAX_WAITING_PER_FLOOR)]],
                    Field(max_length=L.MAX_FLOORS)]
Registered = Annotated[list[Annotated[int, Field(ge=0, le=L.MAX_COUNT)]], Field(max_length=L.MAX_FLOORS)]
Text = Annotated[str, Field(max_length=64)]
RANGE_ERRORS = {"greater_than", "greater_than_equal", "less_than", "less_than_equal",
                "too_long", "too_short"}


class _Msg(BaseModel):
    # strict: no 1.0 for an int, no 1 for a bool; NaN and infinities refused everywhere.
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)
    schema_version: int = SCHEMA_VERSION


class CarPayload(_Msg):
    schema_version: int = Field(default=SCHEMA_VERSION, exclude=True)
    position: float = Field(ge=0, le=L.MAX_FLOORS - 1)
    direction: Literal[-1, 0, 1]
    doors_open: bool
    load: int = Field(ge=0, le=L.MAX_CAPACITY)  # and <= capacity: check_state
    car_calls: Floors
    # Additive (schema 1 still): a message without it reads "normal". sim/faults.py CAR_MODES.
    mode: Literal[CAR_MODES] = "normal"  # type: ignore[valid-type]


class StatePayload(_Msg):
    """BuildingState field for field (lists for tuples)."""

    schema_version: int = Field(default=SCHEMA_VERSION, exclude=True)
    step: int = Field(ge=0, le=L.MAX_STEP)
    time_s: float = Field(ge=0, le=L.MAX_TIME_S)
    step_s: float = Field(ge=L.MIN_STEP_S, le=L.MAX_STEP_S)
    n_floors: int = Field(ge=2, le=L.MAX_FLOORS)
    capacity: int = Field(ge=1, le=L.MAX_CAPACITY)
    cars: list[CarPayload] = Field(min_length=1, max_length=L.MAX_CARS)
    hall_up: Floors
    hall_down: Floors
    wait_up: Waits
    wait_down: Waits
    waiting: Waiting
    registered_up: Registered
    registered_down: Registered
    recall_floor: int = Field(-1, ge=-1, lt=L.MAX_FLOORS)  # fire recall's floor; -1: none (additive)


class StateMsg(_Msg):
    """Building -> controller, once a step: `liftshield/{id}/state`."""

    kind: Literal["state"] = "state"
    building_id: Text
    run_id: str = Field(min_length=1, max_length=64)  # new on every building start
    seq: Seq  # strictly increasing within a run
    episode: int = Field(ge=0, le=L.MAX_EPISODE)
    seed: int = Field(ge=0, le=L.MAX_SEED)
    deadline_ms: float = Field(gt=0, le=L.MAX_DEADLINE_MS)
    config: dict  # BuildingConfig.model_dump(): the controller checks its model against it
    state: StatePayload


class CommandMsg(_Msg):
    """Controller -> building, the answer to state `seq`: `liftshield/{id}/command`."""

    kind: Literal["command"] = "command"
    building_id: Text
    run_id: Text
    seq: Seq
    targets: list[Annotated[int, Field(ge=0, lt=L.MAX_FLOORS)]] = Field(max_length=L.MAX_CARS)
    mode: str = Field(max_length=32)  # the shield's mode: "policy" or "fallback" (red flag)
    shielded: bool = True  # False only for a `--shield off` comparison run
    model_id: str = Field(max_length=128)
    interventions: int = Field(0, ge=0, le=L.MAX_INTERVENTIONS)  # shield repairs in this decision
    shield_fallback: bool = False  # the shield spent this step in fallback mode
    decision_us: float = Field(0.0, ge=0, le=L.MAX_DECISION_US)
    controller_id: str = Field("", max_length=64)  # the lease holder it comes from (see LeaseMsg)
    epoch: int = Field(0, ge=0, le=L.MAX_COUNT)  # the lease epoch it was sent under


class EventMsg(_Msg):
    """Either side, `liftshield/{id}/events`: rejections, fallbacks, interventions, mode changes."""

    kind: Literal["event"] = "event"
    building_id: Text
    source: Literal["building", "controller"]
    event: Text
    seq: int = Field(0, ge=0, le=L.MAX_COUNT)
    detail: dict = Field(default_factory=dict)


class MetricsMsg(_Msg):
    """Building, `liftshield/{id}/metrics`: rolling figures and, at `final`, the episode's."""

    kind: Literal["metrics"] = "metrics"
    building_id: Text
    traffic: Text
    episode: int = Field(ge=0, le=L.MAX_EPISODE)
    seed: int = Field(ge=0, le=L.MAX_SEED)
    step: int = Field(ge=0, le=L.MAX_STEP)
    final: bool
    figures: dict


def state_to_payload(state: BuildingState) -> dict:
    return {
        "step": state.step, "time_s": float(state.time_s), "step_s": float(state.step_s),
        "n_floors": state.n_floors, "capacity": state.capacity,
        "cars": [{"position": float(c.position), "direction": c.direction, "doors_open": c.doors_open,
                  "load": c.load, "car_calls": list(c.car_calls), "mode": c.mode} for c in state.cars],
        "hall_up": list(state.hall_up), "hall_down": list(state.hall_down),
        "wait_up": [float(w) for w in state.wait_up], "wait_down": [float(w) for w in state.wait_down],
        "waiting": list(state.waiting), "registered_up": list(state.registered_up),
        "registered_down": list(state.registered_down), "recall_floor": state.recall_floor,
    }


def payload_to_state(p: StatePayload) -> BuildingState:
    cars = tuple(CarState(c.position, c.direction, c.doors_open, c.load, tuple(c.car_calls), c.mode)
                 for c in p.cars)
    return BuildingState(p.step, p.time_s, p.step_s, p.n_floors, p.capacity, cars,
                         tuple(p.hall_up), tuple(p.hall_down), tuple(p.wait_up),
                         tuple(p.wait_down), tuple(p.waiting), tuple(p.registered_up),
                         tuple(p.registered_down), p.recall_floor)


def encode(msg: _Msg) -> bytes:
    return msg.model_dump_json().encode()


def _first_error(err: ValidationError) -> Rejected:
    e = err.errors()[0]
    where = ".".join(str(p) for p in e["loc"]) or "message"
    return Rejected("out_of_range" if e["type"] in RANGE_ERRORS else "invalid", f"{where}: {e['msg']}")


def _load(raw: bytes, model: type[_Msg], building_id: str | None) -> _Msg:
    if len(raw) > MAX_PAYLOAD_BYTES:
        raise Rejected("oversized", f"{len(raw)} bytes, limit {MAX_PAYLOAD_BYTES}")
    try:
        data = json.loads(raw)
    except (ValueError, UnicodeDecodeError, RecursionError) as err:  # RecursionError: [[[[...
        raise Rejected("malformed", f"not JSON ({err.__class__.__name__})") from None
    if not isinstance(data, dict):
        raise Rejected("malformed", "not a JSON object")
    version = data.get("schema_version")
    if version != SCHEMA_VERSION or isinstance(version, bool):
        raise Rejected("schema", f"schema_version {version!r}, expected {SCHEMA_VERSION}")
    if building_id is not None and data.get("building_id") != building_id:
        raise Rejected("building_id", f"building_id {str(data.get('building_id'))[:80]!r} "
                                      f"on the key of {building_id!r}")
    try:
        return model.model_validate(data)
    except ValidationError as err:
        raise _first_error(err) from None


def decode_state(raw: bytes, building_id: str) -> StateMsg:
    """Parse and check a state message against itself (the config it carries); see check_state."""
    msg = _load(raw, StateMsg, building_id)
    return msg


def decode_event(raw: bytes, building_id: str) -> EventMsg:
    """An event as observers read it (the dashboard): checked like every other message."""
    return _load(raw, EventMsg, building_id)


def decode_metrics(raw: bytes, building_id: str) -> MetricsMsg:
    return _load(raw, MetricsMsg, building_id)


class StatusView(BaseModel):
    """What an observer (the dashboard) reads of a `controller/status` reply: the fields it shows,
    each bounded. Tolerant where the other messages are strict: the status is a report for
    people that grows fields, so unknown ones are ignored (never shown), not refused."""

    model_config = ConfigDict(extra="ignore", strict=True, allow_inf_nan=False, frozen=True)
    schema_version: int
    building_id: Text
    mode: str = Field("", max_length=32)
    model_id: str = Field("", max_length=128)
    policy: str = Field("", max_length=256)
    controller_id: str = Field("", max_length=64)
    role: str = Field("", max_length=16)
    lease_holder: str | None = Field(None, max_length=64)
    epoch: int = Field(0, ge=0, le=L.MAX_COUNT)
    shield: bool = True
    verified: bool = False
    commands: int = Field(0, ge=0, le=L.MAX_COUNT)
    interventions: int = Field(0, ge=0, le=L.MAX_COUNT)
    shield_fallback_steps: int = Field(0, ge=0, le=L.MAX_COUNT)
    policy_errors: int = Field(0, ge=0, le=L.MAX_COUNT)
    lost: int = Field(0, ge=0, le=L.MAX_COUNT)
    last_decision_us: float = Field(0.0, ge=0, le=L.MAX_DECISION_US)
    uptime_s: float = Field(0.0, ge=0, le=L.MAX_TIME_S)


STATUS_MAX_BYTES = 64 * 1024  # a status reply is ~2 KB


def decode_status(raw: bytes, building_id: str) -> StatusView:
    """A status reply for `building_id` (from its key), as observers read it."""
    if len(raw) > STATUS_MAX_BYTES:
        raise Rejected("oversized", f"{len(raw)} bytes, limit {STATUS_MAX_BYTES}")
    return _load(raw, StatusView, building_id)


def check_state(msg: StateMsg, config: BuildingConfig) -> BuildingState:
    """The snapshot, once its shape and ranges agree with the building's config."""
    p = msg.state
    nf = config.n_floors
    if len(p.cars) != config.n_elevators:
        raise Rejected("car_count", f"{len(p.cars)} cars, the building has {config.n_elevators}")
    if p.n_floors != nf or p.capacity != config.capacity or p.step_s != config.step_s:
        raise Rejected("invalid", "n_floors, capacity or step_s differ from the building config")
    for name in ("hall_up", "hall_down", "wait_up", "wait_down", "waiting", "registered_up",
                 "registered_down"):
        if len(getattr(p, name)) != nf:
            raise Rejected("invalid", f"{name} holds {len(getattr(p, name))} floors, not {nf}")
    for i, c in enumerate(p.cars):
        if len(c.car_calls) != nf:
            raise Rejected("invalid", f"car {i} car_calls holds {len(c.car_calls)} floors, not {nf}")
        if not (0 <= c.position <= nf - 1) or not (0 <= c.load <= config.capacity):
            raise Rejected("out_of_range", f"car {i} position {c.position} or load {c.load} "
                                           f"(capacity {config.capacity})")
    if p.recall_floor >= nf:
        raise Rejected("out_of_range", f"recall_floor {p.recall_floor} (the building has {nf} floors)")
    # Negative or oversized counts and waits were refused by the field types already.
    if abs(p.time_s - p.step * p.step_s) > 1e-6 * max(1.0, p.time_s):
        raise Rejected("invalid", f"time_s {p.time_s} is not step {p.step} x step_s")
    return payload_to_state(p)


def decode_command(raw: bytes, building_id: str, config: BuildingConfig) -> CommandMsg:
    """Parse a command and check its targets against the building; seq rules are the caller's."""
    msg = _load(raw, CommandMsg, building_id)
    if len(msg.targets) != config.n_elevators:
        raise Rejected("car_count", f"{len(msg.targets)} targets for {config.n_elevators} cars")
    for i, t in enumerate(msg.targets):
        if (why := target_floor(t, config.n_floors)[1]):  # the one target rule (sim/targets.py)
            raise Rejected("out_of_range", f"car {i}: {why}")
    return msg


def check_progress(prev: BuildingState, state: BuildingState) -> None:
    """A state following `prev` in the same run and episode: its step advances, and the kiosks'
    cumulative counts grow by 0..MAX_ARRIVALS_PER_FLOOR_STEP a step (they set the arrival rates
    the shield's forward model replays, so a jump would set the cost of a decision)."""
    dt = state.step - prev.step
    if dt <= 0:
        raise Rejected("stale", f"step {state.step} is not after step {prev.step} of this episode")
    most = L.MAX_ARRIVALS_PER_FLOOR_STEP * dt
    for name in ("registered_up", "registered_down"):
        for f, (a, b) in enumerate(zip(getattr(prev, name), getattr(state, name))):
            if not 0 <= b - a <= most:
                raise Rejected("out_of_range", f"{name}[{f}] went {a} -> {b} in {dt} steps "
                                               f"(at most {L.MAX_ARRIVALS_PER_FLOOR_STEP} a step)")


# -- Authority: the building's lease (docs/protocol.md, "One authority per building") ------------
# One controller holds a building at a time. A controller claims on `lease/claim`; the building
# answers on `lease` (grant, renewal or refusal: always who holds it and under which epoch).
# Commands carry the holder's controller_id and epoch (CommandMsg above); any other is refused.

LEASE, LEASE_CLAIM = "lease", "lease/claim"
LEASE_MAX_BYTES = 4096  # a lease message is a few hundred bytes: anything larger is dropped unread
CONTROLLER_ID = BUILDING_ID  # same alphabet: one key chunk
LEASE_REASONS = ("no_lease", "not_holder", "old_epoch", "seq_jump")
REASONS = REASONS + LEASE_REASONS


def holder_token(building_id: str, controller_id: str) -> str:
    """Each controller's own liveliness token for a building: the building revokes the lease the
    moment its holder's token goes (tokens on one shared key would hide one controller's death)."""
    return f"{ROOT}/{building_id}/{TOKEN}/{controller_id}"


def check_controller_id(controller_id: str) -> str:
    if not CONTROLLER_ID.match(controller_id) or controller_id == "status":
        raise ValueError(f"controller id {controller_id!r} must be 1-64 letters, digits, '_' or '-' "
                         "(and not 'status')")
    return controller_id


class LeaseClaimMsg(_Msg):
    """Controller -> building, `liftshield/{id}/lease/claim`: take the lease, or (from the holder,
    with its epoch) renew it. A heartbeat when commands are rarer than the lease."""

    kind: Literal["lease_claim"] = "lease_claim"
    building_id: str
    controller_id: str = Field(min_length=1, max_length=64, pattern=CONTROLLER_ID.pattern)
    epoch: int = Field(0, ge=0, le=L.MAX_COUNT)  # the epoch it believes it holds (0: none)
    standby: bool = False  # expects to be refused while another holds the building


class LeaseMsg(_Msg):
    """Building -> controllers, `liftshield/{id}/lease`: who holds the building, under which
    epoch, for how long without renewal; and where the building is (run, seq) so a controller
    re-syncs on the building's own word, never on a state's."""

    kind: Literal["lease"] = "lease"
    building_id: str
    run_id: str = Field(min_length=1, max_length=64)
    seq: int = Field(ge=0, le=L.MAX_COUNT)  # the building's latest state seq
    controller_id: str = Field("", max_length=64)  # the holder; "" while the lease is free
    epoch: int = Field(ge=0, le=L.MAX_COUNT)
    expires_s: float = Field(ge=0, le=3600)
    refused: str = Field("", max_length=64)  # the claimant this message refuses, if any


def decode_lease_claim(raw: bytes, building_id: str) -> LeaseClaimMsg:
    return _load(raw, LeaseClaimMsg, building_id)


def decode_lease(raw: bytes, building_id: str) -> LeaseMsg:
    return _load(raw, LeaseMsg, building_id)


# -- deploying a model (docs/deployment.md: shadow, canary, hot swap, rollback) -------------------
# Additive: new keys and messages; nothing above changes. The request is `put` by an operator (on
# a secured site only the operator identity may: deploy/site.py), answered by every controller
# serving the building on `deploy/result`; `shadow` carries the challenger's running comparison.

DEPLOY_REQUEST, DEPLOY_RESULT, SHADOW = "deploy/request", "deploy/result", "shadow"
DEPLOY_MAX_BYTES = 4096  # a request is a few hundred bytes: anything larger is dropped unread
DEPLOY_ACTIONS = ("swap", "canary", "shadow", "shadow_off", "rollback")
REQUEST_ID = re.compile(r"^[A-Za-z0-9_-]{8,64}$")


class DeployRequestMsg(_Msg):
    """Operator -> controllers, `liftshield/{id}/deploy/request`."""

    kind: Literal["deploy_request"] = "deploy_request"
    building_id: Text
    request_id: str = Field(min_length=8, max_length=64, pattern=REQUEST_ID.pattern)
    action: Literal[DEPLOY_ACTIONS]
    version: str = Field("", max_length=40)  # a registry version (3, v3) or alias, resolved by the controller
    override: bool = False  # serve a version whose gate did not pass (needs `reason`)
    reason: str = Field("", max_length=500)
    operator: str = Field("", max_length=64)  # who asks (self-declared: the site's ACL authenticates)


class DeployResultMsg(_Msg):
    """Controller -> operator, `liftshield/{id}/deploy/result`: the answer to one request."""

    kind: Literal["deploy_result"] = "deploy_result"
    building_id: Text
    request_id: str = Field(max_length=64)
    controller_id: str = Field(max_length=64)
    action: str = Field(max_length=32)
    accepted: bool
    version: int | None = Field(None, ge=1, le=L.MAX_COUNT)
    model_id: str = Field("", max_length=128)
    previous: str = Field("", max_length=64)  # what drove (or shadowed) before
    seq: int = Field(0, ge=0, le=L.MAX_COUNT)  # the first state the change applied to (0: none yet)
    detail: str = Field("", max_length=500)


class ShadowMsg(_Msg):
    """Controller -> observers, `liftshield/{id}/shadow`: the challenger beside the driving model,
    on the same live states, through its own shield copy; never applied."""

    kind: Literal["shadow"] = "shadow"
    building_id: Text
    seq: int = Field(ge=0, le=L.MAX_COUNT)
    version: int | None = Field(None, ge=1, le=L.MAX_COUNT)
    model_id: str = Field(max_length=128)
    driving: str = Field(max_length=64)  # the label of the model whose commands are applied
    steps: int = Field(ge=0, le=L.MAX_COUNT)  # decisions compared since the shadow started
    agreement: float = Field(ge=0, le=1)  # share of steps with every car's target equal
    car_agreement: float = Field(ge=0, le=1)  # share of cars with equal targets
    interventions: int = Field(ge=0, le=L.MAX_COUNT)  # repairs its own shield made to its proposals
    repaired_steps: float = Field(ge=0, le=1)  # share of its steps its shield changed or replaced
    fallback_steps: int = Field(ge=0, le=L.MAX_COUNT)
    predicted: dict = Field(default_factory=dict)  # forward-model waits: challenger vs driving


def decode_deploy_request(raw: bytes, building_id: str) -> DeployRequestMsg:
    if len(raw) > DEPLOY_MAX_BYTES:
        raise Rejected("oversized", f"{len(raw)} bytes, limit {DEPLOY_MAX_BYTES}")
    return _load(raw, DeployRequestMsg, building_id)


def decode_deploy_result(raw: bytes, building_id: str) -> DeployResultMsg:
    return _load(raw, DeployResultMsg, building_id)
