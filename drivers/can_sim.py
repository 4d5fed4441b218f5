"""Simulated moteus servos on a python-can bus: the real protocol, a simulated plant.

A thread listens on the bus (the python-can ``virtual`` interface in tests), parses each
command frame with ``moteus.protocol.parse_registers``, applies the feed-forward torques to the
hopper simulator once both servos have their command for the tick, and answers every query with
a reply frame written with the ``moteus`` package's register writer (the registers and
resolutions the query asked for). Servo-side watchdog: no command within ``watchdog_timeout`` ->
mode 11 (timeout), zero torque. Fault injection: a silent servo, fault mode, malformed replies.
"""

from __future__ import annotations

import io
import math
import threading
import time
from typing import Any

import can
import numpy as np
from moteus import protocol

__all__ = ["SimServos"]

R = protocol.Register
TWO_PI = 2.0 * math.pi


def make_reply(query: list[tuple[int, int]], values: dict[int, float]) -> bytes:
    """A reply frame for ``query`` (register, resolution) with ``values`` (moteus units)."""
    buf = io.BytesIO()
    w = protocol.Writer(buf)
    writers = {R.MODE: w.write_int, R.POSITION: w.write_position, R.VELOCITY: w.write_velocity,
               R.TORQUE: w.write_torque, R.VOLTAGE: w.write_voltage,
               R.TEMPERATURE: w.write_temperature, R.FAULT: w.write_int}
    i = 0
    while i < len(query):
        reg, res = query[i]
        k = i
        while (k + 1 < len(query) and query[k + 1][1] == res and query[k + 1][0] ==
               query[k][0] + 1 and k - i < 2):
            k += 1
        count = k - i + 1
        w.write_int8(0x20 | (res << 2) | count)  # RESPONSE subframe: type and count
        w.write_varuint(reg)
        for r, _ in query[i:k + 1]:
            writers.get(r, w.write_int)(values.get(r, 0.0), res)
        i = k + 1
    return buf.getvalue()


class SimServos:
    """Two simulated servos (hip, knee) with the hopper plant behind them.

    Args:
        bus_kwargs: arguments of ``can.Bus`` for the servos' side.
        sim: a :class:`hopper_rt.sim.Simulator` (its joints are the servos' outputs).
        servo_ids: CAN ids of hip and knee.
        joint_ratio: joint turns per servo-output turn.

    """

    def __init__(self, bus_kwargs: dict[str, Any], sim: Any, servo_ids: tuple[int, int] = (1, 2),
                 joint_ratio: tuple[float, float] = (1.0, 1.0),
                 can_protocol: str = "moteus") -> None:
        self.protocol = can_protocol
        self.bus = can.Bus(**bus_kwargs)
        self.sim = sim
        self.ids = servo_ids
        self.ratio = joint_ratio
        self.torque = np.zeros(2)
        self.have = [False, False]
        self.last_cmd_t = [time.monotonic(), time.monotonic()]
        self.watchdog = [0.05, 0.05]
        self.mode = [int(protocol.Mode.STOPPED)] * 2
        self.silent: set[int] = set()
        self.fault: dict[int, int] = {}
        self.malformed: set[int] = set()
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.frames = 0

    def start(self) -> SimServos:
        """Start listening."""
        self.thread.start()
        return self

    def stop(self) -> None:
        """Stop and release the bus."""
        self._stop.set()
        self.thread.join(timeout=2)
        self.bus.shutdown()

    def _values(self, j: int) -> dict[int, float]:
        m = self.sim.measurement
        return {R.MODE: self.mode[j], R.POSITION: m.q[j] * self.ratio[j] / TWO_PI,
                R.VELOCITY: m.dq[j] * self.ratio[j] / TWO_PI,
                R.TORQUE: self.torque[j] / self.ratio[j], R.VOLTAGE: 24.0,
                R.TEMPERATURE: 30.0, R.FAULT: self.fault.get(self.ids[j], 0)}

    def _handle_mit(self, msg: Any) -> None:
        from hopper_rt.drivers import mit

        if msg.arbitration_id not in self.ids:
            return
        j = self.ids.index(msg.arbitration_id)
        data = bytes(msg.data)
        if data[:7] == b"\xff" * 7:  # special frames: motor mode on/off, zero
            self.mode[j] = int(protocol.Mode.POSITION) if data[7] == mit.Special.ENTER_MOTOR_MODE \
                else int(protocol.Mode.STOPPED)
        else:
            cmd = mit.parse_command(data, mit.AK80_6)
            self.torque[j] = cmd["t"] * self.ratio[j] if self.mode[j] else 0.0
            self.have[j] = True
            if all(self.have):
                self.sim.step(self.torque.copy())
                self.have = [False, False]
        if self.ids[j] in self.silent:
            return
        m = self.sim.measurement
        reply = mit.make_reply(self.ids[j], m.q[j] * self.ratio[j], m.dq[j] * self.ratio[j],
                               self.torque[j] / self.ratio[j], mit.AK80_6)
        if self.ids[j] in self.malformed:
            reply = reply[:3]
        self.bus.send(can.Message(arbitration_id=self.ids[j], data=reply, is_extended_id=False))

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(timeout=0.01)
            now = time.monotonic()
            for j in (0, 1):  # servo-side watchdog
                if self.mode[j] == int(protocol.Mode.POSITION) and \
                        now - self.last_cmd_t[j] > self.watchdog[j]:
                    self.mode[j] = int(protocol.Mode.TIMEOUT)
                    self.torque[j] = 0.0
            if msg is None:
                continue
            if self.protocol == "mit":
                self._handle_mit(msg)
                continue
            dest = msg.arbitration_id & 0x7F
            if dest not in self.ids:
                continue
            j = self.ids.index(dest)
            self.frames += 1
            parsed = protocol.parse_registers(bytes(msg.data))
            cmd = parsed.command
            if R.MODE in cmd:
                mode = int(cmd[R.MODE])
                if mode == int(protocol.Mode.STOPPED):
                    self.mode[j] = mode
                    self.torque[j] = 0.0
                elif self.mode[j] != int(protocol.Mode.TIMEOUT) or mode != \
                        int(protocol.Mode.POSITION):
                    self.mode[j] = mode
                if R.COMMAND_TIMEOUT in cmd and math.isfinite(cmd[R.COMMAND_TIMEOUT]):
                    self.watchdog[j] = float(cmd[R.COMMAND_TIMEOUT])
                self.last_cmd_t[j] = now
                if self.mode[j] == int(protocol.Mode.POSITION):
                    ff = float(cmd.get(R.COMMAND_FEEDFORWARD_TORQUE, 0.0))
                    lim = float(cmd.get(R.COMMAND_POSITION_MAX_TORQUE, math.inf))
                    if not math.isfinite(lim):
                        lim = math.inf
                    self.torque[j] = max(-lim, min(lim, ff)) * self.ratio[j]
                else:
                    self.torque[j] = 0.0
                self.have[j] = True
                if all(self.have):  # both commands of this tick: step the plant
                    self.sim.step(self.torque.copy())
                    self.have = [False, False]
            if self.ids[j] in self.fault:
                self.mode[j] = int(protocol.Mode.FAULT)
            if parsed.query and self.ids[j] not in self.silent:
                data = make_reply(parsed.query, self._values(j))
                if self.ids[j] in self.malformed:
                    data = data[:3]
                reply = can.Message(arbitration_id=(self.ids[j] << 8) | 0, data=data,
                                    is_extended_id=True, is_fd=True, bitrate_switch=True)
                self.bus.send(reply)
