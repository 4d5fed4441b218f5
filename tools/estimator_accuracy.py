"""Apex error of the Kalman height estimator vs the ballistic baseline (issue: runtime).

Runs continuous jumping on the simulated rig with noisy encoders at two rail frictions and
compares each estimator's apex (the last_apex it hands to energy shaping) with the simulator's
true apex. The controller runs on the ballistic estimate in both cases; both estimators watch
the same measurement stream.

    python tools/estimator_accuracy.py [--json]
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np

from hopper_rt.control.controller import Controller, Phase
from hopper_rt.control.estimator import BallisticEstimator
from hopper_rt.control.kalman import KalmanHeightEstimator
from hopper_rt.core.metrics import apexes
from hopper_rt.core.model import HopperModel
from hopper_rt.core.sim import SensorNoise, SimOptions, Simulator
from hopper_rt.robots import load_robot


def measure(rail_friction: float, seconds: float = 20.0, seed: int = 0) -> dict[str, float]:
    rf = load_robot("ghent")
    robot = rf.robot.with_effects({**rf.robot.effects.to_table(), "rail_viscous": {"b": rail_friction}})
    sim = Simulator(robot, SimOptions(actuator_limits="torque", seed=seed,
                                      noise=SensorNoise.realistic()))
    # the estimators and controller know only the nominal model (0.5 N s/m)
    model = HopperModel(rf.robot)
    ctl = Controller(model, rf.controller)
    bal = BallisticEstimator(model.gravity)
    kal = KalmanHeightEstimator(model)
    sim.reset(sim.model.neutral(rf.controller.touchdown.start_angle_rad))
    for e in (bal, kal):
        e.reset(float(sim.q[0]), True)
    ctl.reset(Phase.LIFTOFF)
    n = int(seconds * 1000)
    y = np.zeros(n)
    c = np.zeros(n)
    apex_bal, apex_kal = [], []
    m = sim.measurement
    for i in range(n):
        kin = ctl.kinematics(m.q, m.dq)
        eb = bal.update(m.t_s, m.contact, kin)
        prev = kal.estimate.last_apex_m
        ek = kal.update(m.t_s, m.contact, kin)
        if ek.last_apex_m is not prev and math.isfinite(ek.last_apex_m) and \
                (not apex_kal or ek.last_apex_m != apex_kal[-1]):
            apex_kal.append(ek.last_apex_m)
        if math.isfinite(eb.last_apex_m) and (not apex_bal or eb.last_apex_m != apex_bal[-1]):
            apex_bal.append(eb.last_apex_m)
        tau = ctl.update(m.t_s, m.q, m.dq, m.contact, eb)
        y[i] = sim.q[0]
        c[i] = sim.in_contact
        sim.step(tau)
    _, true_apex, _ = apexes(np.arange(n) * 1e-3, y, c, np.zeros(n))
    k = min(len(true_apex), len(apex_bal), len(apex_kal))
    skip = 2  # the filter learns the friction over the first jumps
    tb = np.abs(np.array(apex_bal[:k]) - true_apex[:k])[skip:]
    tk = np.abs(np.array(apex_kal[:k]) - true_apex[:k])[skip:]
    return {"rail_friction": rail_friction, "jumps": int(k),
            "ballistic_apex_error_mean_m": float(tb.mean()),
            "kalman_apex_error_mean_m": float(tk.mean()),
            "ratio": float(tb.mean() / max(tk.mean(), 1e-9)),
            "kalman_rail_friction_n_s_m": kal.estimate.rail_friction_n_s_m}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", action="store_true")
    p.add_argument("--seconds", type=float, default=20.0)
    args = p.parse_args()
    rows = [measure(b, args.seconds) for b in (0.5, 2.28)]
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    print(f"{'b [N s/m]':>9} {'jumps':>5} {'ballistic err [mm]':>18} {'Kalman err [mm]':>15} "
          f"{'ratio':>6} {'Kalman b':>9}")
    for r in rows:
        print(f"{r['rail_friction']:>9.2f} {r['jumps']:>5} "
              f"{1e3 * r['ballistic_apex_error_mean_m']:>18.1f} "
              f"{1e3 * r['kalman_apex_error_mean_m']:>15.1f} {r['ratio']:>6.1f} "
              f"{r['kalman_rail_friction_n_s_m']:>9.2f}")


if __name__ == "__main__":
    main()
