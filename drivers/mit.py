"""The MIT mini-cheetah CAN protocol of T-Motor AK-series actuators.

The DFKI hopping-leg code base used them. Pure encoders and decoders, one scale table for both
directions.

Command (8 bytes, classic CAN, arbitration id = motor id): position 16 bit, velocity 12 bit,
kp 12 bit, kd 12 bit, feed-forward torque 12 bit, each mapped linearly onto its range. Reply
(6 bytes): motor id, position 16 bit, velocity 12 bit, torque (current) 12 bit. Special frames
enter/leave motor mode and set the zero. There is no well-kept Python package for this format,
so it lives here, pinned by golden-byte tests.

:class:`MitProtocol` is how the CAN driver and the traffic replay speak it, through the same
:class:`ServoProtocol` face as the moteus servos (:mod:`hopper_rt.drivers.moteus_frames`): the
driver never branches on the protocol.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import NamedTuple, Protocol

from hopper_rt.core.errors import HopperError

__all__ = ["Special", "Ranges", "AK80_6", "make_command", "parse_command", "make_reply",
           "parse_reply", "make_special", "float_to_uint", "uint_to_float", "Frame",
           "ServoReply", "ServoProtocol", "MitProtocol", "MalformedReply"]


class MalformedReply(HopperError, ValueError):
    """A frame from one of our servos that does not decode (``joint``: which one)."""

    def __init__(self, joint: int, message: str) -> None:
        self.joint = joint
        super().__init__(message)


class Frame(NamedTuple):
    """A CAN frame to send (the transport wraps it into a ``can.Message``)."""

    arbitration_id: int
    data: bytes
    extended: bool
    fd: bool


class ServoReply(NamedTuple):
    """One servo's reply, at the servo output.

    Position [rad], velocity [rad/s], torque [N m], and its fault in words ("" when healthy).
    """

    joint: int
    position_rad: float
    velocity_rad_s: float
    torque_nm: float
    fault: str


class ServoProtocol(Protocol):
    """What the CAN driver needs of a servo protocol (pure: frames in, replies out)."""

    name: str
    fd: bool
    unit: str
    """What the fault texts call a servo ("servo", "motor")."""
    ids: tuple[int, int]

    def open_frames(self) -> list[Frame]:
        """Frames to send at open (each answered by a reply)."""
        ...

    def close_frames(self) -> list[Frame]:
        """Frames to send at close."""
        ...

    def command_frames(self, tau_nm: tuple[float, float], max_torque_nm: tuple[float, float],
                       watchdog_s: float) -> list[Frame]:
        """One torque command per servo (each answered by a reply)."""
        ...

    def decode(self, arbitration_id: int, data: bytes) -> ServoReply | None:
        """Return a reply of one of our servos, or None (raises :class:`MalformedReply`)."""
        ...


class Special(IntEnum):
    """Last byte of the special frames (the first seven are 0xFF)."""

    ENTER_MOTOR_MODE = 0xFC
    EXIT_MOTOR_MODE = 0xFD
    SET_ZERO = 0xFE


@dataclass(frozen=True)
class Ranges:
    """The scale table: (min, max) of each field; used by encode and decode alike."""

    p: tuple[float, float] = (-12.5, 12.5)  # rad
    v: tuple[float, float] = (-50.0, 50.0)  # rad/s
    kp: tuple[float, float] = (0.0, 500.0)  # N m/rad
    kd: tuple[float, float] = (0.0, 5.0)  # N m s/rad
    t: tuple[float, float] = (-18.0, 18.0)  # N m


AK80_6 = Ranges(v=(-76.0, 76.0), t=(-12.0, 12.0))
"""T-Motor AK80-6 figures."""


def float_to_uint(x: float, lo: float, hi: float, bits: int) -> int:
    """Map x in [lo, hi] linearly onto 0 .. 2^bits - 1 (saturating)."""
    x = min(max(x, lo), hi)
    return int((x - lo) * ((1 << bits) - 1) / (hi - lo))


def uint_to_float(u: int, lo: float, hi: float, bits: int) -> float:
    """Return the inverse of :func:`float_to_uint`."""
    return u * (hi - lo) / ((1 << bits) - 1) + lo


def make_command(p: float, v: float, kp: float, kd: float, t: float,
                 r: Ranges = Ranges()) -> bytes:
    """Return the 8-byte command frame."""
    pi = float_to_uint(p, *r.p, 16)
    vi = float_to_uint(v, *r.v, 12)
    kpi = float_to_uint(kp, *r.kp, 12)
    kdi = float_to_uint(kd, *r.kd, 12)
    ti = float_to_uint(t, *r.t, 12)
    return bytes([pi >> 8, pi & 0xFF, vi >> 4, ((vi & 0xF) << 4) | (kpi >> 8), kpi & 0xFF,
                  kdi >> 4, ((kdi & 0xF) << 4) | (ti >> 8), ti & 0xFF])


def parse_command(data: bytes, r: Ranges = Ranges()) -> dict[str, float]:
    """Decode a command frame (the servo side)."""
    if len(data) != 8:
        raise ValueError(f"MIT command frame must have 8 bytes, got {len(data)}")
    pi = (data[0] << 8) | data[1]
    vi = (data[2] << 4) | (data[3] >> 4)
    kpi = ((data[3] & 0xF) << 8) | data[4]
    kdi = (data[5] << 4) | (data[6] >> 4)
    ti = ((data[6] & 0xF) << 8) | data[7]
    return {"p": uint_to_float(pi, *r.p, 16), "v": uint_to_float(vi, *r.v, 12),
            "kp": uint_to_float(kpi, *r.kp, 12), "kd": uint_to_float(kdi, *r.kd, 12),
            "t": uint_to_float(ti, *r.t, 12)}


def make_reply(motor_id: int, p: float, v: float, t: float, r: Ranges = Ranges()) -> bytes:
    """Return the 6-byte reply frame (the servo side)."""
    pi = float_to_uint(p, *r.p, 16)
    vi = float_to_uint(v, *r.v, 12)
    ti = float_to_uint(t, *r.t, 12)
    return bytes([motor_id & 0xFF, pi >> 8, pi & 0xFF, vi >> 4, ((vi & 0xF) << 4) | (ti >> 8),
                  ti & 0xFF])


def parse_reply(data: bytes, r: Ranges = Ranges()) -> dict[str, float]:
    """Decode a reply frame: motor id, position [rad], velocity [rad/s], torque [N m]."""
    if len(data) < 6:
        raise ValueError(f"MIT reply frame must have 6 bytes, got {len(data)}")
    pi = (data[1] << 8) | data[2]
    vi = (data[3] << 4) | (data[4] >> 4)
    ti = ((data[4] & 0xF) << 8) | data[5]
    return {"id": data[0], "p": uint_to_float(pi, *r.p, 16), "v": uint_to_float(vi, *r.v, 12),
            "t": uint_to_float(ti, *r.t, 12)}


def make_special(kind: Special) -> bytes:
    """Enter/exit motor mode, set zero."""
    return bytes([0xFF] * 7 + [int(kind)])


class MitProtocol:
    """T-Motor AK motors with CAN ids ``servo_ids`` (hip, knee), classic CAN.

    The motor has no watchdog field and reports no fault codes; the torque is sent as the
    feed-forward of a command with zero stiffness and damping, clamped to ``max_torque_nm``.
    """

    name = "mit"
    fd = False
    unit = "motor"

    def __init__(self, servo_ids: tuple[int, int], ranges: Ranges = AK80_6) -> None:
        self.ids = servo_ids
        self.ranges = ranges

    def open_frames(self) -> list[Frame]:
        """Enter motor mode (the motors answer with their state)."""
        return [Frame(i, make_special(Special.ENTER_MOTOR_MODE), False, False) for i in self.ids]

    def close_frames(self) -> list[Frame]:
        """Leave motor mode."""
        return [Frame(i, make_special(Special.EXIT_MOTOR_MODE), False, False) for i in self.ids]

    def command_frames(self, tau_nm: tuple[float, float], max_torque_nm: tuple[float, float],
                       watchdog_s: float) -> list[Frame]:
        """Torque-only commands (p = v = kp = kd = 0)."""
        out = []
        for j, i in enumerate(self.ids):
            tau = max(-max_torque_nm[j], min(max_torque_nm[j], tau_nm[j]))
            out.append(Frame(i, make_command(0.0, 0.0, 0.0, 0.0, tau, self.ranges), False, False))
        return out

    def decode(self, arbitration_id: int, data: bytes) -> ServoReply | None:
        """Return a motor's 6-byte reply (8-byte frames are commands; other ids are not ours).

        Raises:
            MalformedReply: a short reply.

        """
        if len(data) == 8 or not data or data[0] not in self.ids:
            return None
        j = self.ids.index(data[0])
        try:
            r = parse_reply(data, self.ranges)
        except ValueError as err:
            raise MalformedReply(j, str(err)) from None
        return ServoReply(j, r["p"], r["v"], r["t"], "")
