"""Drivers: the transports between the runtime and a rig, chosen by name, imported lazily.

``open_driver("sim", ...)`` imports only the simulated rig; ``pyads`` is imported only when the
ADS driver is used, ``can``/``moteus`` only for the CAN driver.
"""

from __future__ import annotations

import importlib
from typing import Any

from .base import Driver, DriverError, DriverTimeout, StaleData

__all__ = ["Driver", "DriverError", "DriverTimeout", "StaleData", "DRIVERS", "open_driver"]

DRIVERS: dict[str, tuple[str, str]] = {
    "sim": ("drivers.sim", "SimDriver"),
    "replay": ("drivers.replay", "ReplayDriver"),
    "ads": ("drivers.ads", "AdsDriver"),
    "can": ("drivers.can", "CanDriver"),
    "can-replay": ("drivers.can_replay", "CanReplayDriver"),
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
