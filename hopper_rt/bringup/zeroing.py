"""Bench calibration before the first stage: ``hopper calib zero`` and ``hopper calib signs``.

- ``zero``: with the drives at 0 N m and the leg held in the mechanical reference pose (both
  segments hanging straight down against the jig: q_hip = q_knee = 0), average the encoders
  for ``seconds`` and record the offsets.
- ``signs``: from the reference pose, a small torque pulse on one joint at a time; the measured
  motion must have the commanded sign and the size the model predicts for that pulse (a wrong
  gear ratio shows as a factor of ~19). A flipped sign is recorded as ``sign_* = -1``.

Both refuse to run while the safety supervisor is latched, abort on a trip, and write the
robot file's ``[calibration]`` table (with a ``.bak`` backup).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from hopper_rt.core.types import Command

__all__ = ["calib_zero", "calib_signs", "REFERENCE_POSE"]

REFERENCE_POSE = (0.0, 0.0)


def _supervisor(rf: Any) -> Any:
    from hopper_rt.safety import Supervisor

    return Supervisor(dataclasses.replace(rf.safety.stage("hanging"), trip_action="zero"))


def _refuse_if_latched(drv: Any, sup: Any) -> None:
    m = drv.read()
    sup.check(m, np.zeros(2))
    if sup.latched:
        f = sup.first_fault
        raise RuntimeError(f"the safety supervisor is latched ({f.code.name}: {f.detail}); "
                           "clear the fault and reset before calibrating")


def calib_zero(drv: Any, rf: Any, seconds: float = 1.0) -> dict[str, Any]:
    """Zero offsets against the reference pose (drives at 0 N m)."""
    sup = _supervisor(rf)
    _refuse_if_latched(drv, sup)
    zero = Command()
    qs = []
    for _ in range(int(seconds * 1000)):
        m = drv.read()
        out = sup.check(m, zero.tau_nm)
        if sup.latched:
            raise RuntimeError(f"tripped during zeroing: {sup.first_fault.as_dict()}")
        qs.append(m.q.copy())
        drv.write(Command(tau_nm=out.copy()))
    q = np.array(qs)
    spread = float(np.max(np.std(q, axis=0)))
    if spread > 2e-3:
        raise RuntimeError(f"the leg moved during zeroing (std {spread:.4f} rad): hold it in the "
                           "reference pose")
    mean = q.mean(axis=0)
    cal = rf.robot.calibration
    return {"zero_hip_rad": float(cal.zero_hip_rad + mean[0] * cal.sign_hip - REFERENCE_POSE[0]),
            "zero_knee_rad": float(cal.zero_knee_rad + mean[1] * cal.sign_knee
                                   - REFERENCE_POSE[1]),
            "sign_hip": cal.sign_hip, "sign_knee": cal.sign_knee,
            "std_rad": spread, "samples": len(q)}


def _pulse(drv: Any, sup: Any, joint: int, torque_nm: float, seconds: float) -> float:
    m = drv.read()
    q0 = float(m.q[joint])
    cmd = Command()
    for k in range(int(seconds * 1000)):
        cmd.tau_nm[:] = 0.0
        cmd.tau_nm[joint] = torque_nm
        m = drv.read()
        out = sup.check(m, cmd.tau_nm)
        if sup.latched:
            raise RuntimeError(f"tripped during the sign test: {sup.first_fault.as_dict()}")
        drv.write(Command(tau_nm=out.copy()))
    dq = float(drv.read().q[joint]) - q0
    for _ in range(300):  # let it settle with 0 N m
        m = drv.read()
        drv.write(Command(tau_nm=sup.check(m, np.zeros(2)).copy()))
    return dq


def calib_signs(drv: Any, rf: Any, torque_nm: float = 4.0, seconds: float = 0.15
                ) -> dict[str, Any]:
    """Sign and gear-ratio check of each joint (see the module docstring)."""
    from hopper_rt.core.sim import SimOptions, Simulator

    sup = _supervisor(rf)
    _refuse_if_latched(drv, sup)
    model = Simulator(rf.robot, SimOptions(actuator_limits="none", clamped=True))
    rows = {}
    signs = {"sign_hip": rf.robot.calibration.sign_hip,
             "sign_knee": rf.robot.calibration.sign_knee}
    for joint, name in ((0, "hip"), (1, "knee")):
        q_start = np.array(drv.read().q)
        moved = _pulse(drv, sup, joint, torque_nm, seconds)
        model.reset(np.array([1.2, q_start[0], q_start[1]]))
        tau = np.zeros(2)
        tau[joint] = torque_nm
        start = float(model.q[1 + joint])
        for _ in range(int(seconds * 1000)):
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
