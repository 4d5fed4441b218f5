import numpy as np
import pytest

from hopper_rt.core.effects import EFFECTS, Samples, make_effect
from hopper_rt.core.model import HopperModel
from hopper_rt.robots import load_robot

VALUES = {
    "joint_viscous": {"hip": 4.0, "knee": 6.0},
    "joint_coulomb": {"hip": 3.0, "knee": 7.0},
    "rail_viscous": {"b": 2.28},
    "rail_coulomb": {"f": 5.0},
    "armature": {"hip": 0.4, "knee": 0.5},
    "payload": {"mass": 15.0},
    "torque_scale": {"hip": 1.1, "knee": 0.9},
    "delay": {"seconds": 0.004},
    "joint_spring": {"hip": 20.0, "knee": 10.0, "rest_hip": 0.3, "rest_knee": -0.6},
    "encoder_offset": {"hip": 0.02, "knee": -0.03},
    "backlash": {"hip": 0.01, "knee": 0.02},
    "torque_saturation": {"hip": 100.0, "knee": 150.0},
}


@pytest.fixture(scope="module")
def model():
    return HopperModel(load_robot("ghent").robot)


@pytest.fixture
def samples(rng):
    n = 50
    t = np.arange(n) * 1e-3
    q = np.column_stack([rng.uniform(0.3, 1.2, n), rng.uniform(0, 1.2, n), rng.uniform(-2.4, 0, n)])
    v = rng.normal(0, 1.0, (n, 3))
    a = rng.normal(0, 5.0, (n, 3))
    tau = rng.normal(0, 120.0, (n, 2))
    return Samples(q, v, a, tau, t)


def test_every_library_effect_is_covered():
    assert set(VALUES) == set(EFFECTS)
    for name in ("joint_viscous", "joint_coulomb", "rail_viscous", "rail_coulomb", "armature",
                 "payload", "torque_scale", "delay", "joint_spring", "encoder_offset",
                 "backlash", "torque_saturation"):
        assert name in EFFECTS


@pytest.mark.parametrize("name", sorted(n for n, c in EFFECTS.items() if c.linear))
def test_regressor_matches_finite_differences(name, samples, model):
    e = make_effect(name, VALUES[name])
    Y = e.regressor(samples, model)
    assert Y.shape == (len(samples), 3, len(e.params))
    theta = e.theta
    eps = 1e-6
    for k in range(len(theta)):
        d = np.zeros_like(theta)
        d[k] = eps
        fd = (e.with_theta(theta + d).force(samples, model)
              - e.with_theta(theta - d).force(samples, model)) / (2 * eps)
        np.testing.assert_allclose(Y[:, :, k], fd, rtol=1e-5, atol=1e-6)


def test_closed_forms(samples, model):
    s = samples
    f = make_effect("joint_viscous", VALUES["joint_viscous"]).force(s)
    np.testing.assert_allclose(f[:, 1], -4.0 * s.v[:, 1])
    np.testing.assert_allclose(f[:, 0], 0.0)
    f = make_effect("rail_viscous", VALUES["rail_viscous"]).force(s)
    np.testing.assert_allclose(f[:, 0], -2.28 * s.v[:, 0])  # thesis eq. 3.3
    f = make_effect("joint_coulomb", VALUES["joint_coulomb"]).force(s)
    fast = np.abs(s.v[:, 2]) > 0.1
    np.testing.assert_allclose(f[fast, 2], -7.0 * np.sign(s.v[fast, 2]), rtol=1e-6)
    f = make_effect("torque_scale", VALUES["torque_scale"]).force(s)
    np.testing.assert_allclose(f[:, 1], 0.1 * s.tau[:, 0], atol=1e-9)
    f = make_effect("torque_saturation", VALUES["torque_saturation"]).force(s)
    np.testing.assert_allclose(f[:, 2], np.clip(s.tau[:, 1], -150, 150) - s.tau[:, 1])
    f = make_effect("joint_spring", VALUES["joint_spring"]).force(s)
    np.testing.assert_allclose(f[:, 1], -20.0 * (s.q[:, 1] - 0.3))


def test_delay_shifts_torque(samples):
    e = make_effect("delay", {"seconds": 0.004})
    f = e.force(samples)
    # tau(t - 4 ms) - tau(t), exactly on the 1 ms grid
    np.testing.assert_allclose(f[10:, 1], samples.tau[6:-4, 0] - samples.tau[10:, 0], atol=1e-9)


def test_inertial_effects_match_pinocchio(samples, model):
    robot = load_robot("ghent").robot
    bare = HopperModel(robot, inertial_effects=False)
    heavy = HopperModel(robot.with_effects({"payload": {"mass": 15.0},
                                            "armature": {"hip": 0.4, "knee": 0.5}}))
    arm = make_effect("armature", VALUES["armature"])
    pay = make_effect("payload", VALUES["payload"])
    for i in range(5):
        q, v, a = samples.q[i], samples.v[i], samples.a[i]
        diff = heavy.inverse_dynamics(q, v, a) - bare.inverse_dynamics(q, v, a)
        sub = samples.subset(np.array([i]))
        np.testing.assert_allclose(-(arm.force(sub, model) + pay.force(sub, model))[0], diff,
                                   atol=1e-9)


def test_encoder_offset_is_first_order_inverse_dynamics_shift(samples, model):
    e = make_effect("encoder_offset", {"hip": 1e-4, "knee": -2e-4})
    s = samples.subset(np.arange(5))
    f = e.force(s, model)
    for i in range(5):
        shifted = s.q[i] + np.array([0.0, 1e-4, -2e-4])
        d = model.inverse_dynamics(shifted, s.v[i], s.a[i]) - model.inverse_dynamics(
            s.q[i], s.v[i], s.a[i])
        np.testing.assert_allclose(f[i], d, rtol=1e-3, atol=1e-7)


def test_effect_parameter_names_have_units():
    for cls in EFFECTS.values():
        for p in cls.params:
            assert p.unit, f"{cls.name}.{p.name} has no unit"
