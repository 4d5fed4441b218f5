"""CAN servos over ``python-can``.

mjbots moteus / qdd100 (CAN-FD, the DFKI rig), or the MIT mini-cheetah protocol of T-Motor AK
actuators (``protocol="mit"``, classic CAN).

What goes into a frame and comes out of a reply lives in the protocol modules
(:mod:`hopper_rt.drivers.moteus_frames`, built on the ``moteus`` package, and
:mod:`hopper_rt.drivers.mit`), behind one :class:`~hopper_rt.drivers.mit.ServoProtocol`: this
driver is the transport only. Each tick, synchronously (no asyncio in the loop):
:meth:`CanDriver.read` collects the replies to the previous tick's commands,
:meth:`CanDriver.write` sends one torque command per servo. Units are converted here, at the
driver edge: the joint/servo ratio (e.g. the DFKI knee belt) both ways. The servos have no clock
the driver could read: samples are stamped with the runtime's clock.

A servo in fault or timeout mode, a servo that does not answer within the tick, or a malformed
reply become driver faults with the servo and the fault named. Raw traffic can be recorded with
``can.Logger`` (``.blf`` or candump ``.log``) via ``record_to``.
"""

from __future__ import annotations

import argparse
import math
import time
from typing import Any

from hopper_rt.core.names import CAN_PROTOCOLS
from hopper_rt.core.types import Command, Measurement
from hopper_rt.drivers.base import Driver, DriverError
from hopper_rt.drivers.mit import (
    Frame,
    MalformedReply,
    MitProtocol,
    ServoProtocol,
    ServoReply,
)

__all__ = ["CanDriver", "make_protocol", "PROTOCOLS", "to_joint"]

PROTOCOLS = CAN_PROTOCOLS


def make_protocol(name: str, servo_ids: tuple[int, int]) -> ServoProtocol:
    """Return the servo protocol ``name`` (``moteus`` or ``mit``) for servos ``servo_ids``."""
    if name == "moteus":
        from hopper_rt.drivers.moteus_frames import MoteusProtocol

        return MoteusProtocol(servo_ids)
    if name == "mit":
        return MitProtocol(servo_ids)
    raise DriverError(f"unknown CAN protocol '{name}' (moteus or mit)")


def to_joint(r: ServoReply, ratio: tuple[float, float]) -> tuple[float, float, float]:
    """Convert a reply at the servo output to joint position, velocity and torque [SI]."""
    k = ratio[r.joint]
    return r.position_rad / k, r.velocity_rad_s / k, r.torque_nm * k


class CanDriver(Driver):
    """CAN servos for hip and knee.

    Args:
        interface: python-can interface (``socketcan``, ``pcan``, ``virtual``, ...).
        channel: its channel (``can0``, ...).
        servo_ids: CAN ids of the hip and knee servos.
        joint_ratio: joint turns per servo-output turn, hip and knee (belts, levers).
        torque_limit_nm: the servo-side clamp sent with every frame (joint side).
        watchdog_timeout_s: servo-side watchdog of every command.
        reply_timeout_s: how long read() waits for the replies within the tick.
        record_to: a ``.blf``/``.log`` file to record the raw frames into.
        protocol: ``moteus`` or ``mit``.

    """

    name = "can"

    def __init__(self, interface: str = "socketcan", channel: str = "can0",
                 servo_ids: tuple[int, int] = (1, 2), joint_ratio: tuple[float, float] = (1.0, 1.0),
                 torque_limit_nm: float = 16.0, watchdog_timeout_s: float = 0.05,
                 reply_timeout_s: float = 0.0008, record_to: str | None = None,
                 protocol: str = "moteus") -> None:
        super().__init__()
        self.proto = make_protocol(protocol, servo_ids)
        self.interface, self.channel = interface, channel
        self.ids = servo_ids
        self.ratio = joint_ratio
        self.torque_limit_nm = torque_limit_nm
        self.watchdog_timeout_s = watchdog_timeout_s
        self.reply_timeout_s = reply_timeout_s
        self.bus: Any = None
        self.record_to = record_to
        self.logger: Any = None
        self._pending = [False, False]
        self._seq = 0
        self._t0_ns: int | None = None
        """The clock at the first read (samples are stamped from there)."""

    @classmethod
    def add_args(cls, parser: argparse.ArgumentParser | Any) -> None:
        """Return the bus, the servo ids, the protocol and traffic recording."""
        g = parser.add_argument_group("CAN (moteus / T-Motor, --driver can)")
        g.add_argument("--can-interface", default="socketcan",
                       help="python-can interface (socketcan; virtual for rehearsals)")
        g.add_argument("--can-channel", default="can0",
                       help="python-can channel (can0; any name on the virtual bus)")
        g.add_argument("--servo-ids", type=int, nargs=2, default=(1, 2), metavar=("HIP", "KNEE"),
                       help="CAN ids of the hip and knee servos (default 1 2)")
        g.add_argument("--can-protocol", choices=PROTOCOLS, default="moteus",
                       help="moteus (qdd100, CAN-FD) or MIT mini-cheetah (T-Motor AK)")
        g.add_argument("--can-record", default=None, metavar="FILE.blf|.log",
                       help="record the raw frames with can.Logger")

    @classmethod
    def from_args(cls, args: argparse.Namespace, robot_file: Any, limits: Any) -> CanDriver:
        """Return the servos clamp to the stage's torque limit (at most the actuator's rating)."""
        return cls(interface=args.can_interface, channel=args.can_channel,
                   servo_ids=tuple(args.servo_ids), record_to=args.can_record,
                   protocol=args.can_protocol,
                   torque_limit_nm=min(limits.torque_limit_nm,
                                       robot_file.robot.actuator.clutch_slip_torque_nm))

    def _open(self) -> None:
        import can

        self._can = can
        try:
            self.bus = can.Bus(interface=self.interface, channel=self.channel, fd=self.proto.fd)
        except (can.CanError, OSError, ValueError, ImportError) as err:
            raise DriverError(f"CAN bus {self.interface}:{self.channel}: {err}") from err
        if self.record_to:
            self.logger = can.Logger(self.record_to)
        self._t0_ns = None
        self._send(self.proto.open_frames())

    def _close(self) -> None:
        if self.bus is not None:
            try:
                self._send(self.proto.close_frames())
            except DriverError:
                pass
            self.bus.shutdown()
            self.bus = None
        if self.logger is not None:
            self.logger.stop()
            self.logger = None

    def _send(self, frames: list[Frame]) -> None:
        can = self._can
        for j, f in enumerate(frames):
            msg = can.Message(arbitration_id=f.arbitration_id, data=f.data,
                              is_extended_id=f.extended, is_fd=f.fd, bitrate_switch=f.fd)
            try:
                self.bus.send(msg, timeout=self.reply_timeout_s)
            except can.CanError as err:
                raise DriverError(f"CAN send to {self.proto.unit} {self.ids[j]} failed: "
                                  f"{err}") from err
            if self.logger is not None:
                self.logger.on_message_received(msg)
            self._pending[j] = True

    def _read_into(self, m: Measurement) -> Measurement:
        unit = self.proto.unit
        want = {j for j in (0, 1) if self._pending[j]}
        deadline = time.perf_counter() + self.reply_timeout_s
        faults = []
        while want:
            msg = self.bus.recv(timeout=max(deadline - time.perf_counter(), 0.0))
            if msg is None:
                break
            if self.logger is not None:
                self.logger.on_message_received(msg)
            try:
                r = self.proto.decode(msg.arbitration_id, bytes(msg.data))
            except MalformedReply as err:
                faults.append(f"{unit} {self.ids[err.joint]}: malformed reply ({err})")
                want.discard(err.joint)
                continue
            if r is None or r.joint not in want:
                continue
            want.discard(r.joint)
            if r.fault:
                faults.append(f"{unit} {self.ids[r.joint]} {r.fault}")
            m.q[r.joint], m.dq[r.joint], m.tau_nm[r.joint] = to_joint(r, self.ratio)
        for j in sorted(want):
            faults.append(f"{unit} {self.ids[j]} silent (no reply within "
                          f"{1e6 * self.reply_timeout_s:.0f} us)")
        self._pending = [False, False]  # answered (or given up): next replies follow next write
        self._seq += 1
        m.seq = self._seq
        now = self.clock.now_ns()
        if self._t0_ns is None:
            self._t0_ns = now
        m.t_s = (now - self._t0_ns) * 1e-9
        m.contact = False
        m.q_rail_m = math.nan
        m.fault = "; ".join(faults)
        return m

    def _write(self, command: Command) -> None:
        if self.bus is None:
            return
        r_hip, r_knee = self.ratio
        tau = ((float(command.tau_nm[0]) / r_hip, float(command.tau_nm[1]) / r_knee)
               if command.enable else (0.0, 0.0))
        limit = (self.torque_limit_nm / r_hip, self.torque_limit_nm / r_knee)
        self._send(self.proto.command_frames(tau, limit, self.watchdog_timeout_s))
