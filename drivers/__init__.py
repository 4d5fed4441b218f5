"""Drivers: the transports between the runtime and a rig, chosen by name, imported lazily.

``open_driver("sim", ...)`` imports only the simulated rig; ``pyads`` is imported only when the
ADS driver is used, ``can``/``moteus`` only for the CAN driver, ``mujoco`` only for the MuJoCo
rig.
"""

from __future__ import annotations

import importlib
from typing import Any

from hopper_rt.drivers.base import Driver, DriverError, DriverTimeout, StaleData

__all__ = ["Driver", "DriverError", "DriverTimeout", "StaleData", "DRIVERS", "open_driver"]

DRIVERS: dict[str, tuple[str, str]] = {
    "sim": ("hopper_rt.drivers.sim", "SimDriver"),
    "replay": ("hopper_rt.drivers.replay", "ReplayDriver"),
    "ads": ("hopper_rt.drivers.ads", "AdsDriver"),
    "can": ("hopper_rt.drivers.can", "CanDriver"),
    "can-replay": ("hopper_rt.drivers.can_replay", "CanReplayDriver"),
    "mujoco": ("hopper_rt.drivers.mujoco", "MujocoDriver"),
}
"""Driver name -> (module, class)."""


def open_driver(name: str, **kwargs: Any) -> Driver:
    """Instantiate (not yet open) the driver ``name`` with ``kwargs``."""
    if name not in DRIVERS:
        raise DriverError(f"unknown driver '{name}'; available: {sorted(DRIVERS)}")
    module, cls = DRIVERS[name]
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as err:
        raise DriverError(f"driver '{name}' is not available here: {err}") from err
    return getattr(mod, cls)(**kwargs)
