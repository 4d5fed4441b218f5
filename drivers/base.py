"""The driver interface: open, read a measurement, write a command, close.

The base class does the shared work once: sequence-number checks (gaps are missed frames,
repeats or decreases are out-of-order data), state tracking, idempotent close, the context
manager. Subclasses implement the transport in ``_open``, ``_read_into``, ``_write`` and
``_close``, and their command-line options in :meth:`Driver.add_args` /
:meth:`Driver.from_args` (as moteus transports do). Units at this boundary are SI at the
actuator output; conversions (gear ratio, revolutions) happen inside the subclass, at the driver
edge. A driver whose device has no clock of its own stamps its samples with the runtime's
:class:`~hopper_rt.core.clock.Clock` (:meth:`Driver.use_clock`).

:class:`Plant` is what a simulated rig offers a driver (the hybrid simulator, the bring-up
levers): reset, one step per control period, the measurement and the true state.
"""

from __future__ import annotations

import argparse
import math
from abc import ABC, abstractmethod
from typing import TYPE_CHECKING, Any, Protocol

from hopper_rt.core.clock import Clock, MonotonicClock
from hopper_rt.core.errors import HopperError
from hopper_rt.core.types import Command, Measurement

if TYPE_CHECKING:
    import numpy as np

__all__ = ["Driver", "DriverError", "DriverTimeout", "StaleData", "Plant", "EngineDriver"]


class Plant(Protocol):
    """A simulated rig behind a driver.

    Attributes:
        q: the true generalized positions (the rail first when it has one).
        v: the true generalized velocities.
        measurement: what its sensors show now (filled in place by :meth:`step`).
        external_torque: hip/knee torques from outside (an operator's hand) [N m].

    """

    q: np.ndarray
    v: np.ndarray
    measurement: Measurement
    external_torque: np.ndarray

    def reset(self, q: np.ndarray) -> None:
        """Place the plant at rest at ``q``."""
        ...

    def step(self, tau_cmd_nm: np.ndarray) -> Measurement:
        """Advance one control period with the hip/knee torques ``tau_cmd_nm``."""
        ...


class DriverError(HopperError, RuntimeError):
    """The transport failed (connection lost, device fault, protocol error)."""


class DriverTimeout(DriverError, TimeoutError):
    """No answer within the driver's timeout."""


class StaleData(DriverError):
    """A measurement repeated or went backwards in sequence."""


class Driver(ABC):
    """Base class of all drivers.

    Attributes:
        name: the registry name.
        missed_frames: frames lost so far (sequence gaps).
        last_gap: frames missed before the last measurement.
        repeats: consecutive reads of the same frame (stale data when it grows).
        went_back: the last sequence number was lower than the one before.

    """

    name = "base"

    def __init__(self) -> None:
        self.clock: Clock = MonotonicClock()
        """Time source for samples without a device clock (the runtime injects its own)."""
        self.measurement = Measurement()
        self.is_open = False
        self._closed = False
        self._last_seq: int | None = None
        self.missed_frames = 0
        self.last_gap = 0
        self.out_of_order = 0
        self.repeats = 0
        """Consecutive reads that returned the same frame."""
        self.calibration: Any = None
        """A :class:`hopper_rt.robot.Calibration` applied to every measured position (zero
        offset and encoder sign relative to the torque direction)."""
        self.went_back = False

    # --- command line ---------------------------------------------------------------------------
    @classmethod  # noqa: B027 - optional: a driver without options adds none
    def add_args(cls, parser: argparse.ArgumentParser | Any) -> None:
        """Add this driver's command-line options (an argument group of its own; none here)."""

    @classmethod
    def from_args(cls, args: argparse.Namespace, robot_file: Any, limits: Any) -> Driver:
        """Build the driver from the parsed options, the robot file and the stage limits.

        Raises:
            DriverError: this driver cannot be built from the command line.

        """
        raise DriverError(f"driver '{cls.name}' has no command-line construction")

    # --- life cycle -----------------------------------------------------------------------------
    def use_clock(self, clock: Clock) -> None:
        """Stamp samples that have no device time with ``clock``.

        The runtime sets its own before the first read.
        """
        self.clock = clock

    def truth(self) -> tuple[float, float]:
        """Return the plant's rail height and speed at the last read [m, m/s].

        What a simulated rig knows and a real one does not: the rail encoder if any, else NaN.
        """
        return self.measurement.q_rail_m, math.nan

    def ticks_available(self) -> int | None:
        """How many ticks the source holds (a recorded log); None: it runs as long as asked."""
        return None

    def open(self) -> Driver:
        """Connect. Returns self."""
        if not self.is_open:
            self._open()
            self.is_open = True
            self._closed = False
        return self

    def read(self) -> Measurement:
        """Return the newest measurement (filled in place; sequence checked)."""
        if not self.is_open:
            raise DriverError(f"driver '{self.name}' is not open")
        m = self._read_into(self.measurement)
        cal = self.calibration
        if cal is not None:  # bench calibration, at the driver edge
            m.q[0] = cal.sign_hip * (m.q[0] - cal.zero_hip_rad)
            m.q[1] = cal.sign_knee * (m.q[1] - cal.zero_knee_rad)
            m.dq[0] *= cal.sign_hip
            m.dq[1] *= cal.sign_knee
        seq = m.seq
        self.last_gap = 0
        self.went_back = False
        if self._last_seq is not None:
            if seq == self._last_seq:
                self.repeats += 1  # no new frame yet (asynchronous clocks) or a stalled stream
            elif seq < self._last_seq:
                self.out_of_order += 1
                self.went_back = True
                self.repeats = 0
            else:
                self.repeats = 0
                if seq > self._last_seq + 1:
                    self.last_gap = seq - self._last_seq - 1
                    self.missed_frames += self.last_gap
        self._last_seq = seq
        return m

    def arm(self) -> None:  # noqa: B027 - optional hook
        """Get ready for the loop: the runtime calls it right before its first tick.

        E.g. to arm a PLC watchdog whose heartbeat must not pause between here and the first tick.
        """

    def reset_sequence(self) -> None:
        """Forget the last sequence number (after a read outside the loop, e.g. at start-up)."""
        self._last_seq = None
        self.repeats = 0

    def write(self, command: Command) -> None:
        """Send the hip/knee torque command."""
        if not self.is_open:
            raise DriverError(f"driver '{self.name}' is not open")
        self._write(command)

    def close(self) -> None:
        """Disconnect, writing zero torque first where the transport allows. Idempotent."""
        if self._closed:
            return
        self._closed = True
        if self.is_open:
            try:
                self._write(Command(enable=False))
            except Exception:  # noqa: BLE001, S110 - the transport is released regardless
                pass
            finally:
                self.is_open = False
                self._close()
        self.is_open = False

    def __enter__(self) -> Driver:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- transport ------------------------------------------------------------------------------
    @abstractmethod
    def _open(self) -> None: ...

    @abstractmethod
    def _read_into(self, m: Measurement) -> Measurement: ...

    @abstractmethod
    def _write(self, command: Command) -> None: ...

    def _close(self) -> None:  # noqa: B027 - optional hook
        """Release the transport."""


class EngineDriver(Driver):
    """A driver over another physics engine's plant (MuJoCo, PyBullet): no transport.

    Reading returns a copy of :attr:`sample`, the plant's latest measurement; writing holds the
    command's torques (zero when disabled) for one control period through :meth:`step`.
    """

    sample: Measurement

    def _open(self) -> None:
        pass

    def _read_into(self, m: Measurement) -> Measurement:
        m.copy_from(self.sample)
        m.estop, m.fault = False, ""
        return m

    def _write(self, command: Command) -> None:
        import numpy as np

        tau_cmd = np.array(command.tau_nm if command.enable else (0.0, 0.0), dtype=float)
        if not np.all(np.isfinite(tau_cmd)):
            raise DriverError(f"driver '{self.name}': non-finite torque command {tau_cmd}")
        self.step(tau_cmd)

    @abstractmethod
    def step(self, tau_cmd_nm: np.ndarray) -> Measurement:
        """Hold the hip/knee torque command [N m] for one control period; the new sample."""
