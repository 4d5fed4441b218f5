"""Replay of recorded raw CAN traffic (``can.Logger`` ``.blf`` / candump ``.log``).

The servos' reply frames are decoded with the same protocol code as the live driver (the
``moteus`` package's register parser, or :mod:`drivers.mit`) and converted at this edge the same
way; one measurement is emitted per tick, i.e. once both servos have answered.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import can
from hopper_rt.drivers import mit
from hopper_rt.drivers.base import Driver, DriverError
from moteus import protocol

from hopper_rt.core.types import Command, Measurement

__all__ = ["CanReplayDriver", "decode_ticks"]

TWO_PI = 2.0 * math.pi


def decode_ticks(path: str | Path, protocol_name: str = "moteus",
                 servo_ids: tuple[int, int] = (1, 2),
                 joint_ratio: tuple[float, float] = (1.0, 1.0)) -> list[dict[str, Any]]:
    """The recorded replies as per-tick samples (q, dq, tau of hip and knee, mode, time)."""
    ticks: list[dict[str, Any]] = []
    cur: dict[int, tuple[float, float, float, int]] = {}
    R = protocol.Register
    for msg in can.LogReader(str(path)):
        data = bytes(msg.data)
        if protocol_name == "mit":
            if len(data) != 6 or data[0] not in servo_ids:
                continue  # commands are 8 bytes
            j = servo_ids.index(data[0])
            r = mit.parse_reply(data, mit.AK80_6)
            cur[j] = (r["p"] / joint_ratio[j], r["v"] / joint_ratio[j], r["t"] * joint_ratio[j], 0)
        else:
            src = (msg.arbitration_id >> 8) & 0x7F
            if src not in servo_ids or msg.arbitration_id & 0x7F != 0:
                continue  # not a reply to us
            resp = protocol.parse_registers(data).response
            if R.POSITION not in resp:
                continue
            j = servo_ids.index(src)
            cur[j] = (float(resp[R.POSITION]) * TWO_PI / joint_ratio[j],
                      float(resp[R.VELOCITY]) * TWO_PI / joint_ratio[j],
                      float(resp[R.TORQUE]) * joint_ratio[j], int(resp.get(R.MODE, 0)))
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
                 joint_ratio: tuple[float, float] = (1.0, 1.0), **_: Any) -> None:
        super().__init__()
        self.ticks = decode_ticks(path, protocol, servo_ids, joint_ratio)
        self.i = 0
        self.commands: list[tuple[float, float]] = []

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
            m.q[j], m.dq[j], m.tau_nm[j], mode = tk[key]
        m.contact, m.q_rail_m, m.fault = False, math.nan, ""
        return m

    def _write(self, command: Command) -> None:
        if self.i < len(self.ticks):
            self.commands.append((float(command.tau_nm[0]), float(command.tau_nm[1])))
            self.i += 1
