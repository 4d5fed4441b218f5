"""Drivers: the transports between the runtime and a rig, chosen by name, imported lazily.

``driver_class("sim")`` imports only the simulated rig's module; ``pyads`` is imported only when
the ADS driver connects, ``can``/``moteus`` only when the CAN driver opens, ``mujoco`` only for
the MuJoCo rig. Each driver class builds itself from the command line (``from_args``).
"""

from __future__ import annotations

import importlib
from typing import Any

from hopper_rt.drivers.base import Driver, DriverError, DriverTimeout, Plant, StaleData

__all__ = ["Driver", "DriverError", "DriverTimeout", "StaleData", "Plant", "DRIVERS",
           "driver_class", "open_driver"]

DRIVERS: dict[str, tuple[str, str]] = {
    "sim": ("hopper_rt.drivers.sim", "SimDriver"),
    "replay": ("hopper_rt.drivers.replay", "ReplayDriver"),
    "ads": ("hopper_rt.drivers.ads", "AdsDriver"),
    "can": ("hopper_rt.drivers.can", "CanDriver"),
    "can-replay": ("hopper_rt.drivers.can_replay", "CanReplayDriver"),
    "mujoco": ("hopper_rt.drivers.mujoco", "MujocoDriver"),
}
"""Driver name -> (module, class)."""


def driver_class(name: str) -> type[Driver]:
    """The driver class registered as ``name`` (its module imported now)."""
    if name not in DRIVERS:
        raise DriverError(f"unknown driver '{name}'; available: {sorted(DRIVERS)}")
    module, cls = DRIVERS[name]
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as err:
        raise DriverError(f"driver '{name}' is not available here: {err}") from err
    return getattr(mod, cls)


def open_driver(name: str, **kwargs: Any) -> Driver:
    """Instantiate (not yet open) the driver ``name`` with ``kwargs`` (an unknown keyword is a
    TypeError naming it: a misspelled option is never ignored)."""
    return driver_class(name)(**kwargs)
