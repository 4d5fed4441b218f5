"""Writing a corrected robot file: the original text with its ``[effects]`` replaced."""

from __future__ import annotations

import math
import re
import shutil
from pathlib import Path
from typing import Any

from hopper_rt.robots import parse_robot

__all__ = ["write_model", "effects_toml"]


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "inf" if math.isinf(v) else repr(round(v, 9))
    if isinstance(v, str):
        return f'"{v}"'
    return str(v)


def effects_toml(effects: dict[str, dict[str, Any]]) -> str:
    """The ``[effects.*]`` tables."""
    out = []
    for name, table in effects.items():
        out.append(f"[effects.{name}]")
        out.extend(f"{k} = {_value(v)}" for k, v in table.items())
        out.append("")
    return "\n".join(out)


def _set_keys(text: str, table: str, values: dict[str, Any]) -> str:
    """``text`` with ``key = value`` set in its top-level ``[table]`` (replaced or appended)."""
    lines = text.splitlines()
    start = next((i for i, ln in enumerate(lines) if re.match(rf"^\s*\[{table}\]\s*$", ln)),
                 None)
    if start is None:
        return text.rstrip() + f"\n\n[{table}]\n" + "\n".join(
            f"{k} = {_value(v)}" for k, v in values.items()) + "\n"
    end = next((i for i in range(start + 1, len(lines)) if re.match(r"^\s*\[", lines[i])),
               len(lines))
    todo = dict(values)
    for i in range(start + 1, end):
        m = re.match(r"^\s*([A-Za-z0-9_]+)\s*=", lines[i])
        if m and m.group(1) in todo:
            lines[i] = f"{m.group(1)} = {_value(todo.pop(m.group(1)))}"
    last = end
    while last > start + 1 and not lines[last - 1].strip():
        last -= 1
    lines[last:last] = [f"{k} = {_value(v)}" for k, v in todo.items()]
    return "\n".join(lines)


def write_model(robot_file: Any, effects: dict[str, dict[str, Any]], path: str | Path,
                note: str = "", contact: dict[str, Any] | None = None) -> Path:
    """Write ``robot_file`` with ``effects`` to ``path`` (an existing file is backed up).

    ``contact``: keys of the ``[contact]`` table to set (the fitted ``foot_radius_m``).
    """
    text = robot_file.text
    if contact:
        text = _set_keys(text, "contact", contact)
    # drop the old effects tables (from an [effects.X] header to the next other header)
    lines = text.splitlines()
    kept, skipping = [], False
    for line in lines:
        header = re.match(r"^\s*\[([^\]]+)\]", line)
        if header:
            skipping = header.group(1).strip().startswith("effects")
        if not skipping:
            kept.append(line)
    body = "\n".join(kept).rstrip()
    # insert the effects before [controller] (or at the end)
    m = re.search(r"^\s*\[controller", body, flags=re.M)
    block = (f"# Effects {note}\n" if note else "") + effects_toml(effects)
    new = body[:m.start()] + block + "\n" + body[m.start():] if m else body + "\n\n" + block
    parse_robot(new, str(path))  # validate before writing
    p = Path(path)
    if p.exists():
        shutil.copy2(p, p.with_suffix(p.suffix + ".bak"))
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(new + "\n")
    return p


def replace_table(path: str | Path, name: str, table: dict[str, Any]) -> Path:
    """Replace (or add) the top-level ``[name]`` table of a robot file, keeping a backup."""
    p = Path(path)
    text = p.read_text()
    lines = text.splitlines()
    kept, skipping = [], False
    for line in lines:
        header = re.match(r"^\s*\[([^\]]+)\]", line)
        if header:
            skipping = header.group(1).strip() == name
        if not skipping:
            kept.append(line)
    body = "\n".join(kept).rstrip()
    block = f"[{name}]\n" + "\n".join(f"{k} = {_value(v)}" for k, v in table.items()) + "\n"
    m = re.search(r"^\s*\[(effects|controller|safety)", body, flags=re.M)
    new = body[:m.start()] + block + "\n" + body[m.start():] if m else body + "\n\n" + block
    parse_robot(new, str(p))  # validate before writing
    shutil.copy2(p, p.with_suffix(p.suffix + ".bak"))
    p.write_text(new + "\n")
    return p
