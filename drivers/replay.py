"""Replay driver: feeds a recorded log's measurements through the tick pipeline.

Reads our logs and the interchange CSV (:func:`hopper_rt.logs.store.read_log`); an interchange
CSV must be sampled at the control period (:func:`hopper_rt.logs.store.check_sample_times`), or
be resampled onto it explicitly. Values are passed through as recorded, NaN and jumps included:
they are measurements, and the safety layer must see them. Commands written are recorded for
comparison with the logged ones.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

import numpy as np

from hopper_rt.core.types import Command, Measurement
from hopper_rt.drivers.base import Driver, DriverError
from hopper_rt.logs.store import LogData, check_sample_times, read_log, resample_log

__all__ = ["ReplayDriver"]


class ReplayDriver(Driver):
    """Replays ``path`` one row per tick; :attr:`done` after the last row.

    Args:
        path: a log folder, ``log.csv`` or interchange CSV.
        log: an already read log (instead of ``path``).
        period_s: the control period the rows must be sampled at (an interchange CSV is
            checked; our own logs carry their missed slots as gaps of the tick time).
        resample: resample an interchange CSV onto ``period_s`` instead of refusing another
            sample rate, gaps or uneven steps.

    """

    name = "replay"

    def __init__(self, path: str | Path | None = None, log: LogData | None = None,
                 period_s: float = 1e-3, resample: bool = False) -> None:
        super().__init__()
        if log is None:
            if path is None:
                raise DriverError("replay driver needs a log")
            log = read_log(path)
        if resample:
            log = resample_log(log, period_s)
        elif not log.meta.get("columns"):  # an interchange CSV, not one of our logs
            check_sample_times(log, period_s)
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
        # one row a tick, read as plain floats: t, seq, q(2), dq(2), tau(2), contact, q_rail
        self._rows = np.column_stack([self._t, self._seq, log.q[:, 1], log.q[:, 2],
                                      log.dq[:, 1], log.dq[:, 2], log.tau[:, 0], log.tau[:, 1],
                                      self._contact, self._rail])

    @classmethod
    def from_args(cls, args: argparse.Namespace, robot_file: Any, limits: Any) -> Driver:
        """Return the recorded log of ``--log``.

        Recorded CAN traffic replays through the CAN protocol decoders.
        """
        from hopper_rt.drivers.can_replay import RAW_CAN_SUFFIXES, CanReplayDriver

        if not args.log:
            raise DriverError("the replay driver needs --log LOG")
        if Path(args.log).suffix in RAW_CAN_SUFFIXES:
            return CanReplayDriver.from_args(args, robot_file, limits)
        return cls(args.log, period_s=args.period, resample=args.resample)

    def ticks_available(self) -> int:
        """One tick per row."""
        return len(self.log)

    @property
    def done(self) -> bool:
        """All rows were replayed."""
        return self.i >= len(self.log)

    def _open(self) -> None:
        self.i = 0

    def _read_into(self, m: Measurement) -> Measurement:
        i = min(self.i, len(self.log) - 1)
        t, seq, q0, q1, v0, v1, t0, t1, contact, rail = self._rows[i].tolist()
        m.t_s = t
        m.seq = int(seq)
        m.q[0], m.q[1] = q0, q1
        m.dq[0], m.dq[1] = v0, v1
        m.tau_nm[0], m.tau_nm[1] = t0, t1
        m.contact = contact > 0.5
        m.q_rail_m = rail
        m.fault = ""
        return m

    def _write(self, command: Command) -> None:
        if self.i < len(self.log):
            self.commands[self.i] = command.tau_nm if command.enable else 0.0
            self.i += 1
