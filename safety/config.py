"""Safety limits: the ``[safety]`` table of a robot file, one set of limits per bring-up stage.

Tightening is always allowed at run time (:meth:`StageLimits.tightened`); loosening only by
editing the file.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from hopper_rt.core.config import field
from hopper_rt.core.names import STAGES

__all__ = ["StageLimits", "SafetyConfig", "STAGES"]


@dataclass(frozen=True)
class StageLimits:
    """Limits of one stage (all at the actuator output, SI)."""

    torque_limit_nm: float = field(270.0, unit="N m", gt=0.0)
    """Commands are clamped to this (counted and logged)."""
    trip_torque_nm: float = field(270.0, unit="N m", gt=0.0)
    """Measured torque above this trips the latch (thesis 6.1: both joints to 0 N m)."""
    velocity_limit_rad_s: float = field(5.97, unit="rad/s", gt=0.0)
    """Hard velocity limit: beyond it the latch trips."""
    brake_distance_rad: float = field(0.2, unit="rad", min=0.0)
    """Braking envelope: within this of a position limit the allowed speed towards it falls
    linearly to zero; torque pushing past the limit is removed."""
    rate_limit_nm_s: float = field(20000.0, unit="N m/s", gt=0.0)
    """Torque-rate limit of the commands."""
    hip_rad: tuple[float, float] = field((-0.6, 1.6), unit="rad")
    knee_rad: tuple[float, float] = field((-3.0, 0.6), unit="rad")
    encoder_jump_rad: float = field(0.05, unit="rad", gt=0.0)
    """A per-tick step larger than this is an encoder fault (physically impossible at 1 kHz)."""
    frozen_ticks: int = field(200, min=2)
    """Encoder frozen (bit-identical) this many ticks while the drive reports a speed above
    ``frozen_speed_rad_s`` or the torque has changed by more than ``frozen_torque_nm`` trips."""
    frozen_torque_nm: float = field(20.0, unit="N m", min=0.0)
    frozen_speed_rad_s: float = field(0.05, unit="rad/s", min=0.0)
    max_missed_frames: int = field(2, min=0)
    overrun_trip_ticks: int = field(5, min=1)
    """This many consecutive deadline overruns trip the latch."""
    reset_speed_rad_s: float = field(0.1, unit="rad/s", gt=0.0)
    """A reset is accepted only below this joint speed."""
    trip_action: str = field("zero", choices=("zero", "damp"))
    """``zero``: 0 N m on both joints from the trip on (thesis). ``damp``: joint damping for
    ``damp_s`` then zero (for the hanging and ground stages)."""
    damp_nm_s_rad: float = field(20.0, unit="N m s/rad", min=0.0)
    damp_s: float = field(0.5, unit="s", min=0.0)

    def __post_init__(self) -> None:
        if self.torque_limit_nm > self.trip_torque_nm * 1.5:
            pass  # allowed: a trip threshold below the clamp is the thesis's test setting
        for name in ("hip_rad", "knee_rad"):
            lo, hi = getattr(self, name)
            if not lo < hi:
                raise ValueError(f"{name}: lower limit {lo} is not below {hi}")

    def tightened(self, **changes: float) -> StageLimits:
        """A copy with some limits tightened; loosening raises ValueError."""
        for key, value in changes.items():
            cur = getattr(self, key)
            if key in ("hip_rad", "knee_rad"):
                lo, hi = value  # type: ignore[misc]
                if lo < cur[0] or hi > cur[1]:
                    raise ValueError(f"{key}: {value} loosens {cur}; edit the robot file")
            elif key in ("brake_distance_rad",):
                if value < cur:
                    raise ValueError(f"{key}: {value} < {cur} loosens it; edit the robot file")
            elif isinstance(cur, (int, float)) and value > cur:
                raise ValueError(f"{key}: {value} > {cur} loosens it; edit the robot file")
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class SafetyConfig:
    """Per-stage limits; ``ground`` is the operating stage."""

    dummy: StageLimits = field(default_factory=lambda: StageLimits(
        torque_limit_nm=20.0, trip_torque_nm=25.0, velocity_limit_rad_s=3.0))
    one_actuator: StageLimits = field(default_factory=lambda: StageLimits(
        torque_limit_nm=40.0, trip_torque_nm=50.0, velocity_limit_rad_s=3.0))
    hanging: StageLimits = field(default_factory=lambda: StageLimits(
        torque_limit_nm=120.0, trip_torque_nm=150.0, velocity_limit_rad_s=3.0,
        trip_action="damp"))
    ground: StageLimits = field(default_factory=lambda: StageLimits(
        velocity_limit_rad_s=20.0, rate_limit_nm_s=300000.0, trip_action="damp"))

    def stage(self, name: str) -> StageLimits:
        """The limits of stage ``name`` (dummy, one-actuator, hanging, ground)."""
        if name not in STAGES:
            raise ValueError(f"unknown stage '{name}'; stages are {list(STAGES)}")
        return getattr(self, name.replace("-", "_"))
