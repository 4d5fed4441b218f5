"""Names the library and the command line share, importable without numpy or Pinocchio.

``hopper --help`` builds every subcommand's options from these, so they live in a module that
imports nothing heavy; the library modules that own each concept import them from here.
"""

from __future__ import annotations

__all__ = ["STAGES", "ACTUATOR_LIMITS", "DEFAULT_ACTUATOR_LIMITS", "ACTUATOR_LIMITS_HELP",
           "PLANTS", "DEFAULT_PLANT", "PLANT_HELP", "ADS_TCP_PORT", "PLC_CLOCKS",
           "PLC_WATCHDOG_CYCLES", "CAN_PROTOCOLS"]

STAGES = ("dummy", "one-actuator", "hanging", "ground")
"""The bring-up stages, in order (thesis 6.1); each has its ``[safety.STAGE]`` limits."""

ACTUATOR_LIMITS = ("all", "torque", "none")
"""What the simulated plant enforces: ``all`` (the clutch limit ``T_slip - I_act qdd`` and the
57 rpm output speed: what the rig's actuators have), ``torque`` (the clutch torque only), or
``none``."""

DEFAULT_ACTUATOR_LIMITS = "torque"
"""The one default of ``hopper run``, ``sim``, ``experiment`` and sweep specs: what the thesis's
PyBullet runs enforced. Its URDF carries the 57 rpm velocity limit, but PyBullet's torque
control does not apply a URDF velocity limit, so its chapter-5 figures (1.15-2.5 m jumps) are
torque-limited only; ``all`` (what the rig's actuators impose) leaves jumps of ~0.9 m."""

ACTUATOR_LIMITS_HELP = (f"actuator limits the simulated plant enforces: torque (the clutch torque; "
                        f"what the thesis's PyBullet runs enforced), all (torque and the 57 rpm "
                        f"output speed: what the rig's motors have), none; default "
                        f"{DEFAULT_ACTUATOR_LIMITS}")
"""The ``--actuator-limits`` help text of every command that has the option."""

PLANTS = ("ours", "thesis")
"""The simulated plant's actuator physics: ``ours`` (the rotor inertia of the ``armature`` effect
in the dynamics, the clutch carrying ``tau - I_rotor qdd`` and slipping beyond ``T_slip``) or
``thesis`` (thesis 5.1.2: the actuator inertia kept out of the dynamics and applied only as the
torque limit ``T_slip - I_act qdd``, solved at each instant)."""

DEFAULT_PLANT = "ours"
"""The plant of every simulated run unless ``--plant`` says otherwise."""

PLANT_HELP = ("the simulated actuator physics: ours (rotor inertia in the dynamics, the clutch "
              "slips beyond its torque) or thesis (thesis 5.1.2: actuator inertia out of the "
              "dynamics, applied as the torque limit 270 N m - I_act qdd; the speed limit only "
              f"with --actuator-limits all); default {DEFAULT_PLANT}")
"""The ``--plant`` help text."""

ADS_TCP_PORT = 48898
"""The ADS/TCP port of a TwinCAT router (and of pyads's test server)."""

PLC_CLOCKS = ("sync", "lockstep", "free")
"""The emulated PLC task's clocks (:class:`hopper_rt.drivers.plc_emulator.PlcEmulator`)."""

PLC_WATCHDOG_CYCLES = 20
"""The PLC program's heartbeat watchdog: cycles without a new heartbeat (``nWatchdogCycles``)."""

CAN_PROTOCOLS = ("moteus", "mit")
"""The CAN servo protocols (``drivers/moteus_frames.py``, ``drivers/mit.py``)."""
