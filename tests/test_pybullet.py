"""PyBullet as a third engine: its clamped leg against our model, and the diagnosis on its data."""

import dataclasses

import numpy as np
import pytest

pybullet = pytest.importorskip("pybullet")  # in the test extra: CI has it

from hopper_rt.core.model import HopperModel  # noqa: E402
from hopper_rt.core.sensors import SensorNoise  # noqa: E402
from hopper_rt.robots import load_robot  # noqa: E402


def _robot(**effects):
    rf = load_robot("ghent")
    tab = {k: v for k, v in rf.robot.effects.to_table().items() if k != "armature"}
    tab.update(effects)
    return rf, rf.robot.with_effects(tab)


def test_clamped_leg_has_our_joint_dynamics():
    """Bullet's Featherstone step from random states gives Pinocchio's joint accelerations."""
    from hopper_rt.drivers.pybullet import PybulletDriver

    _, robot = _robot(joint_viscous={"hip": 0.0, "knee": 0.0})
    model = HopperModel(robot)
    rng = np.random.default_rng(7)
    with PybulletDriver(robot, noise=SensorNoise()) as d:
        pb, c = d._pb, d._client
        for _ in range(5):
            q = np.array([1.2, rng.uniform(-0.3, 1.2), rng.uniform(-2.2, -0.2)])
            v = np.array([0.0, *rng.uniform(-3, 3, 2)])
            tau = rng.uniform(-50, 50, 2)
            for j, x, w in zip(d._joints, q[1:], v[1:], strict=True):
                pb.resetJointState(d._body, j, float(x), float(w), physicsClientId=c)
            pb.setJointMotorControlArray(d._body, d._joints, pb.TORQUE_CONTROL,
                                         forces=[float(x) for x in tau], physicsClientId=c)
            pb.stepSimulation(physicsClientId=c)
            a_bullet = (d.state()[1] - v)[1:] / 2.5e-4
            M = model.mass_matrix(q)[1:, 1:]
            a_ours = np.linalg.solve(M, tau - model.bias(q, v)[1:])
            np.testing.assert_allclose(a_bullet, a_ours, rtol=1e-6, atol=1e-6)


def test_dry_friction_holds_below_its_force_and_armature_is_refused():
    from hopper_rt.drivers.base import DriverError
    from hopper_rt.drivers.pybullet import PybulletDriver

    _, robot = _robot(joint_coulomb={"hip": 60.0, "knee": 30.0})
    with PybulletDriver(robot, start_q=np.array([1.2, 0.0, 0.0]), noise=SensorNoise()) as d:
        for _ in range(50):  # hanging straight down: no gravity torque; 20 N m < 60, 30
            d.step(np.array([20.0, -20.0]))
        assert np.all(np.abs(d.state()[1][1:]) < 1e-3)
        for _ in range(50):
            d.step(np.array([90.0, -60.0]))  # beyond the friction: it slides
        v = d.state()[1][1:]
        assert v[0] > 0.5 and v[1] < -0.5
    with pytest.raises(DriverError, match="armature"):
        PybulletDriver(load_robot("ghent").robot)


@pytest.mark.parametrize("name", ("pb-clean-a", "pb-coulomb"))
def test_diagnosis_on_pybullet_hanging_logs(name, tmp_path):
    """Two of the probe set's PyBullet cases, on 20 s hanging logs (the rest under -m slow)."""
    from hopper_rt.calib.data import prepare
    from hopper_rt.calib.diagnose import diagnose
    from hopper_rt.calib.residual import build_equations
    from hopper_rt.calib.validation import PROBE, check, engine_robot, generate
    from hopper_rt.logs.store import read_log

    case = dataclasses.replace(next(c for c in PROBE if c.name == name), seconds=20.0)
    rf = load_robot("ghent")
    paths = generate(case, rf.robot, rf.controller, tmp_path, limits=rf.safety.stage("ground"))
    assert [p.name for p in paths] == [f"{name}_hanging.csv"]
    model = HopperModel(engine_robot(rf.robot, "pybullet"))
    eq = build_equations([prepare(read_log(p), model) for p in paths], model)
    d = diagnose(eq, model)
    res = check(case, rf.robot, d)
    assert res["exact"], (res["found"], d.verdict_text)
    assert res["values_ok"], res["values"]
    assert res["at_floor"], res["after_vs_floor"]
    assert d.verdict == ("explained" if not case.hidden else "missing")
