"""Shield settings and the thresholds derived from them and the building (docs/shield.md)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from ..sim.config import BuildingConfig, ConfigError


class ShieldConfig(BaseModel):
    """Promises (max wait, service interval, ride guard) and the decision module's tuning."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    max_wait_s: float = Field(120.0, gt=0)  # rule 4 (max_wait): no passenger waits longer
    service_interval_s: float = Field(90.0, gt=0)  # rule 5 (service_interval): a floor with demand gets a stop with room
    guard_margin_s: float = Field(8.0, ge=0)  # slack on top of a commitment's ETA estimate
    # A call this old with no car on its way is committed early to a car the controller leaves idle.
    idle_guard_s: float = Field(30.0, ge=0)
    ride_guard_s: float = Field(100.0, gt=0)  # rule 3 (ride_bound): a car call this old forces the car to it
    # Rule 2 (fallback): the backup window (implicit Simplex). In policy mode the proposal is checked by
    # simulating nearest-car forward from the state it leads to; every waiting passenger must
    # board by max_wait_s - backup_margin_s, else the building switches to the fallback now.
    backup_margin_s: float = Field(40.0, ge=0)
    hold_steps: int = Field(2, ge=0)  # steps the proposal is held in the backup window
    # Once the window fails the policy keeps control only while its plan is predicted better than
    # nearest-car from now and nearest-car's prediction has grown by at most this much since the
    # window first failed (the slack a policy losing a little each step runs out of).
    switch_gain_s: float = Field(4.0, ge=0)
    # In fallback mode where every call is committed on arrival (20 x 5): nearest-car alone from
    # now replaces the shield's drives of committed cars where the window predicts it better than
    # them by more than this (rule 3 still applies); else the drives are kept.
    plain_gain_s: float = Field(0.0, ge=0)
    # What fallback mode runs around the shield's drives. "auto": ETD where every call is
    # committed on arrival and calls stack on one car's sweep (20 x 5: the finds of the falsifier
    # were waits spent in fallback mode, session 24), nearest-car elsewhere. "nearest": nearest-car
    # everywhere. "best": where "auto" runs ETD, each fallback step runs whichever of ETD and
    # nearest-car (around the drives) the backup window predicts better from now, the choice of
    # the step before standing unless the other is verdict_margin_s better; nearest-car takes
    # over only where it is predicted within the limit (both late: ETD, as "auto").
    fallback_plan: Literal["auto", "nearest", "best"] = "auto"
    # What the backup window predicts fallback mode with: "auto", the plan it runs (above);
    # "nearest", nearest-car whatever runs (session 24's shield).
    window_plan: Literal["auto", "nearest"] = "auto"
    # ... and the verdict of the step before stands unless the other plan is predicted better by
    # more than this: the two plans send cars opposite ways, and a verdict flipping each step
    # turns them round between floors, every car held in place (seen: 80 s, a 158 s wait).
    verdict_margin_s: float = Field(4.0, ge=0)
    # ... nor, once flipped, for this many steps of fallback mode (`_drives_help` only): the two
    # predictions jump by 40-90 s from one step to the next, so a margin alone let the verdict flip
    # every few steps and a car with a lobby rider turn ten times in 80 s (docs/shield.md,
    # "Session 29"). 0: the margin alone, the default (the option was worse on fresh seeds).
    verdict_dwell_steps: int = Field(0, ge=0)
    # Where every call is committed on arrival (20 x 5): a call whose best free car in time would
    # carry its riders away from their floors goes on the sweep of a committed car that boards it
    # in time, if there is one (`_stack_on`); and a call held in time is not moved to a car that
    # carries riders away. Seen: a car going down with six riders for the lobby turned up eight
    # floors for a down call 2 s old, and they rode 162 s (docs/shield.md, "Session 30").
    stack_before_away: bool = True
    # A policy caught (switched out) within the last suspicion_steps is checked harder: its
    # proposal held longer, a larger margin. Trust lost is not regained at once.
    suspicion_steps: int = Field(150, ge=0)
    suspect_hold_steps: int = Field(6, ge=0)
    caught_margin_s: float = Field(40.0, ge=0)
    exit_margin_s: float = Field(40.0, ge=0)  # stricter check before handing control back
    check_wait_s: float = Field(16.0, ge=0)  # run the forward check once the oldest call is this old
    check_ride_s: float = Field(60.0, ge=0)  # ... or a rider has been aboard this long
    # A trusted policy whose last window passed with recheck_slack_s to spare is re-checked only
    # every recheck_steps steps (waits grow 2 s a step; new arrivals can move the prediction more).
    recheck_steps: int = Field(4, ge=1)
    recheck_slack_s: float = Field(20.0, ge=0)
    fallback_dwell_steps: int = Field(15, ge=1)  # minimum stay in fallback mode
    invalid_limit: int = Field(3, ge=1)  # this many bad proposals ...
    invalid_window: int = Field(10, ge=1)  # ... within this many steps: fallback mode
    turn_limit: int = Field(5, ge=1)  # proposals turning a moving car between floors, same window
    red_flag_window: int = Field(30, ge=1)  # steps of the rolling monitors
    red_flag_wait_s: float = Field(70.0, gt=0)  # rolling mean of the oldest wait above this
    red_flag_intervention_rate: float = Field(0.5, gt=0, le=1)  # share of steps with repairs
    # Switches for the teeth tests (a disabled rule must make the suite fail).
    enable_max_wait: bool = True
    enable_service_interval: bool = True
    enable_ride_guard: bool = True
    enable_fallback: bool = True


def make_shield_config(data: dict) -> ShieldConfig:
    try:
        return ShieldConfig.model_validate(data)
    except ValidationError as err:
        first = err.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "shield"
        raise ConfigError(f"shield.{where}: {first['msg']}") from None


def drive_bound_steps(config: BuildingConfig) -> int:
    """Worst-case steps for a car to reach any floor once sent there: the full shaft, a stop with
    dwell at every floor in between, its current dwell, and the step in which the shield sees it."""
    c = config
    return (c.n_floors - 1) * c.ticks_per_floor + max(0, c.n_floors - 2) * c.dwell_steps + c.dwell_steps + 1


def express_drive_bound_steps(config: BuildingConfig) -> int:
    """The same for a car sent express (hall-call bypass, sim/targets.py `Command`): the full shaft,
    a stop at each of its riders' floors only (at most capacity of them, none new boarding on the
    way), its current dwell, and the step in which the shield sees it."""
    c = config
    stops = min(c.capacity, max(0, c.n_floors - 2))
    return (c.n_floors - 1) * c.ticks_per_floor + stops * c.dwell_steps + c.dwell_steps + 1


def ride_bound_s(config: BuildingConfig, shield: ShieldConfig) -> float:
    """Rule 3's (ride_bound) stated bound on a rider's time aboard: the guard, then at most two forced sweeps
    (riders of one car can be bound both ways when a policy turned it round)."""
    return shield.ride_guard_s + 2 * drive_bound_steps(config) * config.step_s
