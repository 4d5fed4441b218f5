"""The ``hopper`` command line: one entry point, one subcommand per job.

Every command prints a human summary by default and the same results as JSON with ``--json``
(stable keys; new keys may be added, none renamed).
"""

from __future__ import annotations

import argparse
import sys

from hopper_rt import __version__
from hopper_rt.core.errors import HopperError

__all__ = ["main", "build_parser"]


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``hopper``."""
    from hopper_rt.app import calib, model, rig, studies

    p = argparse.ArgumentParser(prog="hopper", description=__doc__.splitlines()[0])
    p.add_argument("--version", action="version", version=f"hopper_rt {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    for group in (rig, studies, calib, model):
        group.add_commands(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``hopper`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except HopperError as err:
        print(f"hopper: error: {err}", file=sys.stderr)
        return 2
    except FileNotFoundError as err:
        print(f"hopper: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("hopper: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
