"""Pick a teeth case for one `enable_*` switch from a falsifier run made with it off, e.g.

    liftshield falsify --n-floors 10 --n-elevators 3 --seed-base 614050000 --out runs/teeth-fb \
        --set enable_fallback=false
    python tests/pick_teeth.py enable_fallback runs/teeth-fb --command "<the line above>"

The first case (worst wait first) that breaks the switch's guarantee with the rule off and keeps
the whole promise with it on is written to tests/cases/teeth/<switch>.json: what
tests/test_falsify_teeth.py then checks on every run.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

from liftshield.falsify.case import load_case
from liftshield.falsify.judge import run_case
from test_falsify_teeth import CARRIES, TEETH


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("switch", choices=sorted(CARRIES))
    ap.add_argument("cases", type=Path, help="the falsifier's --out directory")
    ap.add_argument("--command", default="", help="the falsifier command that found them (for the note)")
    args = ap.parse_args(argv)
    guarantee = CARRIES[args.switch][0]
    cases = [load_case(p) for p in sorted(args.cases.glob("*.json"))]
    cases.sort(key=lambda c: -c.found.get("max_wait_s", 0))
    for off in cases:
        if off.shield.get(args.switch) is not False:
            continue
        broken = run_case(off).broken()
        if not any(b.startswith(guarantee) for b in broken):
            continue
        on = replace(off, shield={k: v for k, v in off.shield.items() if k != args.switch})
        if not run_case(on).ok:
            continue
        seen = next(b for b in broken if b.startswith(guarantee))
        off.note = (f"teeth case for {args.switch}: found by `{args.command}`; breaks {guarantee} with"
                    f" the rule off ({seen}), holds with it on")
        off.status = "fixed"
        (TEETH / f"{args.switch}.json").write_text(off.to_json())
        print(f"{args.switch}: {off.family} {off.scenario} seed {off.seed}: {seen}")
        return 0
    print(f"{args.switch}: no case in {args.cases} breaks {guarantee} off and holds on", file=sys.stderr)
    return 1


if __name__ == "__main__":
    sys.exit(main())
