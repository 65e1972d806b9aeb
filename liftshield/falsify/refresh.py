"""Replay kept case files against the current shield and rewrite what they say of it.

    python -m liftshield.falsify.refresh tests/cases [--label TEXT] [--fixed]
    python -m liftshield.falsify.refresh runs/finds --check   # replay only, write nothing
    python -m liftshield.falsify.refresh DIR --check --modes [--policy etd [--unshielded]]

A case that now holds becomes `fixed` (its old figures stay in `found`, the note says since when);
an open case that still fails gets the current figures in `found`, so that its replay test
(tests/test_falsify.py) checks today's counterexample exactly. Run it after a shield change, read
the diff, commit it with the change: the case files are the record of what the search found.
`--fixed` replays the fixed cases too and names each that breaks again (a regression: its file
is left as it is, for the change to be judged, not recorded). `--check` replays every case
whatever its status and writes nothing: how many of one shield's finds (a `falsify --out` folder)
another breaks, the crosswise figures of docs/shield.md."""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

from ..shield import ShieldConfig, ShieldedDispatcher
from ..shield.records import FALLBACK_MODE
from ..sim.dispatch import HEURISTICS
from ..errors import UsageError
from .case import load_case
from .commands import shield_overrides
from .judge import Outcome, building_for, make_opponent, run_case, run_drained


def refresh(directory: Path, label: str, fixed: bool = False) -> list[str]:
    lines = []
    for path in sorted(directory.glob("*.json")):
        case = load_case(path)
        if case.status != "open":
            if fixed and case.status == "fixed" and not (out := run_case(case)).ok:
                lines.append(f"{path.name}: fixed, BROKEN again: {'; '.join(out.broken())}")
            continue
        out = run_case(case)
        if out.ok:
            case.status = "fixed"
            case.note += (f" | holds since {label}: worst wait {out.max_wait_s:.0f} s, "
                          f"gap {out.max_gap_s:.0f} s, ride {out.max_ride_s:.0f} s")
            lines.append(f"{path.name}: fixed (worst wait {out.max_wait_s:.0f} s)")
        else:
            before = case.found.get("max_wait_s")
            alone = case.found.get("fallback_alone")  # the heuristic alone: no shield change moves it
            case.found = out.figures()
            if alone is not None:
                case.found["fallback_alone"] = alone
            lines.append(f"{path.name}: still open: {'; '.join(out.broken())} (found with {before} s)")
            case.note = (case.note.split(" | replayed against")[0]
                         + f" | replayed against {label}: {'; '.join(out.broken())}")
        path.write_text(case.to_json())
    return lines


def check(directory: Path, policy: str | None = None, shielded: bool = True,
          modes: bool = False, overrides: dict | None = None) -> list[str]:
    """Replay every case in `directory` against the current shield, whatever its status; write
    nothing. -> a line per case, then `broken N of M`. `policy`: a heuristic's name, put in
    place of the case's opponent on the same arrivals (`shielded=False`: that heuristic alone);
    `modes`: also how many steps of the worst wait were spent in fallback mode; `overrides`:
    ShieldConfig fields set on top of each case's own `shield` (how an option is judged on them)."""
    lines, broken = [], 0
    paths = sorted(directory.glob("*.json"))
    for path in paths:
        case = load_case(path)
        if overrides:
            case = replace(case, shield={**case.shield, **overrides})
        if policy:
            case = replace(case, family="baseline", params={"name": policy})
        out, share = run_with_modes(case) if modes and shielded else (run_case(case, shielded), "")
        broken += not out.ok
        lines.append(f"{path.name}: {case.status}, wait {out.max_wait_s:.0f} s, gap {out.max_gap_s:.0f} s"
                     + ("" if out.ok else f", BROKEN: {'; '.join(out.broken())}") + share)
    lines.append(f"broken {broken} of {len(paths)}")
    return lines


class _ModeLog:
    """The shielded dispatcher, recording each step whether its shield was in fallback mode."""

    def __init__(self, dispatcher: ShieldedDispatcher):
        self.dispatcher, self.shield, self.fallback = dispatcher, dispatcher.shield, []

    def reset(self, seed: int) -> None:
        self.dispatcher.reset(seed)

    def decide(self, state):
        command = self.dispatcher.decide(state)
        self.fallback.append(self.shield.mode == FALLBACK_MODE)
        return command


def run_with_modes(case) -> tuple[Outcome, str]:
    """run_case's shielded replay (the same judge), and of the worst wait's steps (arrival to
    boarding) how many the shield spent in fallback mode."""
    settings = ShieldConfig(**case.shield)
    config, building = building_for(case)
    log = _ModeLog(ShieldedDispatcher(make_opponent(case, config, settings), config, settings))
    out = run_drained(building, case.seed, log, settings)
    end = lambda p: p.board if p.board >= 0 else building.t  # noqa: E731
    worst = max(building.passengers, key=lambda p: (end(p) - p.arrival, -p.pid))
    steps = log.fallback[worst.arrival:end(worst)]
    return out, f", worst wait in fallback mode {sum(steps)} of its {len(steps)} steps"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("directory", type=Path)
    p.add_argument("--label", default="the current shield", help="what to call the shield in notes")
    p.add_argument("--fixed", action="store_true", help="replay the fixed cases too, naming regressions")
    p.add_argument("--check", action="store_true", help="replay every case, write nothing")
    p.add_argument("--policy", help="with --check: this heuristic in place of each case's opponent")
    p.add_argument("--unshielded", action="store_true", help="with --check --policy: the heuristic alone")
    p.add_argument("--modes", action="store_true", help="with --check: the worst wait's steps in fallback mode")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="with --check: a ShieldConfig override on top of each case's shield (repeatable)")
    args = p.parse_args(argv)
    if (args.policy or args.unshielded or args.modes or args.set) and not args.check:
        p.error("--policy, --unshielded, --modes and --set go with --check")
    if args.unshielded and not args.policy:
        p.error("--unshielded needs --policy")
    if args.policy and args.policy not in HEURISTICS:
        p.error(f"--policy: one of {', '.join(HEURISTICS)}")
    try:
        overrides = shield_overrides(args.set)
    except UsageError as err:
        p.error(str(err))
    lines = (check(args.directory, args.policy, not args.unshielded, args.modes, overrides) if args.check
             else refresh(args.directory, args.label, args.fixed))
    for line in lines:
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
