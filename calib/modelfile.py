"""Writing robot files: a corrected ``[effects]``, a ``[calibration]`` table, an editable copy.

Every writer edits the file's own text through ``tomlkit`` (a style-preserving TOML library):
comments, units in comments, key order and blank lines stay as the user left them; only the
values that change are rewritten, removed effects are dropped and new ones are added after the
last effect. The result is validated by the robot-file loader before it is written, and an
existing file is backed up to ``FILE.bak``.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path
from typing import Any

import tomlkit
from tomlkit.items import Comment, Item, Table, Whitespace

from hopper_rt.robots import parse_robot

__all__ = ["write_model", "replace_table", "copy_model", "effects_toml"]


def _value(v: Any) -> Any:
    """Round a float to 9 decimals for the file (inf stays inf); other values pass."""
    if isinstance(v, float) and math.isfinite(v):
        return round(v, 9)
    return v


def effects_toml(effects: dict[str, dict[str, Any]]) -> str:
    """Render the ``[effects.*]`` tables as TOML text."""
    doc = tomlkit.document()
    eff = tomlkit.table(is_super_table=True)
    for name, table in effects.items():
        t = tomlkit.table()
        for k, v in table.items():
            t.add(k, _value(v))
        eff.add(name, t)
    doc.add("effects", eff)
    return tomlkit.dumps(doc)


def _update_table(table: Table, values: dict[str, Any]) -> None:
    """Set ``values`` in ``table`` in place (the comments of kept keys stay), drop the rest."""
    for k in [k for k in table if k not in values]:
        del table[k]
    for k, v in values.items():
        if k in table and table[k] == _value(v):
            continue  # unchanged: leave the text as it is
        if k in table:
            item = table.item(k)
            new = tomlkit.item(_value(v))
            if isinstance(item, Item):  # a value, not a table split over the file
                # the comment stays in its column (units are often aligned in one)
                grow = len(new.as_string()) - len(item.as_string())
                new.trivia.comment_ws = " " * max(1, len(item.trivia.comment_ws) - grow)
                new.trivia.comment = item.trivia.comment
            table[k] = new
        else:
            table.add(k, _value(v))


def _comment_header(table: Table, text: str) -> None:
    """Add ``text`` to the comment on the table's header line (an existing comment stays)."""
    old = table.trivia.comment.lstrip("#").strip()
    table.comment(f"{old}; {text}" if old else text)


def _trailing_comments(table: Table) -> list[tuple[Any, Any]]:
    """Pop the comments and blank lines that end ``table``'s body.

    In the file they sit above the next table, and belong to it.
    """
    body = table.value.body
    tail: list[tuple[Any, Any]] = []
    while body and body[-1][0] is None and isinstance(body[-1][1], (Comment, Whitespace)):
        tail.insert(0, body.pop())
    return tail


def _write(text: str, path: str | Path) -> Path:
    """Validate ``text`` as a robot file, back up ``path`` if it exists, write it."""
    parse_robot(text, str(path))
    p = Path(path)
    if p.exists():
        shutil.copy2(p, p.with_suffix(p.suffix + ".bak"))
    p.write_text(text)
    return p


def write_model(robot_file: Any, effects: dict[str, dict[str, Any]], path: str | Path,
                note: str = "", contact: dict[str, Any] | None = None) -> Path:
    """Write ``robot_file`` with exactly ``effects`` to ``path``.

    Args:
        robot_file: the :class:`~hopper_rt.robots.RobotFile` whose text is edited.
        effects: every effect of the new file, name -> parameters.
        path: the file to write (an existing one is backed up to ``.bak``).
        note: a comment on the effects this adds or changes, e.g. who corrected them.
        contact: keys of the ``[contact]`` table to set (the fitted ``foot_radius_m``).

    Returns:
        The written path.

    """
    doc = tomlkit.parse(robot_file.text)
    for key, value in (contact or {}).items():
        if "contact" not in doc:
            doc.add("contact", tomlkit.table())
        doc["contact"][key] = _value(value)
    if "effects" not in doc:
        doc.add("effects", tomlkit.table(is_super_table=True))
    eff = doc["effects"]
    for name in [n for n in eff if n not in effects]:
        del eff[name]
    existing = list(eff)
    tail = _trailing_comments(eff[existing[-1]]) if existing else []
    added = None
    for name, values in effects.items():
        if name in eff:
            if note and any(eff[name].get(k) != _value(v) for k, v in values.items()):
                _comment_header(eff[name], f"changed: {note}")
            _update_table(eff[name], values)
            continue
        t = tomlkit.table()
        if note:
            t.add(tomlkit.comment(f"added: {note}"))
        for k, v in values.items():
            t.add(k, _value(v))
        if existing or added is not None:  # a blank line between tables, as the file has
            (added or eff[existing[-1]]).add(tomlkit.nl())
        eff.add(name, t)
        added = t
    if tail:
        (added or eff[existing[-1]]).value.body.extend(tail)
    return _write(tomlkit.dumps(doc), path)


def replace_table(path: str | Path, name: str, table: dict[str, Any]) -> Path:
    """Set the top-level ``[name]`` table of the robot file ``path`` (comments kept; backup)."""
    p = Path(path)
    doc = tomlkit.parse(p.read_text())
    if name in doc:
        _update_table(doc[name], table)
    else:
        t = tomlkit.table()
        for k, v in table.items():
            t.add(k, _value(v))
        doc.add(tomlkit.nl())
        doc.add(name, t)
    return _write(tomlkit.dumps(doc), p)


def copy_model(robot_file: Any, path: str | Path, force: bool = False) -> Path:
    """Write an editable copy of a robot file (a built-in one, or any) to ``path``.

    Raises:
        FileExistsError: ``path`` exists and ``force`` is False.

    """
    p = Path(path)
    if p.exists() and not force:
        raise FileExistsError(f"{p}: exists already (--force overwrites it, keeping {p}.bak)")
    return _write(robot_file.text, p)
