"""Replay of recorded raw CAN traffic (``can.Logger`` ``.blf`` / candump ``.log``).

The servos' reply frames are decoded with the same protocol code as the live driver
(:mod:`hopper_rt.drivers.moteus_frames` or :mod:`hopper_rt.drivers.mit`) and converted at this
edge the same way (:func:`hopper_rt.drivers.can.to_joint`); one measurement is emitted per tick,
i.e. once both servos have answered.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from hopper_rt.core.types import Command, Measurement
from hopper_rt.drivers.base import Driver, DriverError
from hopper_rt.drivers.can import make_protocol, to_joint
from hopper_rt.drivers.mit import MalformedReply

__all__ = ["CanReplayDriver", "decode_ticks", "RAW_CAN_SUFFIXES"]

RAW_CAN_SUFFIXES = (".blf", ".log", ".asc")
"""Files ``can.LogReader`` reads: recorded raw traffic rather than a log of ours."""


def decode_ticks(path: str | Path, protocol_name: str = "moteus",
                 servo_ids: tuple[int, int] = (1, 2),
                 joint_ratio: tuple[float, float] = (1.0, 1.0)) -> list[dict[str, Any]]:
    """Return the recorded replies as per-tick samples (q, dq, tau of hip and knee, time)."""
    import can

    proto = make_protocol(protocol_name, servo_ids)
    ticks: list[dict[str, Any]] = []
    cur: dict[int, tuple[float, float, float]] = {}
    for msg in can.LogReader(str(path)):
        try:
            r = proto.decode(msg.arbitration_id, bytes(msg.data))
        except MalformedReply:
            continue
        if r is None:
            continue
        cur[r.joint] = to_joint(r, joint_ratio)
        if len(cur) == 2:
            ticks.append({"t": float(msg.timestamp), "hip": cur[0], "knee": cur[1]})
            cur = {}
    if not ticks:
        raise DriverError(f"{path}: no servo replies decoded (protocol {protocol_name}, "
                          f"ids {servo_ids})")
    return ticks


class CanReplayDriver(Driver):
    """A recorded CAN log as a driver (one tick per pair of replies)."""

    name = "can-replay"

    def __init__(self, path: str | Path, protocol: str = "moteus",
                 servo_ids: tuple[int, int] = (1, 2),
                 joint_ratio: tuple[float, float] = (1.0, 1.0)) -> None:
        super().__init__()
        self.ticks = decode_ticks(path, protocol, servo_ids, joint_ratio)
        self.i = 0
        self.commands: list[tuple[float, float]] = []

    @classmethod
    def from_args(cls, args: argparse.Namespace, robot_file: Any, limits: Any
                  ) -> CanReplayDriver:
        """``--log traffic.blf`` with the CAN options' protocol and servo ids."""
        return cls(args.log, protocol=args.can_protocol, servo_ids=tuple(args.servo_ids))

    def ticks_available(self) -> int:
        """One tick per pair of recorded replies."""
        return len(self.ticks)

    @property
    def done(self) -> bool:
        """All ticks were replayed."""
        return self.i >= len(self.ticks)

    def _open(self) -> None:
        self.i = 0

    def _read_into(self, m: Measurement) -> Measurement:
        k = min(self.i, len(self.ticks) - 1)
        tk = self.ticks[k]
        t0 = self.ticks[0]["t"]
        m.t_s, m.seq = tk["t"] - t0, k
        for j, key in enumerate(("hip", "knee")):
            m.q[j], m.dq[j], m.tau_nm[j] = tk[key]
        m.contact, m.q_rail_m, m.fault = False, math.nan, ""
        return m

    def _write(self, command: Command) -> None:
        if self.i < len(self.ticks):
            self.commands.append((float(command.tau_nm[0]), float(command.tau_nm[1])))
            self.i += 1
