"""Bench calibration before the first stage: ``hopper calib zero`` and ``hopper calib signs``.

- ``zero``: with the drives at 0 N m and the leg held in the mechanical reference pose (both
  segments hanging straight down against the jig: q_hip = q_knee = 0), average the encoders
  for ``seconds`` and record the offsets.
- ``signs``: from the reference pose, a small torque pulse on one joint at a time; the measured
  motion must have the commanded sign and the size the model predicts for that pulse (a wrong
  gear ratio shows as a factor of ~19). A flipped sign is recorded as ``sign_* = -1``.

Both run through the runtime (:func:`hopper_rt.runtime.pipeline.build_runtime`, the hanging
stage's limits, in real time on the rig), so every supervisor check runs; both refuse to run
while the supervisor is latched (it trips on the first tick) and abort on a trip. The caller
writes the robot file's ``[calibration]`` table (with a ``.bak`` backup).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hopper_rt.core.errors import SafetyTrip
from hopper_rt.drivers.base import Driver

__all__ = ["calib_zero", "calib_signs", "REFERENCE_POSE", "CALIB_STAGE"]

REFERENCE_POSE = (0.0, 0.0)
CALIB_STAGE = "hanging"
"""The bench calibration runs with this stage's limits."""
SETTLE_TICKS = 300
"""Ticks at 0 N m after each sign pulse."""


def _runtime(drv: Driver, rf: Any, realtime: bool, handle_signals: bool, capacity: int) -> Any:
    from hopper_rt.control.joint_pd import JointPD
    from hopper_rt.core.model import HopperModel
    from hopper_rt.logs.store import LOG_COLUMNS, MemoryLog
    from hopper_rt.runtime.pipeline import build_runtime

    pd = JointPD(HopperModel(rf.robot), rf.controller)  # 0 N m until a pulse is set
    log = MemoryLog(LOG_COLUMNS, capacity)
    rt = build_runtime(rf, drv, stage=CALIB_STAGE, controller=pd, sink=log, realtime=realtime,
                       handle_signals=handle_signals)
    rt.start()
    return rt, pd, log


def _check(rt: Any, what: str) -> None:
    sup = rt.supervisor
    if not sup.latched:
        return
    f = sup.first_fault
    if f.tick <= 0:
        raise SafetyTrip(f"the safety supervisor is latched ({f.describe()}); clear the fault "
                         "and reset before calibrating")
    raise SafetyTrip(f"tripped during {what}: {f.describe()} (tick {f.tick})")


def calib_zero(drv: Driver, rf: Any, seconds: float = 1.0, *, realtime: bool = False,
               handle_signals: bool = False) -> dict[str, Any]:
    """Zero offsets against the reference pose (drives at 0 N m), from an opened driver."""
    n = int(round(seconds * 1000))
    rt, _pd, log = _runtime(drv, rf, realtime, handle_signals, n + 64)
    rt.run(ticks=n, until=lambda: rt.supervisor.latched)
    _check(rt, "zeroing")
    w = rt.warmup_ticks
    q = np.column_stack((log.column("q_hip"), log.column("q_knee")))[w:]
    spread = float(np.max(np.std(q, axis=0)))
    if spread > 2e-3:
        raise SafetyTrip(f"the leg moved during zeroing (std {spread:.4f} rad): hold it in the "
                         "reference pose")
    mean = q.mean(axis=0)
    cal = rf.robot.calibration
    return {"zero_hip_rad": float(cal.zero_hip_rad + mean[0] * cal.sign_hip - REFERENCE_POSE[0]),
            "zero_knee_rad": float(cal.zero_knee_rad + mean[1] * cal.sign_knee
                                   - REFERENCE_POSE[1]),
            "sign_hip": cal.sign_hip, "sign_knee": cal.sign_knee,
            "std_rad": spread, "samples": len(q)}


def calib_signs(drv: Driver, rf: Any, torque_nm: float = 4.0, seconds: float = 0.15, *,
                realtime: bool = False, handle_signals: bool = False) -> dict[str, Any]:
    """Sign and gear-ratio check of each joint (see the module docstring)."""
    from hopper_rt.control.controller import Phase
    from hopper_rt.core.sim import SimOptions, Simulator

    n = int(round(seconds * 1000))
    per_joint = n + SETTLE_TICKS + 1
    rt, pd, log = _runtime(drv, rf, realtime, handle_signals, 2 * per_joint + 64)
    model = Simulator(rf.robot, SimOptions(actuator_limits="none", clamped=True))
    rows = {}
    signs = {"sign_hip": rf.robot.calibration.sign_hip,
             "sign_knee": rf.robot.calibration.sign_knee}
    for joint, name in ((0, "hip"), (1, "knee")):
        tau = np.zeros(2)
        tau[joint] = torque_nm

        def pulse(t: float, tau: np.ndarray = tau) -> tuple[float, float]:
            return (float(tau[0]), float(tau[1])) if t < seconds - 1e-9 else (0.0, 0.0)

        pd.feedforward = pulse
        pd.reset(Phase.STANDING)
        first = log.n + (rt.warmup_ticks if joint == 0 else 0)
        rt.run(ticks=per_joint + (rt.warmup_ticks if joint == 0 else 0),
               until=lambda: rt.supervisor.latched)
        _check(rt, "the sign test")
        q = log.column(f"q_{name}")
        q_start = np.array([log.column("q_hip")[first], log.column("q_knee")[first]])
        moved = float(q[first + n] - q[first])
        model.reset(np.array([1.2, q_start[0], q_start[1]]))
        start = float(model.q[1 + joint])
        for _ in range(n):
            model.step(tau)
        expected = float(model.q[1 + joint]) - start
        ratio = moved / expected if expected != 0 else float("nan")
        ok_sign = ratio > 0
        ok_size = 0.5 <= abs(ratio) <= 2.0
        if not ok_sign:
            signs[f"sign_{name}"] = -signs[f"sign_{name}"]
        rows[name] = {"moved_rad": moved, "expected_rad": expected, "ratio": ratio,
                      "sign_ok": bool(ok_sign), "gear_ratio_ok": bool(ok_size)}
    return {"joints": rows, **signs,
            "zero_hip_rad": rf.robot.calibration.zero_hip_rad,
            "zero_knee_rad": rf.robot.calibration.zero_knee_rad,
            "passed": all(r["sign_ok"] and r["gear_ratio_ok"] for r in rows.values())}
