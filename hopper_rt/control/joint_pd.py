"""Joint-space control for the loops that do not hop: a PD to a set-point trajectory plus a
feed-forward torque (the hanging identification test, the fault matrix's sway on levers and on
the clamped leg, the bench zeroing at 0 N m, the sign test's torque pulses).

It has the runtime's controller face (:class:`hopper_rt.runtime.loop.TickController`), so these
loops run through the same :class:`~hopper_rt.runtime.loop.Runtime` and supervisor as a jump.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from hopper_rt.control.config import ControllerConfig
from hopper_rt.control.controller import Controller, Phase
from hopper_rt.control.estimator import LegKinematics
from hopper_rt.core.model import HopperModel

__all__ = ["JointPD", "JointState"]


@dataclass
class JointState:
    """What the runtime logs of a joint-space controller."""

    phase: Phase = Phase.STANDING
    target_m: float = math.nan


class JointPD:
    """``tau = kp (q_des(t) - q) - kd dq + tau_ff(t)`` on hip and knee.

    Args:
        model: the robot model (the leg kinematics the estimator is fed).
        config: the robot file's controller parameters (for the kinematics' controller).
        kp: stiffness [N m/rad] (0: no set-point).
        kd: damping [N m s/rad].
        setpoint: desired (hip, knee) angles [rad] at time t [s] from the run's start.
        feedforward: extra (hip, knee) torques [N m] at time t [s] from the run's start.
    """

    def __init__(self, model: HopperModel, config: ControllerConfig, *, kp: float = 0.0,
                 kd: float = 0.0,
                 setpoint: Callable[[float], tuple[float, float]] | None = None,
                 feedforward: Callable[[float], tuple[float, float]] | None = None) -> None:
        self._leg = Controller(model, config)
        self.kp, self.kd = kp, kd
        self.setpoint = setpoint
        self.feedforward = feedforward
        self.state = JointState()
        self.tau = np.zeros(2)
        self._t0: float | None = None

    def kinematics(self, q: np.ndarray, dq: np.ndarray) -> LegKinematics:
        """The leg kinematics of the joint angles."""
        return self._leg.kinematics(q, dq)

    def reset(self, phase: Phase, t_s: float = 0.0) -> None:
        """Start (any phase but SAFE runs the law); time restarts at the next update."""
        self.state.phase = Phase.STANDING if phase != Phase.SAFE else Phase.SAFE
        self._t0 = None

    def force_safe(self, t_s: float) -> None:
        """Zero torque from now on."""
        self.state.phase = Phase.SAFE

    def elapsed(self, t_s: float) -> float:
        """Time since the first update after :meth:`reset` [s]."""
        if self._t0 is None:
            self._t0 = t_s
        return t_s - self._t0

    def update(self, t_s: float, q: np.ndarray, dq: np.ndarray, contact: bool, est: Any,
               kin: LegKinematics | None = None) -> np.ndarray:
        """The torques of this tick [N m]."""
        tau = self.tau
        t = self.elapsed(t_s)
        if self.state.phase == Phase.SAFE:
            tau[:] = 0.0
            return tau
        tau[0] = -self.kd * dq[0]
        tau[1] = -self.kd * dq[1]
        if self.setpoint is not None and self.kp:
            h, k = self.setpoint(t)
            tau[0] += self.kp * (h - q[0])
            tau[1] += self.kp * (k - q[1])
        if self.feedforward is not None:
            fh, fk = self.feedforward(t)
            tau[0] += fh
            tau[1] += fk
        return tau
