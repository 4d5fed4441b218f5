"""Replay driver: feeds a recorded log's measurements through the tick pipeline.

Reads our logs and the interchange CSV (:func:`hopper_rt.logs.read_log`). Values are passed
through as recorded, NaN and jumps included: they are measurements, and the safety layer must
see them. Commands written are recorded for comparison with the logged ones.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from hopper_rt.logs import LogData, read_log
from hopper_rt.types import Command, Measurement

from .base import Driver, DriverError

__all__ = ["ReplayDriver"]


class ReplayDriver(Driver):
    """Replays ``path`` one row per tick; :attr:`done` after the last row.

    Args:
        path: a log folder, ``log.csv`` or interchange CSV.
        log: an already read log (instead of ``path``).
    """

    name = "replay"

    def __init__(self, path: str | Path | None = None, log: LogData | None = None) -> None:
        super().__init__()
        if log is None:
            if path is None:
                raise DriverError("replay driver needs a log")
            log = read_log(path)
        self.log = log
        self.i = 0
        n = len(log)
        self.commands = np.full((n, 2), math.nan)
        c = log.columns
        self._contact = c["contact"] if "contact" in c else np.zeros(n)
        self._seq = c["seq"].astype(np.int64) if "seq" in c else np.arange(n)
        self._rail = log.q[:, 0]
        # our logs carry the sample's own time stamp next to the tick time
        self._t = c["t_meas"] if "t_meas" in c else log.t

    @property
    def done(self) -> bool:
        """All rows were replayed."""
        return self.i >= len(self.log)

    def _open(self) -> None:
        self.i = 0

    def _read_into(self, m: Measurement) -> Measurement:
        i = min(self.i, len(self.log) - 1)
        lg = self.log
        m.t_s = float(self._t[i])
        m.seq = int(self._seq[i])
        m.q[0] = lg.q[i, 1]
        m.q[1] = lg.q[i, 2]
        m.dq[0] = lg.dq[i, 1]
        m.dq[1] = lg.dq[i, 2]
        m.tau_nm[0] = lg.tau[i, 0]
        m.tau_nm[1] = lg.tau[i, 1]
        m.contact = bool(self._contact[i] > 0.5)
        m.q_rail_m = float(self._rail[i])
        m.fault = ""
        return m

    def _write(self, command: Command) -> None:
        if self.i < len(self.log):
            self.commands[self.i] = command.tau_nm if command.enable else 0.0
            self.i += 1
