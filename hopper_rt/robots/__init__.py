"""The robot files: the built-in TOML files in this folder and the loader of any robot file.

A robot file has three parts: the physical description (:class:`~hopper_rt.core.robot.RobotConfig`),
the controller's parameters (``[controller]``, :class:`~hopper_rt.control.config.ControllerConfig`)
and the safety limits of each bring-up stage (``[safety.*]``,
:class:`~hopper_rt.safety.config.SafetyConfig`). Loading is strict: an unknown key, a missing key
or an out-of-range value raises :class:`~hopper_rt.core.errors.ModelFileError` naming the file and
the dotted key.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from hopper_rt.control.config import ControllerConfig
from hopper_rt.core.config import from_table
from hopper_rt.core.errors import ModelFileError
from hopper_rt.core.robot import RobotConfig
from hopper_rt.safety.config import SafetyConfig

__all__ = ["RobotFile", "load_robot", "parse_robot", "builtin_robots"]


@dataclass(frozen=True)
class RobotFile:
    """A whole robot file: the robot, the controller parameters, and where it came from."""

    robot: RobotConfig
    controller: ControllerConfig
    path: str
    text: str
    safety: SafetyConfig


def _split_sections(data: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any],
                                                   dict[str, Any]]:
    data = dict(data)
    controller = data.pop("controller", {})
    safety = data.pop("safety", {})
    return data, controller, safety


def load_robot(name: str | None = None, path: str | Path | None = None) -> RobotFile:
    """Load a built-in robot by ``name`` or a robot file by ``path``.

    Raises:
        ModelFileError: the file is malformed or not text (the message names file and key), or
            a safety limit is outside the robot's ratings.
        FileNotFoundError: no such file or built-in robot.
    """
    if (name is None) == (path is None):
        raise ValueError("give exactly one of name= or path=")
    if name is not None:
        names = builtin_robots()
        if name not in names:
            raise ModelFileError(f"<built-in robots {names}>", "name",
                                 f"no built-in robot '{name}'")
        ref = resources.files("hopper_rt.robots") / f"{name}.toml"
        text = ref.read_text(encoding="utf-8")
        where = f"hopper_rt/robots/{name}.toml"
    else:
        where = str(path)
        raw = Path(path).read_bytes()  # type: ignore[arg-type]
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as err:
            raise ModelFileError(where, "<file>", f"not a UTF-8 text file (byte {err.start}: "
                                 f"{raw[err.start:err.start + 1]!r}); a robot file is TOML "
                                 "text") from None
    return parse_robot(text, where)


def parse_robot(text: str, where: str) -> RobotFile:
    """Parse robot-file text; ``where`` names it in error messages."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ModelFileError(where, "<syntax>", str(err)) from err

    robot_table, controller_table, safety_table = _split_sections(data)
    robot = from_table(RobotConfig, robot_table, where)
    controller = from_table(ControllerConfig, controller_table, where, "controller")
    if not safety_table:
        raise ModelFileError(where, "safety", "missing required tables [safety.dummy], "
                             "[safety.one_actuator], [safety.hanging], [safety.ground] (the "
                             "limits of each bring-up stage; copy them from a built-in robot "
                             "file and set them for this robot)")
    safety = from_table(SafetyConfig, safety_table, where, "safety")
    safety.check_ratings(robot, where)
    return RobotFile(robot=robot, controller=controller, path=where, text=text, safety=safety)


def builtin_robots() -> list[str]:
    """Names of the built-in robot files."""
    folder = resources.files("hopper_rt.robots")
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))
