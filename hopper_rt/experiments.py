"""The thesis's simulation experiments as commands (filled in by the controller work)."""

from __future__ import annotations

from typing import Any

__all__ = ["add_commands"]


def add_commands(sub: Any) -> None:
    """Register ``hopper experiment ...``."""
