"""``hopper log export``: a log as CSV, Parquet or MCAP, every channel kept.

CSV and Parquet carry the interchange columns first (``t``, the positions, the velocities,
differentiated when the log has none, the measured and commanded torques, ``contact``), then
every other channel of the log in its own order (``tau_out_*``, ``phase``, the estimator, the
safety channels ``safety_latched``, ``trip_code``, ``seq``, and the timing columns
``lateness_us``, ``compute_us``, ``driver_us``, ...). Optional interchange columns the log never
measured (``q_rail`` without a rail encoder) are left out, so the exported CSV reads back as an
interchange CSV. MCAP (for Foxglove, :mod:`hopper_rt.logs.mcap`) gets every channel too.

Exporting is also how a log is recovered after a crash: ``log.bin`` holds every committed row.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from hopper_rt.core.errors import MissingDependencyError, UsageError
from hopper_rt.logs.store import (
    INTERCHANGE_OPTIONAL,
    LogData,
    read_log,
    write_interchange_csv,
)

__all__ = ["export_log", "export_columns", "EXPORT_FORMATS"]

EXPORT_FORMATS = ("csv", "parquet", "mcap")

_INTERCHANGE_ORDER = ("t", "q_rail", "q_hip", "q_knee", "dq_rail", "dq_hip", "dq_knee",
                      "tau_hip", "tau_knee", "tau_cmd_hip", "tau_cmd_knee", "contact")


def export_columns(log: LogData) -> dict[str, np.ndarray]:
    """Every channel of ``log``, the interchange columns first (SI units).

    Velocities the log does not carry are differentiated from the positions (as every reader of
    the log sees them); optional interchange columns that were never measured are dropped.
    """
    measured = {"t": log.t, "q_rail": log.q[:, 0], "q_hip": log.q[:, 1], "q_knee": log.q[:, 2],
                "dq_rail": log.dq[:, 0], "dq_hip": log.dq[:, 1], "dq_knee": log.dq[:, 2],
                "tau_hip": log.tau[:, 0], "tau_knee": log.tau[:, 1]}
    cols: dict[str, np.ndarray] = {}
    for name in _INTERCHANGE_ORDER:
        x = measured.get(name, log.columns.get(name))
        if x is None:
            continue
        if name in INTERCHANGE_OPTIONAL and not np.any(np.isfinite(x)):
            continue  # never measured (no rail encoder): an all-NaN column would not read back
        cols[name] = np.asarray(x, dtype=float)
    for name, x in log.columns.items():
        if name not in cols and name not in _INTERCHANGE_ORDER:
            cols[name] = np.asarray(x, dtype=float)
    return cols


def _default_target(path: str, to: str) -> Path:
    src = Path(path)
    if src.name in ("log.bin", "log.csv"):
        src = src.parent
    base = src / "export" if src.is_dir() else src.with_suffix("")
    return base.with_name(base.name + "." + to)


def export_log(path: str | Path | LogData, to: str, output: str | Path | None = None,
               progress: Any = None) -> Path:
    """Export a log (folder, ``log.csv``, interchange CSV, or one read already) to ``to``.

    Args:
        path: the log, or its :class:`~hopper_rt.logs.store.LogData`.
        to: ``csv``, ``parquet`` or ``mcap``.
        output: the file to write (default ``LOG/export.<to>`` for a log folder, else the
            source with the new suffix).
        progress: called with the fraction done (MCAP).

    Returns:
        The written file.

    Raises:
        UsageError: an unknown format.
        MissingDependencyError: ``pyarrow`` (Parquet) or ``mcap`` is not installed.

    """
    if to not in EXPORT_FORMATS:
        raise UsageError(f"unknown export format '{to}' (one of {', '.join(EXPORT_FORMATS)})")
    log = path if isinstance(path, LogData) else read_log(path)
    cols = export_columns(log)
    target = Path(output) if output else _default_target(log.path, to)
    if to == "mcap":
        from hopper_rt.logs.mcap import write_mcap

        return write_mcap(target, cols, log.meta, progress=progress)
    if to == "csv":
        return write_interchange_csv(target, cols)
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ModuleNotFoundError as err:
        raise MissingDependencyError("Parquet export needs pyarrow: pip install pyarrow") from err
    pq.write_table(pa.table({k: pa.array(v) for k, v in cols.items()}), target)
    return target
