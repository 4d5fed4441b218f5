"""HopperModel's Pinocchio terms: the compiled path (C++) against the Python path, one process.

The states are those of a closed-loop jumping run on the simulated Ghent rig (its measured
joints, as the controller sees them). Two models of the same robot, one on each path
(``compiled_terms=False`` is the Python/Pinocchio reference), are timed in alternating rounds
so both see the same moments of a shared machine, in CPU time of this thread:

- per call: every term method of :class:`~hopper_rt.core.model.HopperModel`, over the states;
- per tick: the terms the controller asks for in each tick of the run, as it asks
  (``leg_terms`` every tick, at the hip-origin state; ``pinned_foot_terms`` at the pinned-foot
  state on the stance ticks: touchdown and lift-off).

Reported: the median over rounds per path [us] and the ratio Python / compiled.

    python tools/terms_bench.py [--rounds 7] [--seconds 3] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from hopper_rt.control.controller import Phase
from hopper_rt.core.model import HopperModel
from hopper_rt.robots import load_robot
from hopper_rt.studies.scenario import run_jumping

CALLS: dict[str, Callable[[HopperModel, np.ndarray, np.ndarray, np.ndarray], Any]] = {
    "leg_terms": lambda m, q, v, a: m.leg_terms(q, v),
    "pinned_foot_terms": lambda m, q, v, a: m.pinned_foot_terms(q, v),
    "mass_matrix": lambda m, q, v, a: m.mass_matrix(q),
    "mass_matrix_inverse": lambda m, q, v, a: m.mass_matrix_inverse(q),
    "bias": lambda m, q, v, a: m.bias(q, v),
    "gravity_force": lambda m, q, v, a: m.gravity_force(q),
    "inverse_dynamics": lambda m, q, v, a: m.inverse_dynamics(q, v, a),
    "inverse_dynamics_terms": lambda m, q, v, a: m.inverse_dynamics_terms(q, v, a),
    "forward_dynamics": lambda m, q, v, a: m.forward_dynamics(q, v, a),
    "com_height_rate": lambda m, q, v, a: m.com_height_rate(q, v),
    "energy": lambda m, q, v, a: m.energy(q, v),
    "foot_position_world": lambda m, q, v, a: m.foot_position_world(q),
    "jacobian_foot_world": lambda m, q, v, a: m.jacobian_foot_world(q),
    "foot_in_hip_and_jacobian": lambda m, q, v, a: m.foot_in_hip_and_jacobian(q),
    "foot_drift_world": lambda m, q, v, a: m.foot_drift_world(q, v),
}
"""What is timed per call (the tick's two first)."""

STANCE = (int(Phase.TOUCHDOWN), int(Phase.LIFTOFF))


def tick_inputs(model: HopperModel, seconds: float
                ) -> list[tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]]:
    """The controller's arguments of each tick of a jumping run.

    ``(q_leg, v_leg, q_pinned, v_pinned)``; the pinned-foot pair is None off stance. Built as
    :meth:`hopper_rt.control.controller.Controller.kinematics` and ``_stance_maps`` build them.
    """
    rf = load_robot(model.robot.name)
    res = run_jumping(rf.robot, rf.controller, duration_s=seconds, limits=rf.safety.ground)
    if res.failed:
        raise SystemExit(f"terms_bench: the jumping run failed: {res.failed}")
    ticks = []
    for q, dq, phase in zip(res.q_meas, res.dq_meas, res.phase, strict=True):
        q_leg = np.array([0.0, q[0], q[1]])
        v_leg = np.array([0.0, dq[0], dq[1]])
        if int(phase) in STANCE:
            fx, fy, jx, jy, _, _ = model.leg_terms(q_leg, v_leg)
            vy = -(jy[1] * dq[0] + jy[2] * dq[1])
            ticks.append((q_leg, v_leg, np.array([-fy, q[0], q[1]]), np.array([vy, dq[0], dq[1]])))
        else:
            ticks.append((q_leg, v_leg, None, None))
    return ticks


def time_calls(model: HopperModel, name: str, states: list[tuple[np.ndarray, ...]]) -> float:
    """CPU time of one call of ``name`` [us], over the states."""
    call = CALLS[name]
    t0 = time.thread_time()
    for q, v, a in states:
        call(model, q, v, a)
    return (time.thread_time() - t0) / len(states) * 1e6


def time_ticks(model: HopperModel, ticks: list[tuple[Any, ...]]) -> float:
    """CPU time of the controller's terms of one tick [us], over the run's ticks."""
    leg, pinned = model.leg_terms, model.pinned_foot_terms
    t0 = time.thread_time()
    for q_leg, v_leg, q_pin, v_pin in ticks:
        leg(q_leg, v_leg)
        if q_pin is not None:
            pinned(q_pin, v_pin)
    return (time.thread_time() - t0) / len(ticks) * 1e6


def main(argv: list[str] | None = None) -> int:
    """Time both paths; print the table (or ``--json``)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=7, help="alternating rounds (default 7)")
    ap.add_argument("--seconds", type=float, default=3.0,
                    help="length of the jumping run whose ticks are timed [s] (default 3)")
    ap.add_argument("--json", action="store_true", help="print JSON instead of the table")
    args = ap.parse_args(argv)
    robot = load_robot("ghent").robot
    models = {"python": HopperModel(robot, compiled_terms=False), "compiled": HopperModel(robot)}
    if models["compiled"].terms_core != "compiled (C++)":
        raise SystemExit(f"terms_bench: no compiled terms here: {models['compiled'].terms_core}")
    print(f"terms_bench: recording a {args.seconds:g} s jumping run ...", file=sys.stderr)
    ticks = tick_inputs(models["python"], args.seconds)
    rng = np.random.default_rng(0)
    states = [(q_pin if q_pin is not None else q_leg, v_pin if v_pin is not None else v_leg,
               rng.normal(0.0, 30.0, 3)) for q_leg, v_leg, q_pin, v_pin in ticks]
    per_call: dict[str, dict[str, list[float]]] = {n: {"python": [], "compiled": []}
                                                   for n in CALLS}
    per_tick: dict[str, list[float]] = {"python": [], "compiled": []}
    for r in range(args.rounds):
        print(f"terms_bench: round {r + 1} of {args.rounds}", file=sys.stderr)
        order = ("python", "compiled") if r % 2 == 0 else ("compiled", "python")
        for path in order:
            per_tick[path].append(time_ticks(models[path], ticks))
            for name in CALLS:
                per_call[name][path].append(time_calls(models[path], name, states))

    def row(times: dict[str, list[float]]) -> dict[str, float]:
        py, cc = statistics.median(times["python"]), statistics.median(times["compiled"])
        return {"python_us": py, "compiled_us": cc, "ratio": py / cc}

    stance = sum(t[2] is not None for t in ticks)
    result = {"ticks": len(ticks), "stance_ticks": stance, "rounds": args.rounds,
              "per_tick": row(per_tick), "per_call": {n: row(t) for n, t in per_call.items()}}
    if args.json:
        print(json.dumps(result, indent=1))
        return 0
    print(f"HopperModel terms, CPU time per call, median of {args.rounds} alternating rounds "
          f"(one process; {len(ticks)} ticks of a jumping run, {stance} in stance)")
    print(f"{'':28s} {'Python':>9s} {'C++':>9s} {'ratio':>7s}")
    lines = [("per tick (controller)", result["per_tick"])] + list(result["per_call"].items())
    for name, r in lines:
        print(f"{name:28s} {r['python_us']:7.2f}us {r['compiled_us']:7.2f}us "
              f"{r['ratio']:6.1f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
