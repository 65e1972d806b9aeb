"""The results page's verdict: the issue's targets, with ties told from leads by the paired
difference over the same seeds."""

from __future__ import annotations

import pytest

from liftshield.sim.config import PATTERNS
from liftshield.sim.metrics import paired_difference
from liftshield.training.results import HEURISTICS, verdict


def record(policy, pattern, shield, waits):
    mean = sum(waits) / len(waits)
    return {"policy": policy, "traffic": pattern, "shield": shield, "avg_wait_s": mean,
            "avg_wait_ci95_s": 1.0, "episode_avg_wait_s": waits, "violations_total": 0,
            "served": 10.0, "spawned": 11.0}


def test_paired_difference_is_tight_when_episodes_move_together():
    etd = [10.0, 20.0, 15.0, 30.0]
    diff, half = paired_difference([w - 0.5 for w in etd], etd)
    assert diff == pytest.approx(-0.5) and half == pytest.approx(0.0)
    with pytest.raises(ValueError):
        paired_difference([1.0], [1.0, 2.0])


def test_verdict_calls_leads_ties_and_misses():
    base = [10.0, 14.0, 12.0, 16.0, 11.0, 13.0]
    model = {  # per pattern: the model's episodes against ETD's `base`
        "morning_rush": [w - 0.3 for w in base],                  # a consistent lead: met
        "evening_rush": [w + (-1.0 if i % 2 else 0.9) for i, w in enumerate(base)],  # noise: a tie
        "lunch_time": [w + 0.2 for w in base],                    # behind: missed
        "quiet": [w * 1.04 for w in base],                        # within 5%: met
    }
    records = []
    for p in PATTERNS:
        records.append(record("model", p, "on", model[p]))
        records.append(record("model", p, "off", model[p]))
        for h in HEURISTICS:
            records.append(record(h, p, "off", base if h == "etd" else [w + 5 for w in base]))
    lines = dict(zip(PATTERNS, verdict(records)))
    assert "**met**" in lines["morning_rush"] and "paired difference -0.30 ± 0.00 s" in lines["morning_rush"]
    assert "**met, but a tie within the paired 95% CI**" in lines["evening_rush"]
    assert "**missed**" in lines["lunch_time"]
    assert "**met**" in lines["quiet"] and "within 5%" in lines["quiet"]


def test_a_regeneration_keeps_the_sections_below_the_marker():
    from liftshield.training.results import KEPT, with_kept_sections

    old = f"# Results\n\nold tables\n{KEPT}\n\n## With car faults\n\nfault table\n"
    page = with_kept_sections("# Results\n\nnew tables\n", old)
    assert page.startswith("# Results\n\nnew tables\n") and "old tables" not in page
    assert page.endswith(f"{KEPT}\n\n## With car faults\n\nfault table\n")
    assert with_kept_sections("new\n", "no marker here") == "new\n"
