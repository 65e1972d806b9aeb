"""Session 14's swap (`Shield._swap`, 10 x 3): two cars each sent to the other's commitment in time trade them."""

from __future__ import annotations

from liftshield.shield import Shield
from liftshield.shield.commitments import Commitment, route_eta, route_holds
from liftshield.shield.shield import SERVICE
from liftshield.sim.building import Building
from liftshield.sim.state import DOWN, IDLE, UP
from tests.shield_snapshots import CONFIG, T


def _crossed(floor7_steps: int = 15):
    """ETD's evening, seed 3020, at 474 s: car 0 at 0.5 going up, empty, holds floor 7's stop;
    car 2, empty at floor 1 with its doors open, holds floor 5's (its down queue 26 s old); floor
    7's down queue is `floor7_steps` steps old (15 in the trace: 30 s); down calls lit at 3, 5, 7,
    8 and 9. Car 1 (not part of the situation) is put at 8.5, going down with two riders for the
    lobby, holding nothing."""
    tpf = CONFIG.ticks_per_floor
    waiting = sorted([(T - floor7_steps, 7, DOWN, 0), (T - 13, 5, DOWN, 0), (T - 10, 9, DOWN, 0),
                      (T - 8, 8, DOWN, 0), (T - 6, 3, DOWN, 0)], key=lambda p: p[0])
    cars = [(1, UP, 0, False, []),             # car 0 at 0.5 going up, empty
            (17, DOWN, 0, False, [0, 0]),      # car 1 at 8.5 going down, two riders for the lobby
            (1 * tpf, IDLE, 1, True, [])]      # car 2 at floor 1, empty, doors open
    state = Building.from_snapshot(CONFIG, T, cars, waiting).state()
    shield = Shield(CONFIG)
    assert shield.strict
    shield.observe(state)
    shield.floors[7] = Commitment(7, IDLE, 0, T, state.time_s, "test")
    shield.floors[5] = Commitment(5, IDLE, 2, T, state.time_s, "test")
    return shield, state


BASE = [5, 0, 7]  # ETD's targets: car 0 to floor 5, car 2 to floor 7 (each the other's floor)


def test_two_cars_each_sent_to_the_others_floor_stop_swap_them():
    """The trace of ETD's evening (seed 3020, 474 s): car 0 (0.5, going up, empty) holds floor 7's
    stop (30 s without one), car 2 (empty at floor 1, doors open) floor 5's (26 s), and ETD sends
    car 0 to 5 and car 2 to 7. Neither controller target serves its own car's stop, each serves
    the other's in time: the stops change cars and the shield keeps both controller targets (no
    intervention). Before the rule the shield drove car 0 to 7 for eight steps (measured on ETD's
    evening wait, 3020..3059: +2.37% -> +1.01%)."""
    shield, state = _crossed()
    step, margin = state.step_s, shield.settings.guard_margin_s
    assert state.cars[0].position == 0.5 and state.cars[2].position == 1.0 and state.cars[2].doors_open
    assert [f for f in range(CONFIG.n_floors) if state.hall_down[f]] == [3, 5, 7, 8, 9]
    assert not any(state.hall_up)
    assert shield._floor_gap(state, 7) == 30.0 and shield._floor_gap(state, 5) == 26.0
    assert min(30.0, 26.0) >= shield.service_guard_s  # both past their guard
    # Each car holds one commitment, which its controller target does not serve (a floor stop is
    # served only where the car is sent to the floor itself).
    assert {i: [k.floor for k in ks] for i, ks in shield._by_car().items()} == {0: [7], 2: [5]}
    assert route_eta(state, CONFIG, 0, BASE[0], 7, IDLE) is None
    assert route_eta(state, CONFIG, 2, BASE[2], 5, IDLE) is None
    # Each is sent to the other's floor, in time for it, on a route nothing boarded can fill.
    e0 = route_eta(state, CONFIG, 0, BASE[0], 5, IDLE)
    e2 = route_eta(state, CONFIG, 2, BASE[2], 7, IDLE)
    assert e0 * step + margin <= shield._budget(state, shield.floors[5])
    assert e2 * step + margin <= shield._budget(state, shield.floors[7])
    assert route_holds(state, 0, BASE[0], 5) and route_holds(state, 2, BASE[2], 7)

    forced = shield.forced(state, BASE)
    assert shield.floors[5].car == 0 and shield.floors[7].car == 2
    assert "swapped" in shield.floors[5].reason and "swapped" in shield.floors[7].reason
    # Both controller targets kept (before the swap: car 0 driven to 7, car 2 held in reserve).
    assert forced[0][:2] == (BASE[0], SERVICE)
    assert forced[2][:2] == (BASE[2], SERVICE)
    assert 1 not in forced


def test_no_swap_where_a_car_would_be_late_for_the_others_stop():
    """The same cars, floor 7's queue older: at 56 s car 2's route to 7 (26 s, with the margin 34 s)
    just meets the 34 s left of floor 7's interval and the stops are swapped; at 58 s it misses
    the 32 s left, the swap would hand floor 7 to a car late for it, and nothing changes cars:
    car 0 keeps floor 7's stop (the shield drives it there) and car 2 floor 5's."""
    for floor7_steps, swapped in ((28, True), (29, False)):
        shield, state = _crossed(floor7_steps)
        step, margin, interval = state.step_s, shield.settings.guard_margin_s, shield.service_interval_s
        gap = floor7_steps * step
        assert shield._floor_gap(state, 7) == gap
        e2 = route_eta(state, CONFIG, 2, BASE[2], 7, IDLE)
        # Car 0 stays in time for floor 5 on its route there: only car 2's side decides.
        assert route_eta(state, CONFIG, 0, BASE[0], 5, IDLE) * step + margin <= shield._budget(state, shield.floors[5])
        forced = shield.forced(state, BASE)
        if swapped:
            assert e2 * step + margin <= interval - gap
            assert shield.floors[7].car == 2 and shield.floors[5].car == 0
            assert forced[0][0] == BASE[0] and forced[2][0] == BASE[2]
        else:
            assert e2 * step + margin > interval - gap  # car 2 late for floor 7
            assert shield.floors[7].car == 0 and shield.floors[5].car == 2
            assert "swapped" not in shield.floors[7].reason
            assert forced[0][:2] == (7, SERVICE)  # car 0 driven to its own stop
