"""The data that crosses the driver boundary: one measurement in, one command out, per tick.

Both are preallocated and filled in place by drivers and by the runtime, so the 1 kHz tick
allocates nothing. Units are SI at the actuator output (angles in rad, torques in N m). numpy is
imported when the first one is made (the command line's parser imports the drivers' modules for
their options, and stays without numpy).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np


def _pair() -> np.ndarray:
    import numpy as np

    return np.zeros(2)

__all__ = ["Measurement", "Command", "float_view"]


def float_view(a: np.ndarray) -> memoryview[float]:
    """Element access to a preallocated float64 array, without numpy's per-element cost.

    A ``memoryview`` of the array's own memory (same shape; writes go into the array). The
    compiled core reads it as a typed memoryview (C loads and stores); in Python its item access
    is a few times cheaper than numpy's.
    """
    return a.data.cast("B").cast("d", a.shape)


@dataclass
class Measurement:
    """What a driver reads in one tick.

    Attributes:
        t_s: time stamp of the sample [s] (driver clock).
        seq: sequence number of the sample (monotonic; gaps are missed frames).
        q: hip and knee angles [rad] (2,).
        dq: hip and knee velocities [rad/s] (2,).
        tau_nm: hip and knee torques at the actuator output, as the drives report them (2,).
        contact: foot contact switches (any of the three closed).
        estop: e-stop input (True = pressed).
        q_rail_m: rail height if a rail encoder exists, NaN otherwise.
        fault: driver fault text, "" when healthy.

    """

    t_s: float = 0.0
    seq: int = 0
    q: np.ndarray = field(default_factory=_pair)
    dq: np.ndarray = field(default_factory=_pair)
    tau_nm: np.ndarray = field(default_factory=_pair)
    contact: bool = False
    estop: bool = False
    q_rail_m: float = math.nan
    fault: str = ""

    def copy_from(self, src: Measurement) -> Measurement:
        """Copy ``src`` into this measurement in place (the arrays keep their identity)."""
        self.t_s, self.seq = src.t_s, src.seq
        self.q[:] = src.q
        self.dq[:] = src.dq
        self.tau_nm[:] = src.tau_nm
        self.contact, self.estop = src.contact, src.estop
        self.q_rail_m, self.fault = src.q_rail_m, src.fault
        return self


@dataclass
class Command:
    """What the runtime writes in one tick: hip and knee torque setpoints [N m]."""

    tau_nm: np.ndarray = field(default_factory=_pair)
    enable: bool = True
