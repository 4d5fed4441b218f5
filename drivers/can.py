"""CAN servos over ``python-can``: mjbots moteus / qdd100 (CAN-FD, the DFKI rig), or the MIT
mini-cheetah protocol of T-Motor AK actuators (``protocol="mit"``, classic CAN, see
:mod:`drivers.mit`).

Frames are built and parsed by the ``moteus`` package's protocol helpers
(``Controller.make_position`` / the command's own parser): nothing of the register format is
re-implemented here. Each tick, synchronously (no asyncio in the loop): :meth:`CanDriver.read`
collects the replies to the previous tick's commands, :meth:`CanDriver.write` sends one
position-mode frame per servo with ``kp_scale = kd_scale = 0`` and the torque as feed-forward,
a watchdog timeout and a query. Units are converted here, at the driver edge: revolutions ->
rad, rev/s -> rad/s, and the joint/servo ratio (e.g. the DFKI knee belt) both ways.

Servo modes 1 (fault) and 11 (timeout) and non-zero fault codes become driver faults with the
fault named; a servo that does not answer within the tick, or a malformed reply, too.
Raw traffic can be recorded with ``can.Logger`` (``.blf`` or candump ``.log``) via
``record_to``.
"""

from __future__ import annotations

import math
import time
from typing import Any

import can
import moteus
from hopper_rt.drivers import mit
from hopper_rt.drivers.base import Driver, DriverError
from moteus import protocol

from hopper_rt.core.types import Command, Measurement

__all__ = ["CanDriver", "SERVO_FAULTS"]

TWO_PI = 2.0 * math.pi
SERVO_FAULTS = {32: "calibration fault", 33: "motor driver fault", 34: "over voltage",
                35: "encoder fault", 36: "motor not configured", 37: "pwm cycle overrun",
                38: "over temperature", 39: "outside limit", 40: "under voltage",
                41: "config changed", 42: "theta invalid", 43: "position invalid"}


class CanDriver(Driver):
    """moteus servos for hip and knee.

    Args:
        interface: python-can interface (``socketcan``, ``pcan``, ``virtual``, ...).
        channel: its channel (``can0``, ...).
        servo_ids: CAN ids of the hip and knee servos.
        joint_ratio: joint turns per servo-output turn, hip and knee (belts, levers).
        torque_limit_nm: ``maximum_torque`` sent with every frame (joint side).
        watchdog_timeout_s: servo-side watchdog of every command.
        reply_timeout_s: how long read() waits for the replies within the tick.
        record_to: a ``.blf``/``.log`` file to record the raw frames into.
    """

    name = "can"

    def __init__(self, interface: str = "socketcan", channel: str = "can0",
                 servo_ids: tuple[int, int] = (1, 2), joint_ratio: tuple[float, float] = (1.0, 1.0),
                 torque_limit_nm: float = 16.0, watchdog_timeout_s: float = 0.05,
                 reply_timeout_s: float = 0.0008, record_to: str | None = None,
                 protocol: str = "moteus", **_: Any) -> None:
        super().__init__()
        if protocol not in ("moteus", "mit"):
            raise DriverError(f"unknown CAN protocol '{protocol}' (moteus or mit)")
        self.protocol = protocol
        self._mit_pending = [False, False]
        self.interface, self.channel = interface, channel
        self.ids = servo_ids
        self.ratio = joint_ratio
        self.torque_limit_nm = torque_limit_nm
        self.watchdog_timeout_s = watchdog_timeout_s
        self.reply_timeout_s = reply_timeout_s
        self.controllers = [moteus.Controller(id=i) for i in servo_ids]
        self.bus: can.BusABC | None = None
        self.record_to = record_to
        self.logger: Any = None
        self._pending: list[Any] = [None, None]
        self._seq = 0
        self.mode = [0, 0]
        self.mit_ranges = mit.AK80_6

    def _open(self) -> None:
        try:
            self.bus = can.Bus(interface=self.interface, channel=self.channel, fd=True)
        except (can.CanError, OSError, ValueError) as err:
            raise DriverError(f"CAN bus {self.interface}:{self.channel}: {err}") from err
        if self.record_to:
            self.logger = can.Logger(self.record_to)
        if self.protocol == "mit":
            for j in (0, 1):
                self._send_mit(j, mit.make_special(mit.Special.ENTER_MOTOR_MODE))
            return
        for j, c in enumerate(self.controllers):  # a first query so read() has replies
            self._send(j, c.make_query())

    def _close(self) -> None:
        if self.bus is not None:
            for j, c in enumerate(self.controllers):
                try:
                    if self.protocol == "mit":
                        self._send_mit(j, mit.make_special(mit.Special.EXIT_MOTOR_MODE))
                    else:
                        self._send(j, c.make_stop())
                except DriverError:
                    pass
            self.bus.shutdown()
            self.bus = None
        if self.logger is not None:
            self.logger.stop()
            self.logger = None

    @staticmethod
    def arbitration_id(command: Any) -> int:
        """moteus's arbitration id: destination | reply flag | source << 8 | prefix << 16."""
        return (int(command.destination) | (0x8000 if command.reply_required else 0)
                | (int(command.source) << 8) | (int(command.can_prefix) << 16))

    def _send(self, j: int, command: Any) -> None:
        assert self.bus is not None
        msg = can.Message(arbitration_id=self.arbitration_id(command), data=command.data,
                          is_extended_id=True, is_fd=True, bitrate_switch=True)
        try:
            self.bus.send(msg, timeout=self.reply_timeout_s)
        except can.CanError as err:
            raise DriverError(f"CAN send to servo {self.ids[j]} failed: {err}") from err
        if self.logger is not None:
            self.logger.on_message_received(msg)
        self._pending[j] = command if command.reply_required else None

    def _send_mit(self, j: int, data: bytes) -> None:
        assert self.bus is not None
        msg = can.Message(arbitration_id=self.ids[j], data=data, is_extended_id=False)
        try:
            self.bus.send(msg, timeout=self.reply_timeout_s)
        except can.CanError as err:
            raise DriverError(f"CAN send to motor {self.ids[j]} failed: {err}") from err
        if self.logger is not None:
            self.logger.on_message_received(msg)
        self._mit_pending[j] = True

    def _read_mit(self, m: Measurement) -> Measurement:
        assert self.bus is not None
        want = {j for j in (0, 1) if self._mit_pending[j]}
        deadline = time.perf_counter() + self.reply_timeout_s
        faults = []
        while want:
            msg = self.bus.recv(timeout=max(deadline - time.perf_counter(), 0.0))
            if msg is None:
                break
            if self.logger is not None:
                self.logger.on_message_received(msg)
            data = bytes(msg.data)
            if not data or data[0] not in self.ids:
                continue
            j = self.ids.index(data[0])
            try:
                r = mit.parse_reply(data, self.mit_ranges)
                m.q[j] = r["p"] / self.ratio[j]
                m.dq[j] = r["v"] / self.ratio[j]
                m.tau_nm[j] = r["t"] * self.ratio[j]
            except ValueError as err:
                faults.append(f"motor {self.ids[j]}: malformed reply ({err})")
            want.discard(j)
        for j in want:
            faults.append(f"motor {self.ids[j]} silent (no reply within "
                          f"{1e6 * self.reply_timeout_s:.0f} us)")
        self._mit_pending = [False, False]
        self._seq += 1
        m.seq, m.t_s = self._seq, self._seq * 1e-3
        m.contact, m.q_rail_m = False, math.nan
        m.fault = "; ".join(faults)
        return m

    def _read_into(self, m: Measurement) -> Measurement:
        assert self.bus is not None
        if self.protocol == "mit":
            return self._read_mit(m)
        got: list[Any] = [None, None]
        deadline = time.perf_counter() + self.reply_timeout_s
        want = {j for j in (0, 1) if self._pending[j] is not None}
        faults = []
        while want:
            left = deadline - time.perf_counter()
            msg = self.bus.recv(timeout=max(left, 0.0))
            if msg is None:
                break
            if self.logger is not None:
                self.logger.on_message_received(msg)
            src = (msg.arbitration_id >> 8) & 0x7F
            for j in list(want):
                if src == self.ids[j]:
                    try:
                        got[j] = self._pending[j].parse(msg)
                    except Exception as err:  # noqa: BLE001 - a malformed frame
                        faults.append(f"servo {self.ids[j]}: malformed reply ({err})")
                    want.discard(j)
        asked = [self._pending[0] is not None, self._pending[1] is not None]
        self._pending = [None, None]  # answered (or given up): next replies follow next write
        self._seq += 1
        m.seq = self._seq
        m.t_s = self._seq * 1e-3
        R = protocol.Register
        for j in (0, 1):
            res = got[j]
            if res is None:
                if asked[j] and not any(f"servo {self.ids[j]}" in f for f in faults):
                    faults.append(f"servo {self.ids[j]} silent (no reply within "
                                  f"{1e6 * self.reply_timeout_s:.0f} us)")
                continue
            v = res.values
            try:
                mode = int(v[R.MODE])
                pos = float(v[R.POSITION]) * TWO_PI / self.ratio[j]
                vel = float(v[R.VELOCITY]) * TWO_PI / self.ratio[j]
                tau = float(v[R.TORQUE]) * self.ratio[j]
                fault = int(v.get(R.FAULT, 0))
            except (KeyError, TypeError, ValueError) as err:
                faults.append(f"servo {self.ids[j]}: malformed reply (missing {err})")
                continue
            self.mode[j] = mode
            if mode == int(protocol.Mode.FAULT) or fault:
                faults.append(f"servo {self.ids[j]} fault {fault}: "
                              f"{SERVO_FAULTS.get(fault, 'unknown fault')}")
            elif mode == int(protocol.Mode.TIMEOUT):
                faults.append(f"servo {self.ids[j]} in timeout mode (its watchdog expired)")
            m.q[j], m.dq[j], m.tau_nm[j] = pos, vel, tau
        m.contact = False
        m.q_rail_m = math.nan
        m.fault = "; ".join(faults)
        return m

    def _write(self, command: Command) -> None:
        if self.bus is None:
            return
        if self.protocol == "mit":
            for j in (0, 1):
                tau = float(command.tau_nm[j]) / self.ratio[j] if command.enable else 0.0
                lim = self.torque_limit_nm / self.ratio[j]
                tau = max(-lim, min(lim, tau))
                self._send_mit(j, mit.make_command(0.0, 0.0, 0.0, 0.0, tau, self.mit_ranges))
            return
        for j, c in enumerate(self.controllers):
            tau_servo = float(command.tau_nm[j]) / self.ratio[j] if command.enable else 0.0
            cmd = c.make_position(position=math.nan, velocity=0.0, feedforward_torque=tau_servo,
                                  kp_scale=0.0, kd_scale=0.0,
                                  maximum_torque=self.torque_limit_nm / self.ratio[j],
                                  watchdog_timeout=self.watchdog_timeout_s, query=True)
            self._send(j, cmd)
