"""``hopper model``: what is loaded, and the model exported for other tools."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from hopper_rt.app.common import add_robot_args, emit, load_robot_args

__all__ = ["add_commands"]


def cmd_model_export_urdf(args: argparse.Namespace) -> int:
    """hopper model export-urdf."""
    from hopper_rt.core.urdf import to_urdf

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
    from hopper_rt.core.model import HopperModel

    rf = load_robot_args(args)
    m = HopperModel(rf.robot)
    effects = {e.name: e.values for e in rf.robot.effects}
    out = {"robot": rf.robot.name, "file": rf.path, "total_mass_kg": m.total_mass_kg,
           "leg_length_m": rf.robot.leg_length_m, "effects": effects,
           "joints": ["rail", "hip", "knee"]}
    text = "\n".join([f"{rf.robot.name} ({rf.path})",
                      f"  total mass {m.total_mass_kg:.3f} kg, leg {rf.robot.leg_length_m:.3f} m",
                      "  effects: " + ", ".join(f"{k} {v}" for k, v in effects.items())])
    emit(args, out, text)
    return 0


def add_commands(sub: Any) -> None:
    """Register ``hopper model export-urdf|show``."""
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
