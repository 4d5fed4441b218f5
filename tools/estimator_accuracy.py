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

from hopper_rt.control.contact import ContactGains
from hopper_rt.control.controller import Controller, Phase
from hopper_rt.control.estimator import BallisticEstimator, HeightEstimate, HeightEstimator
from hopper_rt.control.kalman import KalmanHeightEstimator
from hopper_rt.core.metrics import apexes
from hopper_rt.core.model import HopperModel
from hopper_rt.core.sim import SensorNoise, SimOptions, Simulator
from hopper_rt.drivers.sim import SimDriver
from hopper_rt.logs.store import LOG_COLUMNS, MemoryLog
from hopper_rt.robots import load_robot
from hopper_rt.runtime.pipeline import build_runtime


class WatchedBallistic(HeightEstimator):
    """The ballistic estimate drives the controller; a Kalman filter watches the same stream.

    Both estimators' apexes are collected as each flight ends.
    """

    def __init__(self, model: HopperModel, contact: ContactGains) -> None:
        super().__init__()
        self.bal = BallisticEstimator(model.gravity, contact=contact)
        self.kal = KalmanHeightEstimator(model, contact=contact)
        self.apex_bal: list[float] = []
        self.apex_kal: list[float] = []

    def reset(self, y_m: float, contact: bool) -> None:
        """Start both estimators."""
        self.bal.reset(y_m, contact)
        self.kal.reset(y_m, contact)

    def update(self, t_s, contact, kin) -> HeightEstimate:  # noqa: ANN001 - the interface's
        """Update both; return the ballistic estimate (the controller's)."""
        eb = self.bal.update(t_s, contact, kin)
        prev = self.kal.estimate.last_apex_m
        ek = self.kal.update(t_s, contact, kin)
        if ek.last_apex_m is not prev and math.isfinite(ek.last_apex_m) and \
                (not self.apex_kal or ek.last_apex_m != self.apex_kal[-1]):
            self.apex_kal.append(ek.last_apex_m)
        if math.isfinite(eb.last_apex_m) and (not self.apex_bal or
                                              eb.last_apex_m != self.apex_bal[-1]):
            self.apex_bal.append(eb.last_apex_m)
        return eb


def measure(rail_friction: float, seconds: float = 20.0, seed: int = 0) -> dict[str, float]:
    """Both estimators' apex errors on a jumping run with ``rail_friction`` [N s/m]."""
    rf = load_robot("ghent")
    robot = rf.robot.with_effects({**rf.robot.effects.to_table(),
                                   "rail_viscous": {"b": rail_friction}})
    sim = Simulator(robot, SimOptions(actuator_limits="torque", seed=seed,
                                      noise=SensorNoise.realistic()))
    # the estimators and controller know only the nominal model (0.5 N s/m)
    model = HopperModel(rf.robot)
    est = WatchedBallistic(model, rf.controller.contact)
    n = int(seconds * 1000)
    log = MemoryLog(LOG_COLUMNS, n)
    drv = SimDriver(plant=sim, start_q=sim.model.neutral(rf.controller.touchdown.start_angle_rad))
    with drv:  # the tick pipeline (supervisor included) on a fake clock, as fast as possible
        rt = build_runtime(rf, drv, estimator=est, controller=Controller(model, rf.controller),
                           sink=log)
        rt.start(Phase.LIFTOFF)
        rt.run(ticks=n)
    y, c = log.column("q_rail"), log.column("contact")
    _, true_apex, _ = apexes(np.arange(len(y)) * 1e-3, y, c, np.zeros(len(y)))
    apex_bal, apex_kal = est.apex_bal, est.apex_kal
    k = min(len(true_apex), len(apex_bal), len(apex_kal))
    skip = 2  # the filter learns the friction over the first jumps
    tb = np.abs(np.array(apex_bal[:k]) - true_apex[:k])[skip:]
    tk = np.abs(np.array(apex_kal[:k]) - true_apex[:k])[skip:]
    return {"rail_friction": rail_friction, "jumps": int(k),
            "ballistic_apex_error_mean_m": float(tb.mean()),
            "kalman_apex_error_mean_m": float(tk.mean()),
            "ratio": float(tb.mean() / max(tk.mean(), 1e-9)),
            "kalman_rail_friction_n_s_m": est.kal.estimate.rail_friction_n_s_m,
            "safety_latched": rt.supervisor.latched}


def main() -> None:
    """Print the table (or ``--json``)."""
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
