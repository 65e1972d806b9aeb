"""`liftshield <command>`: each package registers its own commands; this module only routes them
and turns user errors into one line on stderr and exit code 2 (no traceback)."""

from __future__ import annotations

import argparse
import os
import sys

from .errors import USER_ERRORS


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # argparse's own usage errors: one line, exit 2
        self.exit(2, f"liftshield: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    from . import evaluation
    from . import shield_commands as shield
    from .bench import commands as bench
    from .controller import commands as controller
    from .dashboard import commands as dashboard
    from .deploy import commands as deploy
    from .falsify import commands as falsify
    from .training import commands as training

    parser = _Parser(prog="liftshield", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    evaluation.register(sub)
    bench.register(sub)
    training.register(sub)
    controller.register(sub)
    dashboard.register(sub)
    deploy.register(sub)
    shield.register(sub)
    falsify.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.run(args) or 0)
    except USER_ERRORS as err:
        print(f"liftshield: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        # The reader went away (`liftshield promise | head -1`): nothing more to say, no traceback;
        # stdout is pointed at devnull so the interpreter's final flush does not raise again.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141


if __name__ == "__main__":
    sys.exit(main())
