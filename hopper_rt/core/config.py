"""Strict loading of frozen dataclasses from TOML tables.

Every configuration object of hopper_rt (robot, controller, safety limits) is a frozen dataclass.
:func:`from_table` builds one from a parsed TOML table and refuses unknown keys, missing required
keys, wrong types and values outside the range declared in the field's metadata. Errors name the
file and the dotted key; nothing falls back silently to a default.

Field metadata understood here:

- ``min`` / ``max``: inclusive bounds; ``gt`` / ``lt``: exclusive bounds;
- ``choices``: the allowed strings;
- ``unit``: documentation only (shown in error messages).

A field whose type has a ``parse_table(value, path, key)`` classmethod and a ``to_table()``
method (the effect set) parses and writes its own table.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from typing import Any, TypeVar

from hopper_rt.core.errors import ModelFileError

__all__ = ["from_table", "to_table", "field"]

T = TypeVar("T")


def field(default: Any = dataclasses.MISSING, *, unit: str = "", min: float | None = None,
          max: float | None = None, gt: float | None = None, lt: float | None = None,
          choices: tuple[str, ...] | None = None, default_factory: Any = dataclasses.MISSING,
          doc: str = "") -> Any:
    """A dataclass field with validation metadata (see the module docstring)."""
    meta = {"unit": unit, "min": min, "max": max, "gt": gt, "lt": lt, "choices": choices,
            "doc": doc}
    if default_factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _check_number(value: Any, path: str, key: str, meta: dict[str, Any]) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ModelFileError(path, key, f"expected a number, got {value!r}")
    x = float(value)
    unit = f" {meta['unit']}" if meta.get("unit") else ""
    if not math.isfinite(x):
        raise ModelFileError(path, key, f"value {x} is not finite")
    if meta.get("min") is not None and x < meta["min"]:
        raise ModelFileError(path, key, f"value {x}{unit} is below the minimum {meta['min']}{unit}")
    if meta.get("max") is not None and x > meta["max"]:
        raise ModelFileError(path, key, f"value {x}{unit} is above the maximum {meta['max']}{unit}")
    if meta.get("gt") is not None and not x > meta["gt"]:
        raise ModelFileError(path, key, f"value {x}{unit} must be greater than {meta['gt']}{unit}")
    if meta.get("lt") is not None and not x < meta["lt"]:
        raise ModelFileError(path, key, f"value {x}{unit} must be less than {meta['lt']}{unit}")
    return x


def _convert(tp: Any, value: Any, path: str, key: str, meta: dict[str, Any]) -> Any:
    origin = typing.get_origin(tp)
    if isinstance(tp, type) and hasattr(tp, "parse_table"):  # a type that parses its own table
        return tp.parse_table(value, path, key)
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ModelFileError(path, key, f"expected a table, got {value!r}")
        return from_table(tp, value, path, key)
    if tp is float:
        return _check_number(value, path, key, meta)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ModelFileError(path, key, f"expected an integer, got {value!r}")
        _check_number(value, path, key, meta)
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ModelFileError(path, key, f"expected true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ModelFileError(path, key, f"expected a string, got {value!r}")
        if meta.get("choices") and value not in meta["choices"]:
            raise ModelFileError(path, key, f"'{value}' is not one of {list(meta['choices'])}")
        return value
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, list):
            raise ModelFileError(path, key, f"expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, path, f"{key}[{i}]", meta)
                         for i, v in enumerate(value))
        if len(value) != len(args):
            raise ModelFileError(path, key, f"expected {len(args)} values, got {len(value)}")
        return tuple(_convert(a, v, path, f"{key}[{i}]", meta)
                     for i, (a, v) in enumerate(zip(args, value, strict=True)))
    if origin in (typing.Union, types.UnionType):
        members = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return None
        return _convert(members[0], value, path, key, meta)
    if origin is dict or tp is dict:
        if not isinstance(value, dict):
            raise ModelFileError(path, key, f"expected a table, got {value!r}")
        return dict(value)
    raise TypeError(f"config type {tp!r} of key {key} is not supported")  # programming error


def from_table(cls: type[T], table: dict[str, Any], path: str, prefix: str = "") -> T:
    """Build the frozen dataclass ``cls`` from a TOML table, strictly.

    Args:
        cls: the dataclass type.
        table: the parsed TOML table.
        path: the file the table came from (for error messages).
        prefix: the dotted key of ``table`` inside the file ("" at the top).

    Raises:
        ModelFileError: unknown key, missing key, wrong type or value out of range.

    """
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]

    def dotted(key: str) -> str:
        return f"{prefix}.{key}" if prefix else key

    for key in table:
        if key not in fields:
            raise ModelFileError(path, dotted(key),
                                 f"unknown key; valid keys here are {sorted(fields)}")
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        if name not in table:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ModelFileError(path, dotted(name), "missing required key")
            continue
        kwargs[name] = _convert(hints[name], table[name], path, dotted(name), dict(f.metadata))
    try:
        return cls(**kwargs)
    except ModelFileError:
        raise
    except ValueError as err:
        raise ModelFileError(path, prefix or "<top>", str(err)) from err


def to_table(obj: Any) -> Any:
    """The inverse of :func:`from_table`: a TOML-ready nested dict."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_table(getattr(obj, f.name)) for f in dataclasses.fields(obj)
                if getattr(obj, f.name) is not None}
    if hasattr(obj, "parse_table"):
        return obj.to_table()
    if isinstance(obj, tuple):
        return [to_table(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_table(v) for k, v in obj.items()}
    return obj
