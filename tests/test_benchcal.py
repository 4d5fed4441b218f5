import dataclasses

import numpy as np
import pytest

from hopper_rt.bringup.zeroing import calib_signs, calib_zero
from hopper_rt.calib.modelfile import replace_table
from hopper_rt.calib.synth import truth_robot
from hopper_rt.core.sim import SimOptions
from hopper_rt.drivers.faults import FaultInjector, FaultSpec
from hopper_rt.drivers.sim import SimDriver
from hopper_rt.robots import load_robot


def _driver(robot, calibration=None):
    d = SimDriver(robot, SimOptions(clamped=True), start_q=np.array([1.2, 0.0, 0.0]))
    d.calibration = calibration
    return d


def test_zero_finds_the_offsets_and_writes_the_robot_file(ghent, tmp_path):
    plant = truth_robot(ghent.robot, {"encoder_offset": {"hip": 0.02, "knee": -0.03}})
    with _driver(plant, ghent.robot.calibration) as d:
        res = calib_zero(d, ghent)
    assert res["zero_hip_rad"] == pytest.approx(0.02, abs=1e-4)
    assert res["zero_knee_rad"] == pytest.approx(-0.03, abs=1e-4)
    f = tmp_path / "robot.toml"
    f.write_text(ghent.text)
    replace_table(f, "calibration", {k: res[k] for k in ("zero_hip_rad", "zero_knee_rad",
                                                         "sign_hip", "sign_knee")})
    assert (tmp_path / "robot.toml.bak").exists()
    rf = load_robot(path=f)
    assert rf.robot.calibration.zero_knee_rad == pytest.approx(-0.03, abs=1e-4)
    with _driver(plant, rf.robot.calibration) as d:  # calibrated: the reference pose reads 0
        m = d.read()
        assert abs(m.q[0]) < 1e-3 and abs(m.q[1]) < 1e-3


def test_signs_pass_detect_a_wrong_gear_ratio_and_a_flipped_sign(ghent):
    with _driver(ghent.robot, ghent.robot.calibration) as d:
        ok = calib_signs(d, ghent)
    assert ok["passed"]
    for r in ok["joints"].values():
        assert r["ratio"] == pytest.approx(1.0, abs=0.1)
    slow = truth_robot(ghent.robot, {"torque_scale": {"hip": 1.0, "knee": 1 / 19}})
    with _driver(slow, ghent.robot.calibration) as d:
        bad = calib_signs(d, ghent)
    assert not bad["passed"] and not bad["joints"]["knee"]["gear_ratio_ok"]
    class ReversedKneeEncoder(SimDriver):  # the knee encoder counts against the torque
        def _read_into(self, m):
            super()._read_into(m)
            m.q[1], m.dq[1] = -m.q[1], -m.dq[1]
            return m

    d = ReversedKneeEncoder(ghent.robot, SimOptions(clamped=True),
                            start_q=np.array([1.2, 0.0, 0.0]))
    with d:
        res = calib_signs(d, ghent)
    assert not res["joints"]["knee"]["sign_ok"] and res["sign_knee"] == -1  # the fix
    fixed = dataclasses.replace(ghent.robot.calibration, sign_knee=-1)
    rf = dataclasses.replace(ghent, robot=dataclasses.replace(ghent.robot, calibration=fixed))
    d = ReversedKneeEncoder(ghent.robot, SimOptions(clamped=True),
                            start_q=np.array([1.2, 0.0, 0.0]))
    d.calibration = fixed
    with d:
        assert calib_signs(d, rf)["passed"]


def test_calibration_refuses_while_latched(ghent):
    inner = _driver(ghent.robot)
    d = FaultInjector(inner, [FaultSpec("estop", 0, ticks=10000)])
    with d:
        with pytest.raises(RuntimeError, match="latched.*ESTOP"):
            calib_zero(d, ghent)
