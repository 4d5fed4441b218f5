"""Names the library and the command line share, importable without numpy or Pinocchio.

``hopper --help`` builds every subcommand's options from these, so they live in a module that
imports nothing heavy; the library modules that own each concept import them from here.
"""

from __future__ import annotations

__all__ = ["STAGES", "ACTUATOR_LIMITS", "DEFAULT_ACTUATOR_LIMITS", "ACTUATOR_LIMITS_HELP"]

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
