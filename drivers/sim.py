"""The simulated rig as a driver: each ``write`` advances the simulator one control period."""

from __future__ import annotations

import numpy as np
from hopper_rt.drivers.base import Driver

from hopper_rt.core.robot import RobotConfig
from hopper_rt.core.sim import SimOptions, Simulator
from hopper_rt.core.types import Command, Measurement

__all__ = ["SimDriver"]


class SimDriver(Driver):
    """Driver over :class:`hopper_rt.sim.Simulator`.

    Args:
        robot: the plant.
        options: simulator options.
        start_q: initial configuration (default: standing at ``start_angle_rad``).
        start_angle_rad: hip angle of the default standing start.
    """

    name = "sim"

    def __init__(self, robot: RobotConfig, options: SimOptions | None = None,
                 start_q: np.ndarray | None = None, start_angle_rad: float = 1.0,
                 plant: object | None = None) -> None:
        super().__init__()
        # any plant with reset/step/measurement (the simulator, or the bring-up levers)
        self.sim = plant if plant is not None else Simulator(robot, options)
        self._start_q = start_q
        self._start_angle = start_angle_rad
        self._zero = np.zeros(2)

    def _open(self) -> None:
        if self._start_q is not None:
            self.sim.reset(self._start_q)
        elif hasattr(self.sim, "model") and hasattr(self.sim.model, "neutral"):
            self.sim.reset(self.sim.model.neutral(self._start_angle))

    def _read_into(self, m: Measurement) -> Measurement:
        s = self.sim.measurement
        m.t_s = s.t_s
        m.seq = s.seq
        m.q[:] = s.q
        m.dq[:] = s.dq
        m.tau_nm[:] = s.tau_nm
        m.contact = s.contact
        m.estop = False
        m.q_rail_m = s.q_rail_m
        m.fault = ""
        return m

    def _write(self, command: Command) -> None:
        self.sim.step(command.tau_nm if command.enable else self._zero)
