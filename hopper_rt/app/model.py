"""``hopper model``: what is loaded, an editable copy, and the model exported for other tools."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from hopper_rt.app.common import add_json_arg, add_robot_args, emit, load_robot_args
from hopper_rt.core.errors import UsageError

__all__ = ["add_commands"]


def cmd_model_export_urdf(args: argparse.Namespace) -> int:
    """Write the URDF of the model (stdout by default)."""
    from hopper_rt.core.urdf import to_urdf

    rf = load_robot_args(args)
    text = to_urdf(rf.robot)
    to_stdout = args.output in (None, "-")
    if to_stdout and args.json:
        raise UsageError("hopper model export-urdf --json needs -o FILE (stdout carries the JSON)")
    if to_stdout:
        sys.stdout.write(text)
        return 0
    Path(args.output).write_text(text)
    emit(args, {"output": args.output, "robot": rf.robot.name, "file": rf.path,
                "bytes": len(text.encode())}, f"hopper model export-urdf: wrote {args.output}")
    return 0


def cmd_model_show(args: argparse.Namespace) -> int:
    """Print the loaded model, its effects and derived figures."""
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


def cmd_model_copy(args: argparse.Namespace) -> int:
    """Write an editable copy of a robot file (built-in name or file) to OUT.toml."""
    from hopper_rt.app.common import load_robot_named
    from hopper_rt.calib.modelfile import copy_model

    rf = load_robot_named(args.source, "hopper model copy")
    try:
        out = copy_model(rf, args.output, force=args.force)
    except FileExistsError as err:
        raise UsageError(str(err)) from None
    emit(args, {"output": str(out), "robot": rf.robot.name, "source": rf.path},
         f"hopper model copy: wrote {out} (a copy of {rf.robot.name}); edit it and pass it with "
         f"--model {out}")
    return 0


def add_commands(sub: Any) -> None:
    """Register ``hopper model export-urdf|show|copy``."""
    m = sub.add_parser("model", help="robot model tools: show, copy, export-urdf")
    msub = m.add_subparsers(dest="model_command", required=True, metavar="TOOL")
    u = msub.add_parser("export-urdf", help="write a URDF of the model")
    add_robot_args(u)
    u.add_argument("-o", "--output", default=None, metavar="FILE",
                   help="the URDF file (default stdout)")
    add_json_arg(u)
    u.set_defaults(func=cmd_model_export_urdf)
    sh = msub.add_parser("show", help="print the model and its effects")
    add_robot_args(sh)
    add_json_arg(sh)
    sh.set_defaults(func=cmd_model_show)
    cp = msub.add_parser("copy", help="write an editable copy of a robot file")
    cp.add_argument("source", metavar="ROBOT", help="a built-in robot (ghent, dfki) or a file")
    cp.add_argument("output", metavar="OUT.toml", help="the copy to write")
    cp.add_argument("--force", action="store_true",
                    help="overwrite OUT.toml if it exists (the old one is kept as OUT.toml.bak)")
    add_json_arg(cp)
    cp.set_defaults(func=cmd_model_copy)
