"""Time our simulator's step against MuJoCo's on the same work, in one process.

``python tools/sim_bench.py [--rounds 7] [--steps 2000] [--jump-s 10] [--split] [--json]``

The same work: the clamped Ghent leg (hanging) swinging under a joint PD that tracks a 1 Hz
sine, one 1 ms control step at a time, the torque in and the joint angles and velocities out.
Four plants in alternating rounds (the machine's noise comes in bursts):

- ``ours``: our simulator on its compiled step (``Simulator.step``, all of it: torque path,
  error-controlled RK4, sensor model and the measurement);
- ``python``: the same simulator on its Python step;
- ``mujoco`` (**the peer**): bare MuJoCo on the MJCF of the same robot file
  (:func:`hopper_rt.core.mjcf.to_mjcf`, the base welded): ``d.ctrl[:] = tau``, 5 ``mj_step``
  of 0.2 ms (``implicitfast``), ``qpos``/``qvel`` copied out: the same I/O as ours;
- ``mujoco_driver``: the MuJoCo rig (:class:`hopper_rt.drivers.mujoco.MujocoDriver`), the same 5
  steps plus its Python torque path, sensors, contact forces and foot events (a second row, for
  scale: it is not the peer).

Each figure is the median over rounds of the median step [us]; the ratios are taken in each
round, then their median. Then closed-loop jumping: ``run_jumping`` for ``--jump-s`` seconds, as
real-time factors (simulated time over wall time, supervisor, estimator, controller and log
included): as a study runs it (``compiled``: in blocks of ticks, each one C++ call of the fused
tick and the simulator's compiled step), the compiled step tick by tick (``compiled_ticks``)
and the Python step, the last two with the share of the wall time spent in ``Simulator.step``.
``--split`` also times the parts of the compiled step (``split_us``).
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from types import SimpleNamespace
from typing import Any

import numpy as np

from hopper_rt.core.sim import SimOptions, Simulator
from hopper_rt.robots import load_robot


def _pd(q: np.ndarray, dq: np.ndarray, t: float) -> np.ndarray:
    s = np.sin(2 * np.pi * t)
    return 300.0 * (np.array([0.4 + 0.3 * s, -0.8 - 0.4 * s]) - q) - 20.0 * dq


class BareMujoco:
    """MuJoCo's own step on the driver's model: torque in, hip/knee angles and velocities out."""

    def __init__(self, driver: Any) -> None:
        import mujoco

        self._step = mujoco.mj_step
        self.model, self.data, self.substeps = driver.model, driver.data, driver.substeps
        m = self.model
        ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in ("hip", "knee")]
        self._qadr = [int(m.jnt_qposadr[i]) for i in ids]
        self._dadr = [int(m.jnt_dofadr[i]) for i in ids]
        self._driver = driver

    def reset(self, q: np.ndarray) -> None:
        """Place the plant at ``q`` (rail, hip, knee) at rest."""
        self._driver.reset(q)

    def step(self, tau: np.ndarray) -> SimpleNamespace:
        """One 1 ms control step: MuJoCo's sub-steps under the torque ``tau`` [N m]."""
        m, d, step = self.model, self.data, self._step
        d.ctrl[:] = tau
        for _ in range(self.substeps):
            step(m, d)
        return SimpleNamespace(q=d.qpos[self._qadr], dq=d.qvel[self._dadr])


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


def _split(rf: Any, steps: int) -> dict[str, float]:
    """Where the compiled ``Simulator.step`` goes: the median [us] of each part over ``steps``.

    Each part is timed in its own run of the swing (one timer at a time, none nested), less the
    timer's own cost (measured around a no-op): ``core.advance`` (the C++ integration, its
    arguments and results included), ``python_around_core`` (the rest of ``_compiled_advance``),
    ``_actuate`` (torque path) and ``_fill_measurement`` (sensors).
    """
    def run(part: str) -> float:
        sim = Simulator(rf.robot, SimOptions(clamped=True))
        sim.reset(np.array([1.5, 0.4, -0.8]))
        spent: list[int] = []
        owner, name = (sim._core, "advance") if part == "core.advance" else (sim, part)
        fn = getattr(owner, name)

        def timed(*args: Any) -> Any:
            t0 = time.perf_counter_ns()
            try:
                return fn(*args)
            finally:
                spent.append(time.perf_counter_ns() - t0)

        if part == "core.advance":
            sim._core = SimpleNamespace(advance=timed)
        else:
            setattr(sim, name, timed)
        m = sim.step(np.zeros(2))
        spent.clear()
        for i in range(steps):
            m = sim.step(_pd(m.q, m.dq, i * 1e-3))
        return float(np.median(spent)) * 1e-3

    noop, spent = len, []  # the timer around a C no-op
    for _ in range(steps):
        t0 = time.perf_counter_ns()
        try:
            noop(())
        finally:
            spent.append(time.perf_counter_ns() - t0)
    timer = float(np.median(spent)) * 1e-3
    t = {part: run(part) - timer
         for part in ("core.advance", "_compiled_advance", "_actuate", "_fill_measurement")}
    return {"core.advance": round(t["core.advance"], 2),
            "python_around_core": round(t["_compiled_advance"] - t["core.advance"], 2),
            "_actuate": round(t["_actuate"], 2),
            "_fill_measurement": round(t["_fill_measurement"], 2)}


def _jump(rf: Any, seconds: float, way: str) -> tuple[float, float, float, str]:
    """Run closed-loop jumping ``way``; return its real-time factor, two shares and its loop.

    ``blocks``: as a study runs it (in blocks of ticks when the compiled core covers the plant);
    ``ticks``: the compiled step tick by tick (a timer around ``Simulator.step``, which keeps
    the loop tick by tick); ``python``: the Python step. The shares: of the wall time spent in
    ``Simulator.step`` (NaN in blocks: it is not called), and of the control steps the compiled
    core took.
    """
    import hopper_rt.core.sim as sim_module
    from hopper_rt.studies.scenario import run_jumping

    real_core, real_step, real_init = sim_module._compiled_core, Simulator.step, Simulator.__init__
    spent = [0]
    sims: list[Simulator] = []

    def timed_step(self: Simulator, tau: np.ndarray) -> Any:
        t0 = time.perf_counter_ns()
        try:
            return real_step(self, tau)
        finally:
            spent[0] += time.perf_counter_ns() - t0

    def init(self: Simulator, *a: Any, **k: Any) -> None:
        real_init(self, *a, **k)
        sims.append(self)

    if way == "python":
        sim_module._compiled_core = lambda _sim: (None, "benchmark")  # type: ignore
    if way != "blocks":
        Simulator.step = timed_step  # type: ignore[method-assign]
    Simulator.__init__ = init  # type: ignore[method-assign]
    try:
        t0 = time.perf_counter_ns()
        res = run_jumping(rf.robot, rf.controller, duration_s=seconds, target=1.5,
                          limits=rf.safety.ground, options=SimOptions())
        wall = time.perf_counter_ns() - t0
    finally:
        sim_module._compiled_core = real_core
        Simulator.step = real_step  # type: ignore[method-assign]
        Simulator.__init__ = real_init  # type: ignore[method-assign]
    (sim,) = sims
    share = spent[0] / wall if way != "blocks" else math.nan
    return seconds / (wall * 1e-9), share, sim.core_steps / max(1, sim.seq), res.loop or "ticks"


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; print a table (or JSON)."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=7, help="alternating rounds (default 7)")
    p.add_argument("--steps", type=int, default=2000, help="steps a round (default 2000)")
    p.add_argument("--jump-s", type=float, default=10.0,
                   help="simulated seconds of closed-loop jumping (default 10)")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    p.add_argument("--split", action="store_true",
                   help="also time the parts of the compiled step (split_us)")
    args = p.parse_args(argv)
    from hopper_rt.drivers.mujoco import MujocoDriver

    rf = load_robot("ghent")
    start = np.array([1.5, 0.4, -0.8])
    ours = Simulator(rf.robot, SimOptions(clamped=True))
    python = Simulator(rf.robot, SimOptions(clamped=True))
    python._core, python.core = None, "Python (benchmark)"
    bare = BareMujoco(MujocoDriver(rf.robot, clamped=True))
    driver = MujocoDriver(rf.robot, clamped=True)
    plants: dict[str, Any] = {"ours": ours, "python": python, "mujoco": bare,
                              "mujoco_driver": driver}
    for plant in plants.values():
        plant.reset(start)
    times: dict[str, list[float]] = {k: [] for k in plants}
    for _ in range(args.rounds):
        for name, plant in plants.items():
            times[name].append(_round(plant, args.steps))

    def ratio(a: str, b: str) -> float:
        return round(statistics.median(
            x / y for x, y in zip(times[a], times[b], strict=True)), 3)

    _jump(rf, 0.2, "blocks")  # warm-up: the first run_jumping imports and builds the runtime
    jumps = {way: _jump(rf, args.jump_s, way) for way in ("blocks", "ticks", "python")}
    out = {"core": ours.core, "rounds": args.rounds, "steps_per_round": args.steps,
           "step_us": {k: round(statistics.median(v), 2) for k, v in times.items()},
           "ratio_ours_to_mujoco": ratio("ours", "mujoco"),
           "ratio_python_to_mujoco": ratio("python", "mujoco"),
           "ratio_mujoco_driver_to_mujoco": ratio("mujoco_driver", "mujoco"),
           "core_steps_fraction": round(ours.core_steps / max(1, ours.seq), 4),
           "jumping_real_time_factor": {"compiled": round(jumps["blocks"][0], 1),
                                        "compiled_ticks": round(jumps["ticks"][0], 1),
                                        "python": round(jumps["python"][0], 1)},
           "jumping_loop": jumps["blocks"][3],
           # (in blocks Simulator.step is not called: its share is not measured there)
           "jumping_sim_step_share": {"compiled": None,
                                      "compiled_ticks": round(jumps["ticks"][1], 3),
                                      "python": round(jumps["python"][1], 3)},
           "jumping_core_steps_fraction": round(jumps["blocks"][2], 4),
           "jump_s": args.jump_s}
    if args.split and ours._core is not None:
        out["split_us"] = _split(rf, args.steps)
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        s = out["step_us"]
        print(f"simulator step, clamped swing under a PD (median of {args.rounds} rounds x "
              f"{args.steps} steps), core: {out['core']}")
        print(f"  ours (compiled)  {s['ours']:8.1f} us   ratio to MuJoCo "
              f"{out['ratio_ours_to_mujoco']:.2f}   (Simulator.step: torque path, RK4, sensors)")
        print(f"  ours (Python)    {s['python']:8.1f} us   ratio to MuJoCo "
              f"{out['ratio_python_to_mujoco']:.2f}")
        print(f"  MuJoCo (peer)    {s['mujoco']:8.1f} us   1               (5 x mj_step of 0.2 ms, "
              "qpos/qvel out)")
        print(f"  MuJoCo driver    {s['mujoco_driver']:8.1f} us   ratio to MuJoCo "
              f"{out['ratio_mujoco_driver_to_mujoco']:.2f}   (MujocoDriver.step: + its Python "
              "torque path, sensors, events)")
        if "split_us" in out:
            parts = out["split_us"]
            print("  compiled step, its parts (medians) [us]: " + ", ".join(
                f"{k} {v:.1f}" for k, v in parts.items())
                  + f"; the rest of Simulator.step {s['ours'] - sum(parts.values()):.1f}")
        j, sh = out["jumping_real_time_factor"], out["jumping_sim_step_share"]
        print(f"closed-loop jumping {args.jump_s:g} s: {j['compiled']:.1f} x real time compiled "
              f"(loop: {out['jumping_loop']}, "
              f"{100 * out['jumping_core_steps_fraction']:.1f} % of its steps compiled); "
              f"tick by tick {j['compiled_ticks']:.1f} x (simulator step "
              f"{100 * sh['compiled_ticks']:.0f} % of the wall time); "
              f"{j['python']:.1f} x on the Python step ({100 * sh['python']:.0f} %)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
