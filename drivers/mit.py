"""The MIT mini-cheetah CAN protocol of T-Motor AK-series actuators (the DFKI hopping-leg code
base used them): pure encoders and decoders, one scale table for both directions.

Command (8 bytes, classic CAN, arbitration id = motor id): position 16 bit, velocity 12 bit,
kp 12 bit, kd 12 bit, feed-forward torque 12 bit, each mapped linearly onto its range. Reply
(6 bytes): motor id, position 16 bit, velocity 12 bit, torque (current) 12 bit. Special frames
enter/leave motor mode and set the zero. There is no well-kept Python package for this format,
so it lives here, pinned by golden-byte tests.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

__all__ = ["Special", "Ranges", "AK80_6", "make_command", "parse_command", "make_reply",
           "parse_reply", "make_special", "float_to_uint", "uint_to_float"]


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
    """The inverse of :func:`float_to_uint`."""
    return u * (hi - lo) / ((1 << bits) - 1) + lo


def make_command(p: float, v: float, kp: float, kd: float, t: float,
                 r: Ranges = Ranges()) -> bytes:
    """The 8-byte command frame."""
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
    """The 6-byte reply frame (the servo side)."""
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
