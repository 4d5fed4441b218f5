"""Access to a robot file's safety limits (the ``[safety]`` table, see :mod:`safety.config`)."""

from __future__ import annotations

from typing import Any

from safety.config import SafetyConfig

__all__ = ["load_safety"]


def load_safety(robot_file: Any) -> SafetyConfig:
    """The safety configuration of a loaded robot file."""
    return robot_file.safety if robot_file.safety is not None else SafetyConfig()
