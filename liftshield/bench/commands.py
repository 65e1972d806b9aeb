"""`liftshield bench TARGET`: commands that print figures (never timed assertions in tests)."""

from __future__ import annotations

import argparse
import importlib

TARGETS = ("sim", "shield", "controller", "authority")


def register(sub) -> None:
    p = sub.add_parser("bench", help="print performance figures (sim, shield, controller, authority: the control-plane attacks)")
    p.add_argument("target", choices=TARGETS)
    p.add_argument("rest", nargs=argparse.REMAINDER, help="options of the target")
    p.set_defaults(run=run)


def run(args) -> int:
    module = importlib.import_module(f"liftshield.bench.{args.target}")
    return module.main(args.rest)
