"""The ``hopper`` command line: one entry point, one subcommand per job.

Every command prints a human summary by default and the same results as JSON with ``--json``
(stable keys; new keys may be added, none renamed).
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as dt
import json
import sys
from pathlib import Path
from typing import Any

from . import __version__
from .errors import HopperError

__all__ = ["main", "build_parser"]


# --- shared options ----------------------------------------------------------------------------
def add_robot_args(p: argparse.ArgumentParser) -> None:
    """--robot NAME | --model FILE."""
    g = p.add_mutually_exclusive_group()
    g.add_argument("--robot", default=None, help="built-in robot (ghent, dfki); default ghent")
    g.add_argument("--model", default=None, metavar="FILE", help="robot TOML file")


def add_sim_args(p: argparse.ArgumentParser) -> None:
    """Simulated-plant options shared by sim and the experiments."""
    p.add_argument("--actuator-limits", choices=("all", "torque", "none"), default="all",
                   help="actuator limits the simulated plant enforces (default all)")
    p.add_argument("--rail-friction", type=float, default=None, metavar="N_S_M",
                   help="override the rail viscous friction [N s/m]")
    p.add_argument("--added-mass", type=float, default=0.0, metavar="KG",
                   help="mass added to the hip base [kg]")


def add_output_args(p: argparse.ArgumentParser, default_prefix: str) -> None:
    """--out DIR and --json."""
    p.add_argument("--out", default=None, metavar="DIR",
                   help=f"output folder (default runs/{default_prefix}-<time>)")
    p.add_argument("--json", action="store_true", help="print the results as JSON")


def load_robot_args(args: argparse.Namespace) -> Any:
    """The RobotFile selected by --robot/--model."""
    from .robot import load_robot

    if getattr(args, "model", None):
        return load_robot(path=args.model)
    return load_robot(name=getattr(args, "robot", None) or "ghent")


def out_folder(args: argparse.Namespace, prefix: str) -> Path:
    """The output folder of a command (created)."""
    if args.out:
        p = Path(args.out)
    else:
        stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S")
        p = Path("runs") / f"{prefix}-{stamp}"
    p.mkdir(parents=True, exist_ok=True)
    return p


def run_meta(rf: Any, driver: str, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """Metadata every log carries."""
    from .config import to_table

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
        raise SystemExit(f"--trajectory: expected heights like 1.1/1.5/1.3, got {text!r}") from None
    n = len(levels)

    def target(t: float) -> float:
        k = min(int(t / duration_s * n), n - 1)
        return levels[k]

    return target


# --- commands ----------------------------------------------------------------------------------
def cmd_sim(args: argparse.Namespace) -> int:
    """hopper sim: continuous jumping on the simulated plant, as fast as possible."""
    from .progress import Progress
    from .scenario import run_jumping
    from .sim import SimOptions

    rf = load_robot_args(args)
    ctl = rf.controller
    if args.trajectory:
        target: Any = parse_trajectory(args.trajectory, args.duration)
    else:
        target = args.target if args.target is not None else ctl.target_height_m
    opts = SimOptions(actuator_limits=args.actuator_limits, rail_friction_n_s_m=args.rail_friction,
                      extra_payload_kg=args.added_mass, seed=args.seed,
                      ground="trampoline" if args.trampoline else None)
    with Progress("sim") as prog:
        res = run_jumping(rf.robot, ctl, duration_s=args.duration, options=opts, target=target,
                          progress=prog)
    folder = out_folder(args, "sim")
    meta = run_meta(rf, "sim", {"sim_options": dataclasses.asdict(opts), "command": sys.argv})
    res.save(folder, meta, title=f"hopper sim — {rf.robot.name}, limits {args.actuator_limits}")
    summary = res.summary()
    summary.update({"target": args.trajectory or target, "actuator_limits": args.actuator_limits,
                    "log": str(folder / "log.csv"), "plot": str(folder / "plot.png")})
    lines = [f"hopper sim: {rf.robot.name}, target {summary['target']} m, "
             f"limits {args.actuator_limits}, {summary['duration_s']:.1f} s simulated",
             f"  jumps            {summary['jumps']}",
             "  apex heights [m] " + " ".join(f"{h:.3f}" for h in summary["apex_heights"]),
             f"  NRMSE            {summary['nrmse']} (after {summary['nrmse_skip_jumps']} jumps)",
             f"  slip events      {len(summary['slips'])}"
             + "".join(f"\n    t={s['t']:.3f} s {s['kind']}: {s['detail']}"
                       for s in summary["slips"][:5]),
             f"  peak GRF         {summary['peak_grf']:.0f} N",
             f"  clutch slips     {summary['clutch_slips']}",
             f"  log              {summary['log']}",
             f"  plot             {summary['plot']}"]
    if res.failed:
        lines.append(f"  FAILED: {res.failed}")
    emit(args, summary, "\n".join(lines))
    return 0


def cmd_model_export_urdf(args: argparse.Namespace) -> int:
    """hopper model export-urdf."""
    from .urdf import to_urdf

    rf = load_robot_args(args)
    text = to_urdf(rf.robot)
    if args.output in (None, "-"):
        sys.stdout.write(text)
    else:
        Path(args.output).write_text(text)
        print(f"wrote {args.output}", file=sys.stderr)
    return 0


def cmd_model_show(args: argparse.Namespace) -> int:
    """hopper model show: the loaded model, its effects and derived figures."""
    from .effects import make_effects
    from .model import HopperModel

    rf = load_robot_args(args)
    m = HopperModel(rf.robot)
    effects = {e.name: e.values for e in make_effects(rf.robot.effects)}
    out = {"robot": rf.robot.name, "file": rf.path, "total_mass_kg": m.total_mass_kg,
           "leg_length_m": rf.robot.leg_length_m, "effects": effects,
           "joints": ["rail", "hip", "knee"]}
    text = "\n".join([f"{rf.robot.name} ({rf.path})",
                      f"  total mass {m.total_mass_kg:.3f} kg, leg {rf.robot.leg_length_m:.3f} m",
                      "  effects: " + ", ".join(f"{k} {v}" for k, v in effects.items())])
    emit(args, out, text)
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``hopper``."""
    p = argparse.ArgumentParser(prog="hopper", description=__doc__.splitlines()[0])
    p.add_argument("--version", action="version", version=f"hopper_rt {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    from . import runtime_cli

    runtime_cli.add_commands(sub)

    s = sub.add_parser("sim", help="continuous jumping on the simulated plant (as fast as possible)")
    add_robot_args(s)
    add_sim_args(s)
    g = s.add_mutually_exclusive_group()
    g.add_argument("--target", type=float, default=None, metavar="M", help="apex height [m]")
    g.add_argument("--trajectory", default=None, metavar="H1/H2/...",
                   help="apex heights for equal thirds of the run, e.g. 1.1/1.5/1.3")
    s.add_argument("--duration", type=float, default=12.0, metavar="S")
    s.add_argument("--trampoline", action="store_true", help="jump on the robot file's trampoline")
    s.add_argument("--seed", type=int, default=0)
    add_output_args(s, "sim")
    s.set_defaults(func=cmd_sim)

    from . import experiments

    experiments.add_commands(sub)

    from calib import cli as calib_cli

    calib_cli.add_commands(sub)

    m = sub.add_parser("model", help="robot model tools")
    msub = m.add_subparsers(dest="model_command", required=True)
    u = msub.add_parser("export-urdf", help="write a URDF of the model")
    add_robot_args(u)
    u.add_argument("-o", "--output", default=None, metavar="FILE", help="default stdout")
    u.set_defaults(func=cmd_model_export_urdf)
    sh = msub.add_parser("show", help="print the model and its effects")
    add_robot_args(sh)
    sh.add_argument("--json", action="store_true")
    sh.set_defaults(func=cmd_model_show)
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
