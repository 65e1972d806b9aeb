"""The rollout-improved ETD teacher: valid targets, ETD when it has nothing to try, never
clairvoyant, and its rollouts leave the real building untouched."""

from __future__ import annotations

import pytest

from liftshield.sim.building import Building
from liftshield.sim.config import BuildingConfig
from liftshield.sim.dispatch.etd import ETDDispatcher
from liftshield.sim.traffic import Traffic
from liftshield.training.rollout import RolloutETD, clone_building

CONFIG = BuildingConfig()
SEED = 512  # a tuning seed: not an evaluation seed (0..49), not a training seed


class _Spliced:
    """True arrivals before `switch`, another seed's from then on; records every step asked."""

    def __init__(self, config, pattern, seed, other_seed, switch):
        self.true, self.other = Traffic(config, pattern, seed), Traffic(config, pattern, other_seed)
        self.switch, self._log, self.asked = switch, None, []
        self.pattern_at = self.true.pattern_at

    def arrivals(self, step):
        self.asked.append(step)
        return (self.true if step < self.switch else self.other).arrivals(step)


def _decisions(teacher, building, steps):
    out = []
    for _ in range(steps):
        targets = teacher.decide_from(building)
        out.append(targets)
        building.step(targets)
    return out


def test_targets_are_valid_and_it_deviates_from_etd():
    teacher = RolloutETD(CONFIG, horizon=15, futures=2)
    b = Building(CONFIG, "morning_rush")
    b.reset(SEED)
    teacher.reset(SEED)
    for targets in _decisions(teacher, b, 80):
        assert len(targets) == CONFIG.n_elevators
        assert all(type(f) is int and 0 <= f < CONFIG.n_floors for f in targets)
    assert teacher.n_decisions > 0 and teacher.n_deviations > 0
    with pytest.raises(TypeError):
        teacher.decide(b.state())  # a snapshot is not enough to roll out


def test_without_candidates_it_is_etd():
    for kw in ({"max_candidates": 0}, {"horizon": 0}):
        teacher, etd = RolloutETD(CONFIG, **kw), ETDDispatcher(CONFIG)
        b = Building(CONFIG, "lunch_time")
        state = b.reset(SEED)
        teacher.reset(SEED)
        etd.reset(SEED)
        for _ in range(CONFIG.episode_steps):
            targets = teacher.decide_from(b)
            assert targets == etd.decide(state)
            b.step(targets)
            state = b.state()


@pytest.mark.parametrize("switch", [20, 45])
def test_never_reads_the_true_future(switch):
    """Replacing every arrival from step `switch` on changes no decision up to and including
    that step's, and no decision asks the building's traffic for a step not yet arrived."""
    runs = []
    for other in (SEED, SEED + 1):
        b = Building(CONFIG, "evening_rush")
        b.reset(SEED)
        b.traffic = spliced = _Spliced(CONFIG, "evening_rush", SEED, other, switch)
        teacher = RolloutETD(CONFIG, horizon=15, futures=2)
        teacher.reset(SEED)
        decisions = []
        for _ in range(switch + 1):
            asked = len(spliced.asked)
            decisions.append(teacher.decide_from(b))
            assert len(spliced.asked) == asked  # deciding reads no arrivals at all
            b.step(decisions[-1])
            assert max(spliced.asked) == b.t - 1  # the step itself reads only its own
        runs.append((decisions, teacher.n_deviations))
    assert runs[0] == runs[1]
    assert runs[0][1] > 0  # the teacher did roll out and deviate on the way


def test_rollouts_leave_the_building_untouched():
    b = Building(CONFIG, "morning_rush")
    b.reset(SEED)
    etd = ETDDispatcher(CONFIG)
    for _ in range(60):
        b.step(etd.decide(b.state()))
    before = (b.state(), [(p.board, p.alight) for p in b.passengers], b.t)
    sim = clone_building(b, [[(0, 5)]] * 20)
    for _ in range(20):
        sim.advance([9, 0, 5])
    teacher = RolloutETD(CONFIG, horizon=20, futures=2)
    teacher.reset(SEED)
    teacher.decide_from(b)
    assert (b.state(), [(p.board, p.alight) for p in b.passengers], b.t) == before
