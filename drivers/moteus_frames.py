"""The moteus CAN-FD protocol (mjbots qdd100 servos, the DFKI rig) as the CAN driver speaks it.

Frames are built by the ``moteus`` package (``Controller.make_position`` with
``kp_scale = kd_scale = 0`` and the torque as feed-forward, a servo-side watchdog and a query;
``make_query``; ``make_stop``) and replies parsed by its register parser
(``protocol.parse_registers``): nothing of the register format is re-implemented here. This is
the moteus counterpart of :mod:`hopper_rt.drivers.mit`; both offer the same
:class:`~hopper_rt.drivers.mit.ServoProtocol` face to :class:`~hopper_rt.drivers.can.CanDriver`
and to the traffic replay. Units here are the servo output's (rad, rad/s, N m); the joint ratio
is applied by the driver.
"""

from __future__ import annotations

import math
from typing import Any

from hopper_rt.drivers.mit import Frame, MalformedReply, ServoReply

__all__ = ["MoteusProtocol", "SERVO_FAULTS"]

TWO_PI = 2.0 * math.pi
SERVO_FAULTS = {32: "calibration fault", 33: "motor driver fault", 34: "over voltage",
                35: "encoder fault", 36: "motor not configured", 37: "pwm cycle overrun",
                38: "over temperature", 39: "outside limit", 40: "under voltage",
                41: "config changed", 42: "theta invalid", 43: "position invalid"}


class MoteusProtocol:
    """moteus servos with CAN ids ``servo_ids`` (hip, knee)."""

    name = "moteus"
    fd = True
    unit = "servo"

    def __init__(self, servo_ids: tuple[int, int]) -> None:
        import moteus
        from moteus import protocol

        self.ids = servo_ids
        self._R = protocol.Register
        self._mode = protocol.Mode
        self._parse = protocol.parse_registers
        self.controllers = [moteus.Controller(id=i) for i in servo_ids]

    @staticmethod
    def arbitration_id(command: Any) -> int:
        """moteus's arbitration id: destination | reply flag | source << 8 | prefix << 16."""
        return (int(command.destination) | (0x8000 if command.reply_required else 0)
                | (int(command.source) << 8) | (int(command.can_prefix) << 16))

    def _frame(self, command: Any) -> Frame:
        return Frame(self.arbitration_id(command), bytes(command.data), True, True)

    def open_frames(self) -> list[Frame]:
        """A first query per servo, so the first read has replies."""
        return [self._frame(c.make_query()) for c in self.controllers]

    def close_frames(self) -> list[Frame]:
        """Stop both servos."""
        return [self._frame(c.make_stop()) for c in self.controllers]

    def command_frames(self, tau_nm: tuple[float, float], max_torque_nm: tuple[float, float],
                       watchdog_s: float) -> list[Frame]:
        """One position-mode frame per servo: no stiffness, the torque as feed-forward [N m at
        the servo output], the servo's own clamp and watchdog, and a query."""
        return [self._frame(c.make_position(
            position=math.nan, velocity=0.0, feedforward_torque=tau_nm[j], kp_scale=0.0,
            kd_scale=0.0, maximum_torque=max_torque_nm[j], watchdog_timeout=watchdog_s,
            query=True)) for j, c in enumerate(self.controllers)]

    def decode(self, arbitration_id: int, data: bytes) -> ServoReply | None:
        """A servo's reply (None for frames that are not one of our servos' replies).

        Raises:
            MalformedReply: registers missing or unreadable.
        """
        src = (arbitration_id >> 8) & 0x7F
        if src not in self.ids or arbitration_id & 0x7F != 0:
            return None
        j = self.ids.index(src)
        R = self._R
        try:
            v = self._parse(data).response
            mode = int(v[R.MODE])
            pos = float(v[R.POSITION]) * TWO_PI
            vel = float(v[R.VELOCITY]) * TWO_PI
            tau = float(v[R.TORQUE])
            fault = int(v.get(R.FAULT, 0))
        except (KeyError, TypeError, ValueError, IndexError) as err:
            raise MalformedReply(j, f"missing or unreadable {err}") from None
        text = ""
        if mode == int(self._mode.FAULT) or fault:
            text = f"fault {fault}: {SERVO_FAULTS.get(fault, 'unknown fault')}"
        elif mode == int(self._mode.TIMEOUT):
            text = "in timeout mode (its watchdog expired)"
        return ServoReply(j, pos, vel, tau, text)
