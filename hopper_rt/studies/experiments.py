"""The thesis's simulation experiments (chapter 5), each next to the thesis's figures.

``hopper experiment stiffness|friction|drop|trampoline``; all take ``--actuator-limits``
(default ``all``), ``--rail-friction`` and ``--added-mass`` overrides, print a table with the
thesis's numbers beside ours, write logs and a PNG plot, and have ``--json``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from hopper_rt.control.controller import Controller, Phase
from hopper_rt.core.metrics import nrmse
from hopper_rt.core.model import HopperModel
from hopper_rt.core.robot import RobotConfig
from hopper_rt.core.sim import SimOptions, Simulator, plant_robot
from hopper_rt.safety.config import StageLimits
from hopper_rt.studies.scenario import run_jumping, study_limits

__all__ = ["impedance_step", "max_continuous_apex", "stiffness_experiment",
           "friction_experiment", "drop_experiment", "trampoline_experiment", "THESIS"]

THESIS: dict[str, Any] = {
    "stiffness": {"max_added_mass": 50.0, "stiffness": 2116.0, "k_bar": 14.25,
                  "rows": [(0, 121, 0.815, 0.0612), (15, 289, 1.94, 0.07), (30, 484, 3.26, 0.0707),
                           (45, 1444, 9.72, 0.0999), (50, 2116, 14.25, 0.134)]},
    "friction": {0.0: {"h_bar": 2.8}, 1.5: {"h_bar": 1.5}, 2.28: {"max_apex": 1.15, "h_bar": 1.28}},
    "drop": [(0.0, 0.0, 3.2), (0.0, 15.0, 1.5), (0.5, 0.0, math.inf), (0.5, 15.0, math.inf),
             (0.5, 32.0, 1.5)],
}
"""Figures reported in the thesis (Table 5.2, 5.3, Fig. 5.7, experiment 6.1.4)."""


# --- impedance step (thesis 5.3.2) ------------------------------------------------------------
class _RailAfterStep:
    """The hip height after each tick's plant step (what the step experiment is judged on)."""

    columns = ["q_rail_after_step"]

    def __init__(self, sim: Simulator) -> None:
        self.sim = sim

    def values(self) -> tuple[float]:
        return (float(self.sim.q[0]),)


class _StepTarget:
    """Low stand for ``n_hold`` ticks, then the high one (the controller's set-point)."""

    def __init__(self, ctl: Controller, n_hold: int, high_m: float, stiffness: float) -> None:
        self.ctl, self.n_hold, self.high, self.k = ctl, n_hold, high_m, stiffness
        self.i = 0

    def __call__(self, t: float) -> float:
        if self.i == self.n_hold:
            self.ctl.stand(self.high, k=self.k, d=0.0)
        self.i += 1
        return self.ctl.state.target_m


def impedance_step(robot: RobotConfig, controller: Any, *, added_mass_kg: float,
                   stiffness: float, options: SimOptions, limits: StageLimits,
                   low_m: float = 0.35, high_m: float = 0.8, hold_s: float = 1.0,
                   step_s: float = 2.0) -> dict[str, Any]:
    """Step the impedance low -> high without damping (thesis 5.3.2).

    Through the tick pipeline (supervisor with ``limits``) on a fake clock. Returns NRMSE of the
    hip height over the step, whether it succeeded (NRMSE < 0.2, no slip, no knee contact, no
    safety trip) and the trace.
    """
    from hopper_rt.drivers.sim import SimDriver
    from hopper_rt.logs.store import LOG_COLUMNS, MemoryLog
    from hopper_rt.runtime.pipeline import build_estimator, build_runtime

    opts = dataclasses.replace(options, extra_payload_kg=options.extra_payload_kg + added_mass_kg)
    limits = study_limits(limits, opts)
    period = opts.control_period_s
    sim = Simulator(robot, opts)
    model = HopperModel(plant_robot(robot, opts), extra_payload_kg=opts.extra_payload_kg)
    ctl = Controller(model, controller)
    ctl.stand(low_m, k=stiffness, d=0.0)
    drv = SimDriver(plant=sim, start_q=sim.model.neutral(ctl.state.stand_angle_rad))
    n_hold = int(hold_s / period)
    n = n_hold + int(step_s / period)
    rail = _RailAfterStep(sim)
    log = MemoryLog(LOG_COLUMNS + rail.columns, n)
    with drv:
        rt = build_runtime(None, drv, limits=limits, period_s=period, controller=ctl,
                           model=model, sink=log, extras=rail,
                           estimator=build_estimator(controller.estimator, robot, model, period,
                                                     contact=controller.contact),
                           target=_StepTarget(ctl, n_hold, high_m, stiffness))
        rt.start(Phase.STANDING, height_m=float(sim.q[0]))
        collapsed = []

        def stop() -> bool:
            if any(ev.kind == "knee_contact" for ev in sim.events[-2:]) or rt.supervisor.latched:
                collapsed.append(log.n - 1)  # this tick's row is the last
                return True
            return False

        rt.run(ticks=n, until=stop)
    y = np.zeros(n)
    yd = np.where(np.arange(n) < n_hold, low_m, high_m)
    y[:log.n] = log.column("q_rail_after_step")
    if collapsed:
        y[collapsed[0]:] = 0.0
    seg = slice(n_hold, n)
    err = nrmse(yd[seg], y[seg]) if np.mean(y[seg]) > 0 else math.inf
    # The thesis's slip criteria (5.2.2): knee-ground contact and foot vibration.
    slips = [ev for ev in sim.events if ev.kind in ("knee_contact", "foot_vibration")]
    tripped = rt.supervisor.latched
    fault = rt.supervisor.first_fault
    ok = bool(err < 0.2 and not slips and sim.in_contact and not tripped)
    return {"nrmse": err, "success": ok, "slips": len(slips), "y": y, "y_des": yd,
            "t": np.arange(n) * opts.control_period_s,
            "safety_trip": fault.describe() if tripped and fault is not None else None}


def stiffness_experiment(robot: RobotConfig, controller: Any, options: SimOptions,
                         limits: StageLimits,
                         masses: list[float] | None = None,
                         stiffnesses: list[float] | None = None,
                         progress: Any = None) -> dict[str, Any]:
    """Find Table 5.2: for each added mass the softest stiffness that completes the step.

    And the heaviest mass some stiffness still completes.
    """
    masses = masses if masses is not None else [0, 15, 30, 45, 50, 55, 60, 65, 70, 80, 90]
    ks = stiffnesses if stiffnesses is not None else list(np.geomspace(60, 6000, 41))
    m_leg = robot.total_mass_kg
    rows = []

    def softest(ma: float) -> tuple[float, dict[str, Any]] | None:
        for k in ks:
            r = impedance_step(robot, controller, added_mass_kg=ma, stiffness=k, options=options,
                               limits=limits)
            if r["success"]:
                return k, r
        return None

    def row(ma: float, found: tuple[float, dict[str, Any]] | None) -> dict[str, Any]:
        if found is None:
            return {"added_mass": ma, "stiffness": None, "k_bar": None, "nrmse": None,
                    "success": False}
        k, r = found
        return {"added_mass": ma, "stiffness": round(float(k), 1),
                "k_bar": round(float(k * robot.leg_length_m / (m_leg * robot.gravity_m_s2)), 3),
                "nrmse": round(float(r["nrmse"]), 4), "success": True, "_trace": r}

    last_ok, first_bad = None, None
    for i, ma in enumerate(masses):
        found = softest(ma)
        rows.append(row(ma, found))
        if progress:
            progress(0.7 * (i + 1) / len(masses))
        if found is None:
            first_bad = ma
            break
        last_ok = ma
    # refine the limit by bisection (2 kg resolution)
    if last_ok is not None and first_bad is not None:
        lo, hi = last_ok, first_bad
        while hi - lo > 2.0:
            mid = round(0.5 * (lo + hi), 1)
            found = softest(mid)
            rows.append(row(mid, found))
            lo, hi = (mid, hi) if found is not None else (lo, mid)
            if progress:
                progress(min(0.99, 0.7 + 0.3 * (1 - (hi - lo) / (first_bad - last_ok))))
    rows.sort(key=lambda r: r["added_mass"])
    ok = [r for r in rows if r["success"]]
    best = max(ok, key=lambda r: r["added_mass"]) if ok else None
    return {"max_added_mass": best["added_mass"] if best else None,
            "stiffness": best["stiffness"] if best else None,
            "k_bar": best["k_bar"] if best else None, "rows": rows,
            "k_bar_mass_kg": m_leg,
            "thesis": THESIS["stiffness"]}


# --- continuous jumping limits ---------------------------------------------------------------
def max_continuous_apex(robot: RobotConfig, controller: Any, options: SimOptions,
                        limits: StageLimits, *,
                        duration_s: float = 10.0, target_m: float = 3.0) -> dict[str, Any]:
    """Thesis 5.4.1: aim at 3 m; the apex the leg repeats without slipping."""
    res = run_jumping(robot, controller, duration_s=duration_s, options=options, target=target_m,
                      limits=limits)
    apexes = res.apex_heights
    steady = apexes[2:] if len(apexes) > 3 else apexes
    slips = len(res.slips)
    value = float(np.median(steady)) if len(steady) and not res.failed else 0.0
    return {"max_apex": round(value, 4), "jumps": int(len(apexes)), "slips": slips,
            "failed": res.failed, "result": res}


def friction_experiment(robot: RobotConfig, controller: Any, options: SimOptions,
                        limits: StageLimits,
                        frictions: list[float] | None = None, masses: list[float] | None = None,
                        progress: Any = None) -> dict[str, Any]:
    """Fig. 5.7: max continuous apex vs rail friction for 0 and 15 kg added."""
    frictions = frictions if frictions is not None else [0.0, 0.5, 1.0, 1.5, 2.28, 3.0]
    masses = masses if masses is not None else [0.0, 15.0]
    rows = []
    total = len(frictions) * len(masses)
    for i, (ma, b) in enumerate((ma, b) for ma in masses for b in frictions):
        opts = dataclasses.replace(options, rail_friction_n_s_m=b,
                                   extra_payload_kg=options.extra_payload_kg + ma)
        r = max_continuous_apex(robot, controller, opts, limits)
        th = THESIS["friction"].get(b) if ma == 0 else None
        rows.append({"rail_friction": b, "added_mass": ma, "max_apex": r["max_apex"],
                     "h_bar": round(r["max_apex"] / robot.leg_length_m, 3), "slips": r["slips"],
                     "thesis_h_bar": th.get("h_bar") if th else None, "_result": r["result"]})
        if progress:
            progress((i + 1) / total)
    return {"rows": rows}


def drop_experiment(robot: RobotConfig, controller: Any, options: SimOptions,
                    limits: StageLimits,
                    cases: list[tuple[float, float]] | None = None,
                    heights: list[float] | None = None, progress: Any = None) -> dict[str, Any]:
    """Table 5.3: the highest drop with a slip-free landing followed by a controlled jump."""
    cases = cases if cases is not None else [(b, m) for b, m, _ in THESIS["drop"]]
    heights = heights if heights is not None else [1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 5.0, 6.0]
    rows = []
    for ci, (b, ma) in enumerate(cases):
        opts = dataclasses.replace(options, rail_friction_n_s_m=b,
                                   extra_payload_kg=options.extra_payload_kg + ma)
        best = None
        for h in heights:
            res = run_jumping(robot, controller, duration_s=h ** 0.5 * 0.7 + 3.0, options=opts,
                              limits=limits,
                              target=1.5, start_height_m=h)
            ok = not res.slips and not res.failed and len(res.apex_heights) >= 1
            if not ok:
                break
            best = h
        thesis = next((d for bb, mm, d in THESIS["drop"] if bb == b and mm == ma), None)
        rows.append({"rail_friction": b, "added_mass": ma, "max_drop_height": best,
                     "tested_up_to": heights[-1],
                     "thesis_max_drop_height": None if thesis is None or math.isinf(thesis)
                     else thesis,
                     "thesis_unbounded": bool(thesis is not None and math.isinf(thesis))})
        if progress:
            progress((ci + 1) / len(cases))
    return {"rows": rows}


def trampoline_experiment(robot: RobotConfig, controller: Any, options: SimOptions,
                          limits: StageLimits,
                          stiffnesses: list[float] | None = None, progress: Any = None
                          ) -> dict[str, Any]:
    """Fig. 5.23: improvement of the max apex on a trampoline vs ground stiffness."""
    ks = stiffnesses if stiffnesses is not None else [1000, 1500, 2000, 3000, 5000, 8000, 12000,
                                                      20000, 35000, 60000, 100000]
    ground = max_continuous_apex(robot, controller, options, limits)["max_apex"]
    rows = []
    for i, k in enumerate(ks):
        r_tr = dataclasses.replace(robot, contact=dataclasses.replace(
            robot.contact, ground="trampoline", trampoline_stiffness_n_m=float(k)))
        c_tr = dataclasses.replace(controller, trampoline=dataclasses.replace(
            controller.trampoline, enabled=True, stiffness_n_m=float(k),
            height_m=robot.contact.trampoline_height_m))
        r = max_continuous_apex(r_tr, c_tr, dataclasses.replace(options, ground="trampoline"),
                                limits)
        imp = (r["max_apex"] - ground) / ground * 100 if ground > 0 else math.nan
        rows.append({"stiffness": k, "max_apex": r["max_apex"], "improvement_pct": round(imp, 2),
                     "slips": r["slips"], "failed": r["failed"]})
        if progress:
            progress((i + 1) / len(ks))
    best = max(rows, key=lambda r: r["improvement_pct"])
    interior = best is not rows[-1] and best is not rows[0]
    return {"ground_max_apex": ground, "rows": rows, "best_stiffness": best["stiffness"],
            "best_improvement_pct": best["improvement_pct"], "optimum_inside_range": interior}


# --- CLI --------------------------------------------------------------------------------------
