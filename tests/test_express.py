"""Express runs (hall-call bypass): the building's rule, and the shield's use of it on tall
buildings (docs/model.md, Movement; docs/shield.md, "Express runs")."""

from __future__ import annotations

from liftshield.shield import Shield, ShieldedDispatcher
from liftshield.sim.building import Building
from liftshield.sim.config import BuildingConfig
from liftshield.sim.state import DOWN, UP
from liftshield.sim.targets import Command, express_cars

TALL = BuildingConfig().with_shape(20, 1)


def _building(config: BuildingConfig, waiting, dests=()) -> Building:
    """One car at the lobby (riders for `dests`), the given waiting passengers
    (arrival, floor, direction, destination), no arrivals."""
    return Building.from_snapshot(config, 10, [(0, UP, 0, False, list(dests))], waiting)


def test_an_express_car_passes_the_calls_on_its_way_and_boards_only_at_its_target():
    waiting = [(5, 3, UP, 15), (6, 8, UP, 12)]
    plain = _building(TALL, waiting)
    for _ in range(30):
        plain.step([8])
    assert plain.passengers[0].board >= 0  # a plain car stops for the up call at floor 3

    express = _building(TALL, waiting)
    for _ in range(30):
        express.step(Command([8], express=[0]))
    first, second = express.passengers
    assert first.board < 0 and second.board >= 0  # passed floor 3, boarded at its target
    assert express.cars[0].tick == 8 * express.tpf


def test_an_express_car_still_lets_its_riders_off_and_boards_nobody_there():
    b = _building(TALL, [(5, 4, UP, 9)], dests=[4])
    for _ in range(25):
        b.step(Command([10], express=[0]))
    (waiting,) = b.passengers  # the ledger holds the waiting passenger (restored riders are not in it)
    assert waiting.board < 0  # stopped at 4 for its rider, boarded nobody there
    assert not b.cars[0].riders and b.cars[0].tick == 10 * b.tpf  # the rider got off, the car went on
    assert express_cars([1, 2]) == frozenset() and express_cars(Command([1], [0])) == {0}


def test_the_shield_runs_a_committed_car_express_against_the_calls_that_would_capture_it():
    """20 floors: a down call at floor 12, up calls at 3, 5 and 7 below it (riders bound past 12),
    a policy that parks the one car at the lobby. The shield commits the call; the car, driven up
    against the call's direction, runs express and boards the call: with plain stops it would
    board the up riders and could not take the down call at 12 (capture)."""
    assert Shield(TALL).promise.express
    waiting = [(8, 12, DOWN, 0), (9, 3, UP, 15), (9, 5, UP, 16), (9, 7, UP, 18)]
    b = _building(TALL, waiting)

    class Parks:
        def reset(self, seed=0):
            pass

        def decide(self, state):
            return [0]

    def run(express: bool):
        b = _building(TALL, waiting)
        d = ShieldedDispatcher(Parks(), TALL)
        d.reset()
        seen = False
        for _ in range(40):
            targets = d.decide(b.state())
            seen |= 0 in express_cars(targets)
            b.step(targets if express else list(targets))
        return b.passengers, seen

    (down, *ups), seen_express = run(express=True)
    assert seen_express and down.board >= 0
    assert (down.board - down.arrival) * TALL.step_s <= Shield(TALL).promise.max_wait_s
    assert all(p.board < 0 or p.board > down.board for p in ups)  # none boarded before it
    (down, *_ups), _seen = run(express=False)  # the same targets with plain stops: captured
    assert down.board < 0


def test_an_express_car_serves_the_way_it_was_sent_for():
    """A car arriving upward boards the up queue first (collective rule), unless the command says
    which way it serves there (Command.ways: the committed call's)."""
    waiting = [(5, 4, DOWN, 0), (6, 4, UP, 9)]
    plain = _building(TALL, waiting)
    for _ in range(12):
        plain.step(Command([4], express=[0]))
    assert plain.passengers[1].board >= 0 and plain.passengers[0].board < 0

    sent = _building(TALL, waiting)
    for _ in range(12):
        sent.step(Command([4], express=[0], ways={0: DOWN}))
    assert sent.passengers[0].board >= 0 and sent.passengers[1].board < 0


def test_an_express_car_given_a_way_boards_nobody_the_other_way():
    """Command.ways is that way only: a car stopping on its sweep (sent on up) boards nobody who
    waits to go down there, else it would turn from where it goes next."""
    waiting = [(5, 4, DOWN, 0)]
    plain = _building(TALL, waiting)
    for _ in range(12):
        plain.step(Command([4], express=[0]))
    assert plain.passengers[0].board >= 0

    sent = _building(TALL, waiting)
    for _ in range(12):
        sent.step(Command([4], express=[0], ways={0: UP}))
    assert sent.passengers[0].board < 0 and sent.cars[0].doors  # stopped there, doors open


def test_an_express_car_delivering_first_boards_nobody_at_its_target():
    """Command.deliver: a committed car taking its riders to their floor before its call boards
    nobody there, so no new rider can take it further away."""
    waiting = [(5, 6, UP, 15)]
    plain = _building(TALL, waiting, dests=[6])
    for _ in range(16):
        plain.step(Command([6], express=[0]))
    assert [p.board >= 0 for p in plain.passengers if p.origin == 6] == [True]  # boarded at its target

    held = _building(TALL, waiting, dests=[6])
    for _ in range(16):
        held.step(Command([6], express=[0], deliver=[0]))
    assert [p.board >= 0 for p in held.passengers if p.origin == 6] == [False]
    assert not held.cars[0].riders  # its rider got off


def test_the_default_building_promise_derives_no_express_bound():
    """At 10 x 3 the stop-everywhere drive bound leaves the static guard: the promise is derived
    without express runs (the shield still runs a committed car express where a capture or a
    fill could make it late: docs/shield.md, "Express runs")."""
    assert not Shield(BuildingConfig()).promise.express


class _Lobby:
    def reset(self, seed=0):
        pass

    def decide(self, state):
        return [0] * len(state.cars)
