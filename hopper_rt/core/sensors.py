"""The rig's sensors as a simulated plant sees them: encoders, drive noise, contact switches.

Shared by our simulator (:mod:`hopper_rt.core.sim`) and the MuJoCo driver, so both engines give
the controller the same kind of measurement:

- :class:`SensorNoise`: encoder quantization of the joint angles, white noise on the joint
  velocities and on the torques the drives report (seeded);
- :class:`ContactSwitches`: the three foot contact switches. Each closes when the foot's normal
  force exceeds its threshold and, at every change of its ideal state (touchdown, take-off),
  bounces for a few milliseconds: sampled at the control rate, its output is random until the
  bounce is over. The measurement is "any of the three closed".
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hopper_rt.core.config import field

__all__ = ["SensorNoise", "SwitchSettings", "ContactSwitches"]


@dataclass(frozen=True)
class SensorNoise:
    """Sensor imperfections of a simulated rig (all zero: perfect sensors).

    Attributes:
        encoder_resolution_rad: joint-angle quantization step at the output [rad] (0: none).
        velocity_std_rad_s: standard deviation of the joint-velocity noise [rad/s].
        torque_std_nm: standard deviation of the reported-torque noise [N m].

    """

    encoder_resolution_rad: float = 0.0
    velocity_std_rad_s: float = 0.0
    torque_std_nm: float = 0.0

    def __post_init__(self) -> None:
        for name in ("encoder_resolution_rad", "velocity_std_rad_s", "torque_std_nm"):
            x = getattr(self, name)
            if not (math.isfinite(x) and x >= 0.0):
                raise ValueError(f"SensorNoise.{name} must be finite and >= 0, got {x}")

    @classmethod
    def realistic(cls, gear_ratio: float = 19.0) -> SensorNoise:
        """Return a 14-bit motor-side encoder behind the gear, drive velocity and current noise."""
        return cls(encoder_resolution_rad=2 * math.pi / (2**14 * gear_ratio),
                   velocity_std_rad_s=0.01, torque_std_nm=0.5)

    @classmethod
    def encoder_bits(cls, bits: int, velocity_std_rad_s: float = 0.01,
                     torque_std_nm: float = 0.3) -> SensorNoise:
        """Return an absolute encoder of ``bits`` bits per output revolution, with drive noise."""
        return cls(encoder_resolution_rad=2 * math.pi / 2**bits,
                   velocity_std_rad_s=velocity_std_rad_s, torque_std_nm=torque_std_nm)

    def apply(self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray,
              rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Measured (angles, velocities, torques) from the true ones (new arrays)."""
        r = self.encoder_resolution_rad
        qm = np.round(q / r) * r if r > 0.0 else np.array(q, dtype=float)
        dqm = np.array(dq, dtype=float)
        taum = np.array(tau, dtype=float)
        if self.velocity_std_rad_s > 0.0:
            dqm += rng.normal(0.0, self.velocity_std_rad_s, dqm.shape)
        if self.torque_std_nm > 0.0:
            taum += rng.normal(0.0, self.torque_std_nm, taum.shape)
        return qm, dqm, taum


@dataclass(frozen=True)
class SwitchSettings:
    """The foot's contact switches.

    Attributes:
        thresholds_n: normal force at which each switch closes [N] (one per switch; 0: any
            contact force closes it).
        bounce_s: after each change of a switch's ideal state it chatters for a random time
            up to this [s] (0: no bounce).

    """

    thresholds_n: tuple[float, ...] = field((0.0, 0.0, 0.0), unit="N")
    bounce_s: float = field(0.0, unit="s", min=0.0, max=0.1)

    def __post_init__(self) -> None:
        if not self.thresholds_n or any(not (math.isfinite(x) and x >= 0.0)
                                        for x in self.thresholds_n):
            raise ValueError(f"thresholds_n must be finite forces >= 0, got {self.thresholds_n}")
        if not (math.isfinite(self.bounce_s) and 0.0 <= self.bounce_s <= 0.1):
            raise ValueError(f"bounce_s must be in [0, 0.1] s, got {self.bounce_s}")

    @classmethod
    def rig(cls, threshold_n: float = 20.0, bounce_s: float = 0.004) -> SwitchSettings:
        """Return three switches around ``threshold_n`` (0.75, 1, 1.25 times) that bounce."""
        return cls(thresholds_n=(0.75 * threshold_n, threshold_n, 1.25 * threshold_n),
                   bounce_s=bounce_s)


class ContactSwitches:
    """The switches' state over time (seeded; call :meth:`update` once per sample).

    Args:
        settings: thresholds and bounce.
        rng: the random generator of the bounce.

    """

    def __init__(self, settings: SwitchSettings, rng: np.random.Generator) -> None:
        self.settings = settings
        self._rng = rng
        n = len(settings.thresholds_n)
        self._ideal = [False] * n
        self._bounce_until = [-math.inf] * n
        self.closed = [False] * n
        """Each switch's output at the last sample."""
        self.edges = 0
        """Changes of the combined output so far (a bouncing switch adds many)."""
        self._any = False

    def reset(self, normal_force_n: float) -> None:
        """Settle all switches on the ideal state for this force (no bounce)."""
        for i, th in enumerate(self.settings.thresholds_n):
            self._ideal[i] = self.closed[i] = normal_force_n > th
            self._bounce_until[i] = -math.inf
        self._any = any(self.closed)

    def update(self, t_s: float, normal_force_n: float) -> bool:
        """Sample the switches at ``t_s`` for the foot's normal force [N]; True if any closed."""
        s = self.settings
        for i, th in enumerate(s.thresholds_n):
            ideal = normal_force_n > th
            if ideal != self._ideal[i]:
                self._ideal[i] = ideal
                if s.bounce_s > 0.0:
                    self._bounce_until[i] = t_s + s.bounce_s * float(self._rng.uniform(0.3, 1.0))
            if t_s < self._bounce_until[i]:
                self.closed[i] = bool(self._rng.random() < 0.5)
            else:
                self.closed[i] = ideal
        out = any(self.closed)
        if out != self._any:
            self.edges += 1
            self._any = out
        return out
