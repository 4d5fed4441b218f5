"""The software safety layer: a supervisor between the controller and the driver.

Not a safety-rated function. The protections that must also exist below the PC (PLC heartbeat
watchdog and torque clamp, the drives' own limits, the hardware e-stop on safe torque off) are
listed in the README.
"""

from __future__ import annotations

from hopper_rt.safety.config import SafetyConfig, StageLimits
from hopper_rt.safety.supervisor import Fault, Supervisor, TripCode

__all__ = ["SafetyConfig", "StageLimits", "Supervisor", "Fault", "TripCode"]
