"""Time the C++ probe against the same Pinocchio calls through the Python bindings.

CPU time of this thread, median of 7 alternating rounds, both in one process:
``python tools/cpp_probe/timing.py BUILD_DIR`` (run.sh does it after the build).
"""

from __future__ import annotations

import statistics
import sys
import time

import numpy as np
import pinocchio  # noqa: F401 - loads libpinocchio_default before the probe

from hopper_rt.core.model import HopperModel
from hopper_rt.robots import load_robot

sys.path.insert(0, sys.argv[1])
import cpp_probe  # noqa: E402

robot = load_robot("ghent").robot
model = HopperModel(robot)
up, lo = robot.upper_leg, robot.lower_leg
probe = cpp_probe.Proto(robot.base.mass_kg, model.upper_length_m, model.lower_length_m,
                        up.mass_kg, up.com_from_joint_m, up.inertia_com_kg_m2, lo.mass_kg,
                        lo.com_from_joint_m, lo.inertia_com_kg_m2,
                        float(model.model.armature[1]), model.gravity)
n = 5000
q, v = np.array([0.8, 1.0, -2.0]), np.array([0.1, 0.2, 0.3])
cpp, py = [], []
for _ in range(7):
    t0 = time.thread_time()
    probe.loop(n)
    cpp.append((time.thread_time() - t0) / n * 1e6)
    t0 = time.thread_time()
    for _ in range(n):
        model.pinned_foot_terms(q, v)
        model.leg_terms(q, v)
    py.append((time.thread_time() - t0) / n * 1e6)
a, b = statistics.median(cpp), statistics.median(py)
print(f"stance tick's Pinocchio terms: C++ {a:.2f} us, through the Python bindings {b:.2f} us "
      f"(CPU time, median of 7): {b / a:.1f} x")
