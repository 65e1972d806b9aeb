"""Traffic patterns: rates and origin/destination splits, the day profile, log replay."""

from __future__ import annotations

import numpy as np
import pytest

from liftshield.sim.config import BuildingConfig, ConfigError
from liftshield.sim.traffic import Traffic, load_arrival_log

CFG = BuildingConfig()


def draws(pattern: str, steps: int = 6000):
    t = Traffic(CFG, pattern, seed=7)
    return [a for s in range(steps) for a in t.arrivals(s)]


@pytest.mark.parametrize("pattern,rate", [("morning_rush", 0.45), ("evening_rush", 0.45),
                                          ("lunch_time", 0.30), ("quiet", 0.15)])
def test_rates(pattern, rate):
    n = len(draws(pattern))
    assert abs(n / 6000 - rate) < 4 * np.sqrt(rate / 6000)


def test_splits():
    m = draws("morning_rush")
    assert abs(np.mean([o == 0 for o, _ in m]) - (0.7 + 0.3 * 0.1)) < 0.03
    e = draws("evening_rush")
    assert abs(np.mean([d == 0 for _, d in e]) - (0.7 + 0.3 * 0.1)) < 0.03
    lunch = draws("lunch_time")
    assert abs(np.mean([d == 0 for _, d in lunch]) - (0.4 + 0.2 * 0.1)) < 0.03
    assert abs(np.mean([o == 0 for o, _ in lunch]) - (0.4 + 0.2 * 0.1)) < 0.03
    for o, d in m + e + lunch + draws("quiet"):
        assert o != d and 0 <= o < 10 and 0 <= d < 10


def test_day_profile_chains_patterns():
    t = Traffic(CFG, "day", seed=1)
    phases = [t.pattern_at(s) for s in range(450)]
    assert phases[0] == "quiet" and phases[100] == "morning_rush"
    assert phases[200] == "lunch_time" and phases[300] == "evening_rush" and phases[449] == "quiet"


def test_same_seed_same_arrivals_and_chunks_are_stable():
    a, b = Traffic(CFG, "quiet", 3), Traffic(CFG, "quiet", 3)
    late = a.arrivals(1234)  # jump far ahead first: chunks are independent
    assert [b.arrivals(s) for s in range(1300)][1234] == late


def test_replay_log(tmp_path):
    p = tmp_path / "log.csv"
    p.write_text("time_s,origin,destination\n0,0,5\n1.5,3,0\n4,9,2\n")
    log = load_arrival_log(p, CFG)
    assert log == {0: [(0, 5), (3, 0)], 2: [(9, 2)]}


@pytest.mark.parametrize("text,needle", [
    ("", "header"), ("t,o,d\n", "header"), ("time_s,origin,destination\n1,2\n", "3 fields"),
    ("time_s,origin,destination\nx,1,2\n", "number"), ("time_s,origin,destination\n1,1,12\n", "0..9"),
    ("time_s,origin,destination\n1,4,4\n", "both 4"), ("time_s,origin,destination\n-1,0,4\n", ">= 0"),
    ("time_s,origin,destination\n", "no arrivals"),
    ("time_s,origin,destination\n0,0,4\n600,0,4\n", r"log.csv:3: time_s 600 lies past the episode's end \(600 s"),
])
def test_malformed_log(tmp_path, text, needle):
    p = tmp_path / "log.csv"
    p.write_text(text)
    with pytest.raises(ConfigError, match=needle):
        load_arrival_log(p, CFG)


def test_unreadable_log(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_arrival_log(tmp_path / "missing.csv", CFG)


def test_log_with_a_bom_and_not_utf8(tmp_path):
    p = tmp_path / "log.csv"
    p.write_bytes(b"\xef\xbb\xbftime_s,origin,destination\r\n0,0,5\r\n")  # a spreadsheet's export
    assert load_arrival_log(p, CFG) == {0: [(0, 5)]}
    p.write_bytes(b"time_s,origin,destination\n0,0,5\xff\n")
    with pytest.raises(ConfigError, match="not UTF-8"):
        load_arrival_log(p, CFG)


def test_a_log_may_fill_a_longer_episode(tmp_path):
    p = tmp_path / "log.csv"
    p.write_text("time_s,origin,destination\n0,0,4\n799.9,0,4\n")
    assert load_arrival_log(p, CFG.model_copy(update={"episode_steps": 400})) == {0: [(0, 4)], 399: [(0, 4)]}


def test_closed_traffic_has_no_arrivals():
    t = Traffic(CFG, "morning_rush", 2)
    before = [t.arrivals(s) for s in range(400)]
    t.close(300)
    assert [t.arrivals(s) for s in range(300)] == before[:300]
    assert all(t.arrivals(s) == [] for s in range(300, 400)) and any(before[300:])
