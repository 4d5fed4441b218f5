"""Time our simulator's step against MuJoCo's on the same work, in one process.

``python tools/sim_bench.py [--rounds 7] [--steps 2000] [--json]``

The same work: the clamped Ghent leg (hanging) swinging under a joint PD that tracks a 1 Hz
sine, one 1 ms control step at a time, the measurement out and the next torque in. Three plants
in alternating rounds (the machine's noise comes in bursts): our simulator on its compiled step
(``Simulator.core``), our simulator on the Python path, and the MuJoCo rig
(``hopper_rt.drivers.mujoco.MujocoDriver``: 5 steps of 0.2 ms through MuJoCo's Python bindings,
its torque path and sensors). Each figure is the median over rounds of the median step [us];
the ratios are taken in each round, then their median. Then closed-loop jumping: ``run_jumping``
for 10 s on the compiled and on the Python step, as real-time factors (simulated time over wall
time, supervisor, estimator and controller included).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from typing import Any

import numpy as np

from hopper_rt.core.sim import SimOptions, Simulator
from hopper_rt.robots import load_robot


def _pd(q: np.ndarray, dq: np.ndarray, t: float) -> np.ndarray:
    s = np.sin(2 * np.pi * t)
    return 300.0 * (np.array([0.4 + 0.3 * s, -0.8 - 0.4 * s]) - q) - 20.0 * dq


def _round(plant: Any, steps: int) -> float:
    """Median step time [us] of one round of the swing."""
    m = plant.step(np.zeros(2))
    times = np.empty(steps)
    for i in range(steps):
        tau = _pd(m.q, m.dq, i * 1e-3)
        t0 = time.perf_counter_ns()
        m = plant.step(tau)
        times[i] = time.perf_counter_ns() - t0
    return float(np.median(times)) * 1e-3


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; print a table (or JSON)."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=7, help="alternating rounds (default 7)")
    p.add_argument("--steps", type=int, default=2000, help="steps a round (default 2000)")
    p.add_argument("--jump-s", type=float, default=10.0,
                   help="simulated seconds of closed-loop jumping (default 10)")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    args = p.parse_args(argv)
    from hopper_rt.drivers.mujoco import MujocoDriver
    from hopper_rt.studies.scenario import run_jumping

    rf = load_robot("ghent")
    start = np.array([1.5, 0.4, -0.8])
    ours = Simulator(rf.robot, SimOptions(clamped=True))
    python = Simulator(rf.robot, SimOptions(clamped=True))
    python._core, python.core = None, "Python (benchmark)"
    mujoco = MujocoDriver(rf.robot, clamped=True)
    plants = {"ours": ours, "python": python, "mujoco": mujoco}
    for plant in plants.values():
        plant.reset(start)
    times: dict[str, list[float]] = {k: [] for k in plants}
    for _ in range(args.rounds):
        for name, plant in plants.items():
            times[name].append(_round(plant, args.steps))
    ratio = [o / m for o, m in zip(times["ours"], times["mujoco"], strict=True)]
    ratio_py = [o / m for o, m in zip(times["python"], times["mujoco"], strict=True)]

    def jump(core: bool) -> float:
        import hopper_rt.core.sim as sim_module

        real = sim_module._compiled_core
        if not core:
            sim_module._compiled_core = lambda _sim: (None, "benchmark")  # type: ignore
        try:
            t0 = time.perf_counter()
            run_jumping(rf.robot, rf.controller, duration_s=args.jump_s, target=1.5,
                        limits=rf.safety.ground, options=SimOptions())
            return args.jump_s / (time.perf_counter() - t0)
        finally:
            sim_module._compiled_core = real

    rt_core, rt_python = jump(True), jump(False)
    out = {"core": ours.core, "rounds": args.rounds, "steps_per_round": args.steps,
           "step_us": {k: round(statistics.median(v), 2) for k, v in times.items()},
           "ratio_ours_to_mujoco": round(statistics.median(ratio), 3),
           "ratio_python_to_mujoco": round(statistics.median(ratio_py), 3),
           "core_steps_fraction": round(ours.core_steps / max(1, ours.seq), 4),
           "jumping_real_time_factor": {"compiled": round(rt_core, 1),
                                        "python": round(rt_python, 1)},
           "jump_s": args.jump_s}
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        s = out["step_us"]
        print(f"simulator step, clamped swing under a PD (median of {args.rounds} rounds x "
              f"{args.steps} steps), core: {out['core']}")
        print(f"  ours (compiled) {s['ours']:8.1f} us   ratio to MuJoCo "
              f"{out['ratio_ours_to_mujoco']:.2f}")
        print(f"  ours (Python)   {s['python']:8.1f} us   ratio to MuJoCo "
              f"{out['ratio_python_to_mujoco']:.2f}")
        print(f"  MuJoCo          {s['mujoco']:8.1f} us   (5 x 0.2 ms, its Python bindings)")
        j = out["jumping_real_time_factor"]
        print(f"closed-loop jumping {args.jump_s:g} s: {j['compiled']:.1f} x real time compiled, "
              f"{j['python']:.1f} x on the Python step")
    return 0


if __name__ == "__main__":
    sys.exit(main())
