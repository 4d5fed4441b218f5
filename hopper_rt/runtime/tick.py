"""The fused tick: kinematics, estimator, controller and supervisor in one C++ call.

When the compiled core is built (``hopper_rt.core._modelcore``, with HopperModel's terms) and a
runtime's parts are the package's own :class:`~hopper_rt.control.controller.Controller`,
:class:`~hopper_rt.control.kalman.KalmanHeightEstimator` or
:class:`~hopper_rt.control.estimator.BallisticEstimator`, and
:class:`~hopper_rt.safety.supervisor.Supervisor`, :class:`~hopper_rt.runtime.loop.Runtime`
runs their C++ twins (``_tick_controller.cpp``, ``_tick_estimator.cpp``,
``_tick_supervisor.cpp``, composed by ``_tick_fused.cpp``) in one call a tick instead of the
three Python parts. Any other part (a bring-up pattern, a subclass) runs the Python tick.

The Python parts stay the reference and keep the state: the twins take it in at the start of
every run (:meth:`FusedTick.load`) and put it back at its end and on the tick the latch trips
(:meth:`FusedTick.store`), so everything else reads the Python objects as before (a study's stop
condition reads ``supervisor.latched`` during the run). ``HOPPER_RT_TICK_PYTHON=1`` runs the
Python parts (:data:`~hopper_rt.core.compiled.TICK_PYTHON_ENV`), and so does a part whose method
is replaced on the object or its class (the fault matrix's "test build" replaces the
supervisor's ``trip``; a test patches a method).
A run's ``target`` may move the controller's set-points (a study calls ``Controller.stand``):
the set-points are taken in again on every tick that has a target. tests/test_tick_fused.py runs
whole runs both ways and compares every log row.
"""

from __future__ import annotations

from typing import Any

from hopper_rt.control.controller import Controller
from hopper_rt.control.estimator import BallisticEstimator, HeightEstimator
from hopper_rt.control.kalman import KalmanHeightEstimator
from hopper_rt.core import compiled
from hopper_rt.safety.supervisor import Supervisor

__all__ = ["FusedTick", "fused_tick", "replaced_methods"]

_TWINNED = (Controller, KalmanHeightEstimator, BallisticEstimator, Supervisor)
_METHODS = {cls: {n: v for n, v in vars(cls).items() if callable(v)} for cls in _TWINNED}
"""Each twinned class's methods as imported: one replaced later (a test's patch) means the
Python parts run."""


class FusedTick:
    """The C++ twins of a runtime's three parts, and their fused tick.

    Args:
        ext: the compiled extension (:func:`~hopper_rt.core.compiled.tick_core`).
        controller: the phase controller (its model has the compiled terms).
        estimator: the Kalman or the ballistic height estimator.
        supervisor: the supervisor.

    """

    def __init__(self, ext: Any, controller: Controller, estimator: HeightEstimator,
                 supervisor: Supervisor) -> None:
        self.controller = controller
        self.estimator = estimator
        self.supervisor = supervisor
        self.controller_core = ext.ControllerCore(controller, controller.model._core)
        self.estimator_core = (ext.KalmanCore(estimator)
                               if isinstance(estimator, KalmanHeightEstimator)
                               else ext.BallisticCore(estimator))
        self.supervisor_core = ext.SupervisorCore(supervisor)
        self.core = ext.TickCore(self.controller_core, self.estimator_core,
                                 self.supervisor_core)
        self.tick = self.core.tick
        """One tick (``meas, missed_frames, stale_ticks, out_of_order, overrun, lateness_s,
        stall_s``); its values go to :attr:`result`."""
        self.load_setpoints = self.core.load_setpoints
        """Take the controller's set-points in (``state.target_m``, the standing pose and
        gains): after a run's ``target`` moved them."""
        self.result = self.core.result
        """The last tick's values, in ``TICK_RESULT_FIELDS`` order (a view of the core's memory):
        out (2), command (2), phase, y_m, dy_m_s, var_y, target_m, latched, first fault code,
        var_dy, rail_friction_n_s_m, flight."""

    def load(self) -> None:
        """Take the Python parts' state in (the start of a run)."""
        self.controller_core.load(self.controller)
        self.estimator_core.load(self.estimator)
        self.supervisor_core.load(self.supervisor)

    def store(self) -> None:
        """Put the state back into the Python parts (the end of a run, a trip)."""
        self.controller_core.store(self.controller)
        self.estimator_core.store(self.estimator)
        self.supervisor_core.store(self.supervisor)


def replaced_methods(controller: Any, estimator: Any, supervisor: Any) -> str:
    """Say which of the parts' methods is replaced on the object or its class ("" if none).

    E.g. the fault matrix's "test build" whose latch does nothing; the runtime asks again at
    the start of every run (a caller may replace one after building it).
    """
    for name, part in (("controller", controller), ("estimator", estimator),
                       ("supervisor", supervisor)):
        cls = type(part)
        patched = sorted({n for n, v in getattr(part, "__dict__", {}).items()
                          if callable(v) and callable(getattr(cls, n, None))}
                         | {n for n, v in _METHODS.get(cls, {}).items()
                            if vars(cls).get(n) is not v})
        if patched:
            return f"the {name}'s {', '.join(patched)} is replaced"
    return ""


def fused_tick(controller: Any, estimator: HeightEstimator,
               supervisor: Supervisor) -> tuple[FusedTick | None, str]:
    """Return the fused tick of these parts, or None and why the Python parts run."""
    ext, why = compiled.tick_core()
    if ext is None:
        return None, why
    if type(controller) is not Controller:
        return None, f"the controller is a {type(controller).__name__}"
    if type(estimator) not in (KalmanHeightEstimator, BallisticEstimator):
        return None, f"the estimator is a {type(estimator).__name__}"
    if type(supervisor) is not Supervisor:
        return None, f"the supervisor is a {type(supervisor).__name__}"
    why = replaced_methods(controller, estimator, supervisor)
    if why:
        return None, why
    if controller.model._core is None:
        return None, f"the controller's model runs the {controller.model.terms_core} terms"
    return FusedTick(ext, controller, estimator, supervisor), ""
