"""Tests with teeth (issue 9, item 7): every `enable_*` switch of ShieldConfig has a case where,
with the rule disabled, an opponent breaks the guarantee the rule carries, and, with it enabled,
the guarantee holds; and every ledger check of the shield harness can fail.

The cases are falsifier case files (tests/cases/teeth/<switch>.json), found by
`liftshield falsify --n-floors 10 --n-elevators 3 --set <switch>=false ...` (with
`--set enable_fallback=false` too where the other rules alone keep the guarantee) and picked by
tests/pick_teeth.py (each file's note has the command); they are judged twice:
by the falsifier's judge (drained episode, liftshield/falsify/judge.py) and by the harness the
shield suite uses (tests/shield_harness.py), both from the passenger ledger alone.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from liftshield.falsify.case import load_case
from liftshield.falsify.judge import building_for, make_opponent, run_case
from liftshield.shield import ShieldConfig
from liftshield.shield.adversaries import ADVERSARIES
from liftshield.sim.building import Passenger
from liftshield.sim.config import BuildingConfig
from shield_harness import Drive

TEETH = Path(__file__).with_name("cases") / "teeth"
# switch -> (the guarantee it carries, the harness check that sees it broken)
CARRIES = {
    "enable_max_wait": ("G2", "check_wait"),
    "enable_service_interval": ("G3", "check_service"),
    "enable_ride_guard": ("G4", "check_ride"),
    "enable_fallback": ("G2", "check_wait"),
}
SWITCHES = sorted(k for k in ShieldConfig.model_fields if k.startswith("enable_"))


def _cases(switch):
    off = load_case(TEETH / f"{switch}.json")
    assert off.shield.get(switch) is False, f"{switch}.json must switch {switch} off"
    on = replace(off, shield={k: v for k, v in off.shield.items() if k != switch})
    return off, on


def test_every_switch_has_teeth():
    assert sorted(CARRIES) == SWITCHES == sorted(p.stem for p in TEETH.glob("*.json"))


@pytest.mark.parametrize("switch", SWITCHES)
def test_disabled_rule_breaks_its_guarantee(switch):
    off, on = _cases(switch)
    guarantee = CARRIES[switch][0]
    broken = run_case(off).broken()
    assert any(b.startswith(guarantee) for b in broken), f"{switch} off: {broken or 'nothing broken'}"
    held = run_case(on)
    assert held.ok, f"{switch} on: {held.broken()}"


def _drive(case) -> Drive:
    config, building = building_for(case)
    settings = ShieldConfig(**case.shield)
    return Drive(config, "quiet", case.seed, make_opponent(case, config, settings), settings, building)


@pytest.mark.parametrize("switch", SWITCHES)
def test_harness_check_sees_it(switch):
    """The shield suite's own ledger check (not the falsifier's judge) fails with the rule off
    and passes with it on, on the same episode (drained, like the falsifier's)."""
    off, on = _cases(switch)
    check = CARRIES[switch][1]
    d = _drive(off)
    d.advance(d.config.episode_steps)
    d.drain()
    with pytest.raises(AssertionError, match=CARRIES[switch][0].replace("G2", "S2")):
        getattr(d, check)()
    _drive(on).run()


def test_s3_fails_on_a_wrong_guard():
    """S3 is judged from the building with the harness's own guard: a shield whose guard is wrong
    (it never commits) fails it, where S3 read from the shield's own guard and commitment table
    passed vacuously. The same episode with the guard intact passes S3."""
    config = BuildingConfig()
    settings = ShieldConfig(enable_fallback=False, idle_guard_s=1e9)

    def drive():
        return Drive(config, "evening_rush", 10_000_004, ADVERSARIES["always_top"](config), settings)

    drive().advance(config.episode_steps)
    broken = drive()
    broken.shield.guard_s = 1e9  # the rule's threshold wrong, its switch still on
    with pytest.raises(AssertionError, match="S3"):
        broken.advance(config.episode_steps)


def test_conservation_check_fails_on_a_lost_passenger():
    config = BuildingConfig()
    d = Drive(config, "morning_rush", 10_000_005, ADVERSARIES["hostage"](config))
    while not any(c.riders for c in d.building.cars):
        d.advance(1)
    d.check_conservation()
    car = next(c for c in d.building.cars if c.riders)
    car.riders.pop()  # a rider vanishes from the car but stays in the ledger
    with pytest.raises(AssertionError, match="S5"):
        d.check_conservation()


def test_conservation_check_fails_on_a_ledger_mismatch():
    config = BuildingConfig()
    d = Drive(config, "morning_rush", 10_000_006, ADVERSARIES["decoy"](config))
    d.advance(40)
    d.building.passengers.append(Passenger(len(d.building.passengers), 0, 3, d.building.t))
    with pytest.raises(AssertionError, match="S5"):
        d.check_conservation()


def test_capacity_check_fails_on_an_overfull_car():
    config = BuildingConfig()
    d = Drive(config, "morning_rush", 10_000_007, ADVERSARIES["hostage"](config))
    d.advance(20)
    car = d.building.cars[0]
    car.riders += [Passenger(10**6 + k, 0, 5, 0) for k in range(config.capacity + 1 - len(car.riders))]
    for p in car.riders:
        p.board = max(p.board, 0)
    with pytest.raises(AssertionError, match="capacity"):
        d.tick()


def test_wait_check_reads_waiting_passengers_too():
    """S2 counts a passenger still waiting (wait so far), not only those who boarded."""
    config = BuildingConfig()
    d = Drive(config, "quiet", 10_000_008, ADVERSARIES["always_top"](config))
    d.advance(10)
    d.building.queues[0][1].appendleft(Passenger(len(d.building.passengers), 0, 4, d.building.t - 61))
    d.building.passengers.append(d.building.queues[0][1][0])
    with pytest.raises(AssertionError, match="S2"):
        d.check_wait()
