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


def test_robot_file_effects_are_parsed_once_into_typed_objects(ghent):
    from hopper_rt.core.effects import Armature, EffectSet, JointViscous, Payload, RailViscous

    effects = ghent.robot.effects
    assert isinstance(effects, EffectSet)
    assert isinstance(effects.get(JointViscous), JointViscous)
    assert effects.get(Payload) is None
    # the aggregates the simulator, controller, estimator and URDF export use
    assert effects.viscous_damping() == (0.5, 5.0, 5.0)
    assert effects.reflected_inertia() == (0.0, 0.43, 0.43)
    assert effects.base_mass_kg() == 0.0
    heavier = effects.replaced(Payload({"mass": 2.0}), RailViscous({"b": 1.5}))
    assert heavier.base_mass_kg() == 2.0 and heavier.viscous_damping()[0] == 1.5
    assert effects.viscous_damping()[0] == 0.5  # immutable
    assert heavier.without(Payload, RailViscous).to_table() == effects.without(
        RailViscous).to_table()
    assert Armature in {type(e) for e in effects}


def test_effect_set_round_trips_through_the_robot_file_table(ghent):
    from hopper_rt.core.config import to_table
    from hopper_rt.core.effects import EffectSet

    table = to_table(ghent.robot)["effects"]
    assert EffectSet.parse_table(table) == ghent.robot.effects
    assert ghent.robot.with_effects(table) == ghent.robot


def test_bad_effect_table_names_the_key():
    import pytest

    from hopper_rt.core.effects import EffectSet
    from hopper_rt.core.errors import ModelFileError

    with pytest.raises(ModelFileError, match=r"effects\.joint_viscous\.hipp"):
        EffectSet.parse_table({"joint_viscous": {"hipp": 1.0}}, "robot.toml")


def test_runtime_consumers_never_read_an_effect_by_name():
    """The simulator, model, URDF export, controller, estimators, runtime and drivers ask the
    effect objects; only the effect library (and the calibration that fits parameters) reads a
    parameter by its name."""
    import re
    from pathlib import Path

    from hopper_rt.core.effects import EFFECTS

    root = Path(__file__).resolve().parents[1]
    files = [root / "hopper_rt/core/sim.py", root / "hopper_rt/core/model.py",
             root / "hopper_rt/core/urdf.py", *(root / "hopper_rt/control").glob("*.py"),
             *(root / "hopper_rt/runtime").glob("*.py"), *(root / "hopper_rt/bringup").glob("*.py"),
             *(root / "drivers").glob("*.py")]
    # the fault injector's "delay" is a fault kind (late frames), not the effect
    # pybullet.py: a validation plant (hanging only) that maps the few effects PyBullet has onto
    # its joints and refuses the rest by name (issue 15 follow-up: move it onto the effect objects)
    files = [f for f in files if f.name not in ("faults.py", "fault_matrix.py", "pybullet.py")]
    names = "|".join(EFFECTS)
    pattern = re.compile(rf"""\.values\[|["']({names})["']""")
    offenders = [f"{f.relative_to(root)}:{i}: {line.strip()}" for f in files
                 for i, line in enumerate(f.read_text().splitlines(), 1) if pattern.search(line)]
    assert not offenders, "\n".join(offenders)
