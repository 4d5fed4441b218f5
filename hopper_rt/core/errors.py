"""The exception tree of hopper_rt.

Every error the package raises on purpose derives from :class:`HopperError`; where a builtin
exception means the same thing, the subclass inherits it too, so ``except ValueError`` still works.
Messages carry the evidence: file, key, row, column, joint, value, limit.
"""

from __future__ import annotations

__all__ = [
    "HopperError",
    "ModelFileError",
    "LogFormatError",
    "SimulationError",
    "CalibrationError",
    "HopperWarning",
    "LogFormatWarning",
    "SafetyTrip",
    "UsageError",
    "OptionError",
    "MissingDependencyError",
]


class HopperError(Exception):
    """Root of every error raised by hopper_rt."""


class ModelFileError(HopperError, ValueError):
    """A robot/model TOML file is malformed: names the file and the key."""

    def __init__(self, path: str, key: str, message: str) -> None:
        self.path = path
        self.key = key
        super().__init__(f"{path}: key '{key}': {message}")


class LogFormatError(HopperError, ValueError):
    """A log or interchange CSV is malformed: names the file, row and column where known."""

    def __init__(self, path: str, message: str, *, row: int | None = None,
                 column: str | None = None) -> None:
        self.path = path
        self.row = row
        self.column = column
        where = path
        if row is not None:
            where += f", row {row}"
        if column is not None:
            where += f", column '{column}'"
        super().__init__(f"{where}: {message}")


class SimulationError(HopperError, RuntimeError):
    """The simulator reached a state it cannot integrate (non-finite state, singular contact)."""


class CalibrationError(HopperError, ValueError):
    """The model-vs-measurement analysis cannot proceed with the given data."""


class HopperWarning(UserWarning):
    """Root of the warnings hopper_rt gives.

    The command line prints them as ``hopper: warning: ...``.
    """


class LogFormatWarning(HopperWarning):
    """A log or interchange CSV is readable but suspicious (an unknown column, a likely typo)."""


class SafetyTrip(HopperError, RuntimeError):
    """A procedure stopped (or refused to start) because the safety supervisor latched."""


class UsageError(HopperError, ValueError):
    """A command-line value is invalid or options do not fit together: names the option."""


class OptionError(HopperError, ValueError):
    """An option of a library call is outside its allowed values: names it, the value, the choices.

    The command line's own options fail as :class:`UsageError`; this is the same mistake made
    through the library (or a sweep spec's run option).
    """


class MissingDependencyError(HopperError, ModuleNotFoundError):
    """An optional package a command needs is not installed: names the ``pip install`` line."""
