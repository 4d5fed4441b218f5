"""The simulated rig as a driver: each ``write`` advances the plant one control period."""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from hopper_rt.core.robot import RobotConfig
from hopper_rt.core.sim import SimOptions, Simulator
from hopper_rt.core.types import Command, Measurement
from hopper_rt.drivers.base import Driver, DriverError, Plant

__all__ = ["SimDriver", "PlantChannels"]


class SimDriver(Driver):
    """Driver over a :class:`~hopper_rt.drivers.base.Plant`.

    By default the hybrid simulator (:class:`hopper_rt.core.sim.Simulator`) standing at
    ``start_angle_rad``.

    Args:
        robot: the plant's robot (for the default simulator).
        options: simulator options (for the default simulator).
        start_q: initial configuration (default: standing at ``start_angle_rad``; required
            with ``plant``).
        start_angle_rad: hip angle of the default standing start.
        plant: another plant (the bring-up levers, a prepared simulator).

    """

    name = "sim"

    def __init__(self, robot: RobotConfig | None = None, options: SimOptions | None = None,
                 start_q: np.ndarray | None = None, start_angle_rad: float = 1.0,
                 plant: Plant | None = None) -> None:
        super().__init__()
        if plant is None:
            if robot is None:
                raise DriverError("the sim driver needs a robot or a plant")
            sim = Simulator(robot, options)
            if start_q is None:
                start_q = sim.model.neutral(start_angle_rad)
            plant = sim
        elif start_q is None:
            raise DriverError("the sim driver needs start_q with a plant of its own")
        self.sim: Plant = plant
        self._start_q = np.array(start_q, dtype=float)
        self._zero = np.zeros(2)
        self._truth = (float("nan"), float("nan"))

    @classmethod
    def from_args(cls, args: argparse.Namespace, robot_file: Any, limits: Any) -> SimDriver:
        """Return the simulated rig standing at the controller's start angle."""
        return cls(robot_file.robot, SimOptions(actuator_limits=args.actuator_limits,
                                                control_period_s=args.period),
                   start_angle_rad=robot_file.controller.touchdown.start_angle_rad)

    def truth(self) -> tuple[float, float]:
        """Return the plant's rail height and speed at the last read (NaN without a rail)."""
        return self._truth

    def _open(self) -> None:
        self.sim.reset(self._start_q)

    def _read_into(self, m: Measurement) -> Measurement:
        m.copy_from(self.sim.measurement)
        m.estop, m.fault = False, ""
        q, v = self.sim.q, self.sim.v
        self._truth = (float(q[0]), float(v[0])) if len(q) == 3 else (float("nan"),) * 2
        return m

    def _write(self, command: Command) -> None:
        self.sim.step(command.tau_nm if command.enable else self._zero)


class PlantChannels:
    """The simulated plant's channels for a study's record (the runtime's truth and extras).

    Its true state at the tick's read (the runtime's truth callable, called right after the
    read), and the torque it applied and the ground force of the step the tick's write made
    (read after the write). The runtime writes the same channels itself when it runs the
    simulated rig in blocks (:meth:`hopper_rt.runtime.loop.Runtime.run`).
    """

    columns = ["true_q_hip", "true_q_knee", "true_dq_hip", "true_dq_knee", "tau_applied_hip",
               "tau_applied_knee", "grf_x", "grf_y"]

    def __init__(self, plant: Any) -> None:
        self.plant = plant
        self.q = np.zeros(3)
        self.v = np.zeros(3)

    def truth(self) -> tuple[float, float]:
        """Keep the true state of this tick's read; return the rail's (for the log)."""
        self.q[:] = self.plant.q
        self.v[:] = self.plant.v
        return float(self.q[0]), float(self.v[0])

    def values(self) -> tuple[float, ...]:
        """Return the channels of this tick's row."""
        q, v, ta, f = self.q, self.v, self.plant.tau_applied, self.plant.grf
        return (float(q[1]), float(q[2]), float(v[1]), float(v[2]), float(ta[0]), float(ta[1]),
                float(f[0]), float(f[1]))
