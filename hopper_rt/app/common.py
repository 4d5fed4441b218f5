"""Options and helpers every ``hopper`` command shares: robot selection, output folder, JSON.

Nothing here imports numpy or Pinocchio at module level: ``hopper --help`` builds every parser.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
from pathlib import Path
from typing import Any

from hopper_rt import __version__
from hopper_rt.core.errors import UsageError
from hopper_rt.core.names import (
    ACTUATOR_LIMITS,
    ACTUATOR_LIMITS_HELP,
    DEFAULT_ACTUATOR_LIMITS,
    DEFAULT_PLANT,
    PLANT_HELP,
    PLANTS,
)

__all__ = ["add_robot_args", "add_sim_args", "add_actuator_limits_arg", "add_output_args",
           "add_json_arg", "load_robot_args", "load_robot_named", "out_folder",
           "discard_unused_outputs", "run_meta", "emit", "parse_trajectory"]

_CREATED: list[Path] = []
"""Output folders this process created (:func:`discard_unused_outputs` removes the empty ones
when a command fails)."""


# --- shared options ----------------------------------------------------------------------------
def add_robot_args(p: argparse.ArgumentParser) -> None:
    """--robot NAME | --model FILE."""
    g = p.add_mutually_exclusive_group()
    g.add_argument("--robot", default=None, help="built-in robot (ghent, dfki); default ghent")
    g.add_argument("--model", default=None, metavar="FILE", help="robot TOML file")


def add_actuator_limits_arg(p: argparse.ArgumentParser, prefix: str = "") -> None:
    """Add --actuator-limits all|torque|none, with the one default of every command.

    ``prefix`` marks the driver the option applies to, e.g. ``(sim) ``.
    """
    p.add_argument("--actuator-limits", choices=ACTUATOR_LIMITS, default=DEFAULT_ACTUATOR_LIMITS,
                   help=prefix + ACTUATOR_LIMITS_HELP)


def add_sim_args(p: argparse.ArgumentParser) -> None:
    """Simulated-plant options shared by sim and the experiments."""
    add_actuator_limits_arg(p)
    p.add_argument("--plant", choices=PLANTS, default=DEFAULT_PLANT, help=PLANT_HELP)
    p.add_argument("--rail-friction", type=float, default=None, metavar="N_S_M",
                   help="override the rail viscous friction [N s/m]")
    p.add_argument("--added-mass", type=float, default=0.0, metavar="KG",
                   help="mass added to the hip base [kg]")


def add_json_arg(p: argparse.ArgumentParser) -> None:
    """--json: the results as JSON on stdout (stable keys) instead of the summary."""
    p.add_argument("--json", action="store_true",
                   help="print the results as JSON on stdout (stable keys) instead of the "
                        "human summary")


def add_output_args(p: argparse.ArgumentParser, default_prefix: str) -> None:
    """--out DIR and --json."""
    p.add_argument("--out", default=None, metavar="DIR",
                   help=f"output folder (default runs/{default_prefix}-<time>)")
    add_json_arg(p)


def load_robot_args(args: argparse.Namespace) -> Any:
    """The RobotFile selected by --robot/--model."""
    from hopper_rt.robots import load_robot

    if getattr(args, "model", None):
        return load_robot(path=args.model)
    return load_robot(name=getattr(args, "robot", None) or "ghent")


def load_robot_named(text: str, option: str) -> Any:
    """Load a built-in robot by name (``ghent``) or a robot file by path.

    For options such as ``--against`` that take either; ``option`` names it in the error.
    """
    from hopper_rt.robots import builtin_robots, load_robot

    if text in builtin_robots():
        return load_robot(name=text)
    if Path(text).is_file():
        return load_robot(path=text)
    raise UsageError(f"{option} {text}: neither a built-in robot ({', '.join(builtin_robots())}) "
                     "nor a file")


def out_folder(args: argparse.Namespace, prefix: str) -> Path:
    """Create the output folder of a command.

    It is removed again if the command fails before writing into it
    (:func:`discard_unused_outputs`).
    """
    if args.out:
        p = Path(args.out)
    else:
        stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S")
        p = Path("runs") / f"{prefix}-{stamp}"
    # the folders this creates, outermost first (runs/ itself too, on a fresh clone)
    new = [d for d in (p, *p.parents) if not d.exists()][::-1]
    p.mkdir(parents=True, exist_ok=True)
    _CREATED.extend(new)
    return p


def discard_unused_outputs() -> list[Path]:
    """Remove the output folders this process created that are still empty.

    A command that failed leaves no empty ``runs/replay-*``. Returns the removed folders.
    """
    removed = []
    for d in reversed(_CREATED):  # innermost first
        try:
            if d.is_dir() and not any(os.scandir(d)):
                d.rmdir()
                removed.append(d)
        except OSError:
            pass
    _CREATED.clear()
    return removed


def run_meta(rf: Any, driver: str, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """Metadata every log carries."""
    from hopper_rt.core.config import to_table

    return {
        "software": f"hopper_rt {__version__}",
        "start_time": dt.datetime.now(dt.timezone.utc).isoformat(),
        "driver": driver,
        "robot_name": rf.robot.name,
        "robot_file": rf.path,
        "robot_file_text": rf.text,
        "controller": to_table(rf.controller),
        **(extra or {}),
    }


def emit(args: argparse.Namespace, result: dict[str, Any], text: str) -> None:
    """Print JSON or the human summary."""
    if getattr(args, "json", False):
        print(json.dumps(result, indent=2))
    else:
        print(text)


def parse_trajectory(text: str, duration_s: float) -> Any:
    """'1.1/1.5/1.3' -> a function of time: equal thirds of the run (thesis 5.5)."""
    try:
        levels = [float(x) for x in text.split("/")]
    except ValueError:
        raise UsageError(f"--trajectory: expected heights like 1.1/1.5/1.3, got {text!r}"
                         ) from None
    n = len(levels)

    def target(t: float) -> float:
        k = min(int(t / duration_s * n), n - 1)
        return levels[k]

    target.pure_of_time = True  # type: ignore[attr-defined]  # (a run may go in blocks)
    return target
