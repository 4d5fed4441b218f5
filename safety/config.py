"""Safety limits: the ``[safety.*]`` tables of a robot file, one set of limits per bring-up stage.

Every key is required: a robot file without its ``[safety.dummy]``, ``[safety.one_actuator]``,
``[safety.hanging]`` and ``[safety.ground]`` tables, or with a key missing, does not load (a
silent default would give a 2 N m servo the limits of a 270 N m actuator). The limits are also
checked against the robot's own ratings when the file loads (:meth:`SafetyConfig.check_ratings`).

Tightening is always allowed at run time (:meth:`StageLimits.tightened`); loosening only by
editing the file.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from hopper_rt.core.config import field
from hopper_rt.core.errors import ModelFileError, OptionError
from hopper_rt.core.names import STAGES

__all__ = ["StageLimits", "SafetyConfig", "STAGES", "GROUND_BACKDRIVE_FACTOR",
           "NOMINAL_PERIOD_S"]

NOMINAL_PERIOD_S = 1e-3
"""The control period the files' per-tick limits (``encoder_jump_rad``) are written for."""


GROUND_BACKDRIVE_FACTOR = 4.0
"""On the ground the joints are back-driven faster than their motors can turn them (a landing
drives the leg through the slipping clutch; measured on the simulated Ghent leg with the 57 rpm
limit enforced: knee 6.5 rad/s against 5.97 rad/s rated, with the torque limit only 17.5 rad/s).
The ground stage's velocity trip may therefore sit above the rated speed, by at most this
factor; every other stage (levers, one actuator, the hanging leg: the motors alone move the
joints) must keep it at or below the rated speed."""


@dataclass(frozen=True)
class StageLimits:
    """Limits of one stage (all at the actuator output, SI). Every key is required in the file."""

    torque_limit_nm: float = field(unit="N m", gt=0.0)
    """Commands are clamped to this (counted and logged)."""
    trip_torque_nm: float = field(unit="N m", gt=0.0)
    """Measured torque above this trips the latch (thesis 6.1: both joints to 0 N m)."""
    velocity_limit_rad_s: float = field(unit="rad/s", gt=0.0)
    """Hard velocity limit: beyond it the latch trips."""
    brake_distance_rad: float = field(unit="rad", min=0.0)
    """Braking envelope: within this of a position limit the allowed speed towards it falls
    linearly to zero; torque pushing past the limit is removed."""
    rate_limit_nm_s: float = field(unit="N m/s", gt=0.0)
    """Torque-rate limit of the commands."""
    hip_rad: tuple[float, float] = field(unit="rad")
    knee_rad: tuple[float, float] = field(unit="rad")
    encoder_jump_rad: float = field(unit="rad", gt=0.0)
    """A per-tick step larger than this is an encoder fault (physically impossible at 1 kHz)."""
    frozen_ticks: int = field(min=2)
    """Encoder frozen (bit-identical) this many ticks while the drive reports a speed above
    ``frozen_speed_rad_s`` or the torque has changed by more than ``frozen_torque_nm`` trips."""
    frozen_torque_nm: float = field(unit="N m", min=0.0)
    frozen_speed_rad_s: float = field(unit="rad/s", min=0.0)
    max_missed_frames: int = field(min=0)
    overrun_trip_ticks: int = field(min=1)
    """This many consecutive deadline overruns trip the latch."""
    stall_limit_s: float = field(unit="s", gt=0.0, max=1.0)
    """One tick that starts this much later than its slot (a stall of the loop, however it came
    about) trips the latch on that next tick: the last command was held that long. Keep it at
    or below the drive-side watchdog (PLC heartbeat, servo timeout): once that one has stopped
    the drive, the PC must not carry on as if nothing happened."""
    reset_speed_rad_s: float = field(unit="rad/s", gt=0.0)
    """A reset is accepted only below this joint speed."""
    trip_action: str = field(choices=("zero", "damp"))
    """``zero``: 0 N m on both joints from the trip on (thesis). ``damp``: joint damping from a
    velocity the supervisor still trusts, bounded and falling to zero within ``damp_s``; zero on
    any joint whose velocity it does not trust."""
    damp_nm_s_rad: float = field(unit="N m s/rad", min=0.0)
    damp_s: float = field(unit="s", min=0.0)
    damp_max_nm: float = field(unit="N m", min=0.0)
    """The damping budget: the damping torque of a joint never exceeds this (nor the torque the
    joint had before the trip)."""

    def __post_init__(self) -> None:
        for name in ("hip_rad", "knee_rad"):
            lo, hi = getattr(self, name)
            if not lo < hi:
                raise ValueError(f"{name}: lower limit {lo} is not below {hi}")

    def tightened(self, **changes: Any) -> StageLimits:
        """Return a copy with some limits tightened; loosening raises ValueError."""
        for key, value in changes.items():
            cur = getattr(self, key)
            if key in ("hip_rad", "knee_rad"):
                lo, hi = value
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
    """Per-stage limits; ``ground`` is the operating stage. All four tables are required."""

    dummy: StageLimits
    one_actuator: StageLimits
    hanging: StageLimits
    ground: StageLimits

    def stage(self, name: str) -> StageLimits:
        """Return the limits of stage ``name`` (dummy, one-actuator, hanging, ground)."""
        if name not in STAGES:
            raise OptionError(f"unknown stage '{name}'; stages are {list(STAGES)}")
        return getattr(self, name.replace("-", "_"))

    def check_ratings(self, robot: Any, path: str) -> None:
        """Refuse limits outside what the robot is rated for.

        Per stage: the torque clamp and the torque trip at or below the actuator's rated torque
        (the clutch slip torque), the velocity trip at or below its rated speed (the ground
        stage: :data:`GROUND_BACKDRIVE_FACTOR` times it), the position envelope inside the
        robot's joint limits, and the encoder-jump threshold above what the velocity limit
        allows in one tick.

        Args:
            robot: the :class:`~hopper_rt.core.robot.RobotConfig` of the same file.
            path: the file (for the error message).

        Raises:
            ModelFileError: naming the file, the dotted key, the value and the rating.

        """
        act = robot.actuator
        rated_torque = act.clutch_slip_torque_nm
        rated_speed = act.speed_limit_rpm * 2.0 * math.pi / 60.0
        for stage in STAGES:
            lim = self.stage(stage)
            key = f"safety.{stage.replace('-', '_')}"
            for name in ("torque_limit_nm", "trip_torque_nm"):
                value = getattr(lim, name)
                if value > rated_torque:
                    raise ModelFileError(path, f"{key}.{name}",
                                         f"{value} N m is above the actuator's rated "
                                         f"{rated_torque} N m (actuator.clutch_slip_torque_nm)")
            factor = GROUND_BACKDRIVE_FACTOR if stage == "ground" else 1.0
            if lim.velocity_limit_rad_s > factor * rated_speed:
                raise ModelFileError(
                    path, f"{key}.velocity_limit_rad_s",
                    f"{lim.velocity_limit_rad_s} rad/s is above "
                    + (f"{factor:g} x " if factor != 1.0 else "")
                    + f"the actuator's rated {rated_speed:.3f} rad/s "
                      f"(actuator.speed_limit_rpm = {act.speed_limit_rpm})")
            if lim.encoder_jump_rad < lim.velocity_limit_rad_s * NOMINAL_PERIOD_S:
                raise ModelFileError(
                    path, f"{key}.encoder_jump_rad",
                    f"{lim.encoder_jump_rad} rad per tick is less than the velocity limit "
                    f"allows in one {NOMINAL_PERIOD_S * 1e3:g} ms tick "
                    f"({lim.velocity_limit_rad_s * NOMINAL_PERIOD_S:g} rad): a legitimate "
                    "motion would trip as an encoder jump")
            for joint in ("hip", "knee"):
                lo, hi = getattr(lim, f"{joint}_rad")
                jlo, jhi = getattr(robot.joint_limits, f"{joint}_rad")
                if lo < jlo or hi > jhi:
                    raise ModelFileError(path, f"{key}.{joint}_rad",
                                         f"[{lo}, {hi}] rad reaches outside the joint limits "
                                         f"[{jlo}, {jhi}] rad (joint_limits.{joint}_rad)")
