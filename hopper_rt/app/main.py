"""The hopper command line: one entry point, one subcommand per job.

Every command prints a human summary by default and the same results as JSON with ``--json``
(stable keys; new keys may be added, none renamed). A bad input prints one ``hopper: error:``
line on stderr and exits with code 2; an interrupted command exits with 130.

Building the parser imports no numpy, Pinocchio or matplotlib (``hopper --help`` and
``--version`` stay fast): each command imports what it needs when it runs.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterator

from hopper_rt import __version__
from hopper_rt.core.errors import HopperError

__all__ = ["main", "build_parser", "HopperArgumentParser", "leaf_parsers"]

DESCRIPTION = ("Control runtime, drivers and model-calibration tools for the planar hopping leg. "
               "Every command has --help and --json; 'hopper COMMAND --help' lists its options.")


class HopperArgumentParser(argparse.ArgumentParser):
    """An argument parser whose errors read ``hopper: error: COMMAND: message`` (exit code 2).

    The usage of the (sub)command that failed comes first.
    """

    def error(self, message: str) -> None:  # type: ignore[override]
        """Print the usage and one ``hopper: error:`` line, exit 2."""
        self.print_usage(sys.stderr)
        command = self.prog.removeprefix("hopper").strip()
        self.exit(2, f"hopper: error: {command + ': ' if command else ''}{message}\n")


def leaf_parsers(parser: argparse.ArgumentParser) -> Iterator[tuple[str, argparse.ArgumentParser]]:
    """Every (sub)command parser below ``parser`` that runs something, as (``hopper run``, p)."""
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield parser.prog, parser
        return
    for action in subs:
        for child in dict.fromkeys(action.choices.values()):  # aliases share one parser
            yield from leaf_parsers(child)


def _all_parsers(parser: argparse.ArgumentParser) -> Iterator[argparse.ArgumentParser]:
    yield parser
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            for child in dict.fromkeys(a.choices.values()):
                yield from _all_parsers(child)


def build_parser() -> argparse.ArgumentParser:
    """Build the argument parser of ``hopper`` (imports nothing heavy)."""
    from hopper_rt.app import calib, model, rig, studies

    p = HopperArgumentParser(prog="hopper", description=DESCRIPTION)
    p.add_argument("--version", action="version", version=f"hopper_rt {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for group in (rig, studies, calib, model):
        group.add_commands(sub)
    for parser in _all_parsers(p):  # the deepest parser that matched reports leftovers
        parser.set_defaults(_parser=parser)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``hopper`` console script."""
    from hopper_rt.app.common import discard_unused_outputs

    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra:  # argparse would blame the top level; say which command did not know them
        args._parser.error(f"unrecognized arguments: {' '.join(extra)}")
    try:
        return int(args.func(args) or 0)
    except (HopperError, OSError) as err:  # bad input: a file, a value, a missing package
        discard_unused_outputs()
        print(f"hopper: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        discard_unused_outputs()
        print("hopper: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
