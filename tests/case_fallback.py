"""Per kept case: the share of the episode's steps the shield spent in fallback mode, how often
its verdict between nearest-car alone and its drives (`_drives_help`) flipped from one fallback
step to the next, how many times its targets turned a moving car round between floors there, and
whether nearest-car alone keeps the promise on the same arrivals (docs/shield.md, "Session 20"
and "Session 21"):

    PYTHONPATH=$PWD .venv/bin/python tests/case_fallback.py tests/cases/20x5-fixed-bursts-627000577.json ...

Run it from a tree of the shield to judge (session 20's figures were taken from 98c4131's)."""

from __future__ import annotations

import sys

from liftshield.falsify import judge
from liftshield.falsify.case import load_case
from liftshield.falsify.search import fallback_alone
from liftshield.shield import ShieldConfig, ShieldedDispatcher
from liftshield.shield.records import FALLBACK_MODE
from liftshield.shield.shield import _no_progress


def main(paths: list[str]) -> None:
    for path in paths:
        case = load_case(path)
        settings = ShieldConfig(**case.shield)
        config, building = judge.building_for(case)
        shielded = ShieldedDispatcher(judge.make_opponent(case, config, settings), config, settings)
        state = building.reset(case.seed)
        shielded.reset(case.seed)
        shield, last, flips, turned = shielded.shield, None, 0, 0
        for _ in range(config.episode_steps):
            plain = shield.plain_steps
            targets = shielded.decide(state)
            if shield.mode == FALLBACK_MODE:
                verdict = shield.plain_steps > plain
                flips += last is not None and verdict != last
                last = verdict
                turned += sum(_no_progress(c, t, strict=False) for c, t in zip(state.cars, targets))
            else:
                last = None
            building.step(targets)
            state = building.state()
        alone = judge.run_case(fallback_alone(case), shielded=False)
        print(f"{path.rsplit('/', 1)[-1]}: fallback {shielded.shield.fallback_steps / config.episode_steps:.0%}"
              f" of the episode's steps, verdict flipped {flips} times, cars turned between floors {turned} times;"
              f" nearest-car alone {'keeps' if alone.ok else 'breaks'} the promise"
              f" ({alone.max_wait_s:.0f} s)")


if __name__ == "__main__":
    main(sys.argv[1:])
