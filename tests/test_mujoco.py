"""The Ghent leg in MuJoCo: the same dynamics as our Pinocchio model, the rig's measurements."""

import math

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from hopper_rt.core.errors import ModelFileError  # noqa: E402
from hopper_rt.core.mjcf import MujocoContact, to_mjcf  # noqa: E402
from hopper_rt.core.model import HopperModel  # noqa: E402
from hopper_rt.core.sensors import SensorNoise, SwitchSettings  # noqa: E402
from hopper_rt.core.sim import SimOptions, Simulator  # noqa: E402
from hopper_rt.core.types import Command  # noqa: E402
from hopper_rt.drivers import DriverError, open_driver  # noqa: E402
from hopper_rt.drivers.mujoco import MujocoDriver  # noqa: E402

PERFECT = SensorNoise()


def _viscous(robot):
    return np.array(robot.effects.viscous_damping())


@pytest.mark.parametrize("clamped", [True, False])
def test_mujoco_accelerations_equal_pinocchio(ghent, rng, clamped):
    """At random states inside the joint limits, without contact, MuJoCo's forward dynamics and
    Pinocchio's ABA (with the file's armature, damping) give the same accelerations."""
    robot = ghent.robot
    drv = MujocoDriver(robot, clamped=clamped, noise=PERFECT, clamp_height_m=2.5,
                       start_q=np.array([2.5, 0.3, -0.6]))
    model = HopperModel(robot)
    b = _viscous(robot)
    m, d = drv.model, drv.data
    worst = 0.0
    for _ in range(25):
        q = np.array([2.5, rng.uniform(-0.5, 1.5), rng.uniform(-2.9, 0.5)])
        v = rng.normal(0.0, 2.0, 3)
        if clamped:
            v[0] = 0.0
        tau = rng.uniform(-100.0, 100.0, 2)
        drv.reset(q, v)
        d.ctrl[:] = tau
        mujoco.mj_forward(m, d)
        assert d.ncon == 0
        f = np.array([0.0, *tau]) - b * v
        if clamped:
            # the rail row carries the clamp: solve the hip/knee rows with a_rail = 0
            M, h = model.mass_matrix(q), model.bias(q, v)
            a_pin = np.linalg.solve(M[1:, 1:], (f - h)[1:])
            a_mj = d.qacc.copy()
        else:
            a_pin = model.forward_dynamics(q, v, f)
            a_mj = d.qacc.copy()
        worst = max(worst, float(np.max(np.abs(a_pin - a_mj))))
    assert worst < 1e-8


def _swing(robot, q0, integrator):
    """The same open-loop torque sequence on MuJoCo and on our simulator, base clamped; the
    largest joint-angle difference and the range swept."""
    drv = MujocoDriver(robot, clamped=True, clamp_height_m=float(q0[0]), start_q=q0,
                       noise=PERFECT, integrator=integrator).open()
    sim = Simulator(robot, SimOptions(actuator_limits="none", clamped=True, substeps=5))
    sim.reset(q0)
    err, swept = 0.0, []
    for k in range(2000):
        t = k * 1e-3
        tau = np.array([20.0 * math.sin(6.0 * t), 12.0 * math.sin(9.0 * t + 1.0)])
        drv.write(Command(tau))
        sim.step(tau)
        err = max(err, float(np.max(np.abs(drv.state()[0][1:] - sim.q[1:]))))
        swept.append(sim.q[1:].copy())
    return err, np.array(swept)


def test_hanging_swing_agrees_with_our_simulator(ghent):
    """Same torques, base clamped, inside the joint limits: MuJoCo's RK4 at 0.2 ms and our
    simulator's RK4 at 0.2 ms give the same trajectory; MuJoCo's implicitfast (first order in the
    damping) stays within 1 mrad over 2 s of swinging."""
    q0 = np.array([1.5, 0.5, -0.9])
    err, swept = _swing(ghent.robot, q0, "RK4")
    assert np.ptp(swept[:, 0]) > 0.8 and np.ptp(swept[:, 1]) > 0.3  # it swung...
    lim = ghent.robot.joint_limits
    assert lim.hip_rad[0] < swept[:, 0].min() and swept[:, 0].max() < lim.hip_rad[1]  # ...freely
    assert err < 1e-9
    err_implicit, _ = _swing(ghent.robot, q0, "implicitfast")
    assert 1e-9 < err_implicit < 1e-3


def test_native_effects_are_in_the_mjcf(ghent):
    robot = ghent.robot.with_effects({
        "joint_viscous": {"hip": 5.0, "knee": 4.0}, "joint_coulomb": {"hip": 3.0, "knee": 2.0},
        "rail_viscous": {"b": 0.5}, "rail_coulomb": {"f": 7.0},
        "armature": {"hip": 0.43, "knee": 0.4}, "payload": {"mass": 2.5},
        "joint_spring": {"hip": 10.0, "knee": 0.0, "rest_hip": 0.2, "rest_knee": 0.0}})
    m = mujoco.MjModel.from_xml_string(to_mjcf(robot))
    jid = {n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in ("rail", "hip", "knee")}
    dof = {n: m.jnt_dofadr[j] for n, j in jid.items()}
    assert m.dof_damping[dof["hip"]] == 5.0 and m.dof_damping[dof["knee"]] == 4.0
    assert m.dof_damping[dof["rail"]] == 0.5
    assert m.dof_frictionloss[dof["hip"]] == 3.0 and m.dof_frictionloss[dof["rail"]] == 7.0
    assert m.dof_armature[dof["knee"]] == pytest.approx(0.4)
    assert m.jnt_stiffness[jid["hip"]] == 10.0
    assert m.qpos_spring[m.jnt_qposadr[jid["hip"]]] == pytest.approx(0.2)
    base = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "base")
    assert m.body_mass[base] == pytest.approx(robot.base.mass_kg + 2.5)
    assert sum(m.body_mass) == pytest.approx(HopperModel(robot).total_mass_kg)
    with pytest.raises(ModelFileError, match="stiction"):
        to_mjcf(robot.with_effects({"joint_coulomb": {"hip": 1.0, "variant": "stiction"}}))
    # the constraint-type variant is what frictionloss is
    c = mujoco.MjModel.from_xml_string(to_mjcf(robot.with_effects(
        {"joint_coulomb": {"hip": 1.5, "knee": 2.5, "variant": "constraint"}})))
    assert c.dof_frictionloss[dof["hip"]] == 1.5 and c.dof_frictionloss[dof["knee"]] == 2.5


def test_frictionloss_holds_the_hanging_leg_below_its_level(ghent):
    """Coulomb friction goes in as MuJoCo's constraint-type frictionloss: a torque below it does
    not move the joint, one above it does."""
    robot = ghent.robot.with_effects({"joint_coulomb": {"hip": 20.0, "knee": 20.0}})
    q0 = np.array([1.5, 0.0, 0.0])  # hanging straight: no gravity torque
    for tau, moves in ((15.0, False), (30.0, True)):
        drv = MujocoDriver(robot, clamped=True, start_q=q0, noise=PERFECT).open()
        for _ in range(300):
            drv.write(Command(np.array([0.0, tau])))
        assert (abs(drv.state()[0][2]) > 0.05) == moves, tau


def test_standing_leg_ground_force_and_switches(ghent):
    robot = ghent.robot
    drv = MujocoDriver(robot, start_angle_rad=0.6, noise=PERFECT).open()
    for _ in range(1500):
        m = drv.read()
        drv.write(Command(1500 * (np.array([0.6, -1.2]) - m.q) - 60 * m.dq))
    m = drv.read()
    foot = drv.foot()
    assert foot.force_n[1] == pytest.approx(HopperModel(robot).total_mass_kg * 9.81, rel=0.01)
    assert abs(foot.force_n[0]) < 0.8 * foot.force_n[1]  # inside the friction cone
    assert m.contact
    assert math.isnan(m.q_rail_m)  # no rail encoder on the rig
    # the foot point is at the floor (y = 0 at touch): MuJoCo's soft contact sinks a little
    assert -2e-3 < foot.position_m[1] < 0.0
    # in flight the force is zero and the switches open; they close at the landing
    drv.reset(np.array([1.3, 0.6, -1.2]))
    flight = []
    for _ in range(600):
        m = drv.read()
        flight.append((m.contact, drv.foot().force_n[1]))
        drv.write(Command(1500 * (np.array([0.6, -1.2]) - m.q) - 60 * m.dq))
    contact, force = np.array(flight).T
    first = int(np.argmax(contact))
    assert first > 100 and not contact[:first].any() and np.all(force[:first] == 0.0)
    assert contact[-100:].all()
    assert force[first] > 15.0  # the first switch closes at 15 N


def test_switch_thresholds_and_bounce(ghent):
    """Three switches at 15/20/25 N; with bounce the output chatters after each edge, then
    settles on the ideal state."""
    from hopper_rt.core.sensors import ContactSwitches

    sw = ContactSwitches(SwitchSettings(thresholds_n=(15.0, 20.0, 25.0)),
                         np.random.default_rng(0))
    sw.reset(0.0)
    assert not sw.update(0.0, 14.0)
    assert sw.update(0.001, 16.0) and sw.closed == [True, False, False]
    assert sw.update(0.002, 30.0) and sw.closed == [True, True, True]
    bouncy = ContactSwitches(SwitchSettings(thresholds_n=(20.0,), bounce_s=0.01),
                             np.random.default_rng(1))
    bouncy.reset(0.0)
    out = [bouncy.update(k * 1e-3, 100.0) for k in range(40)]
    assert not all(out[:3])  # chatter right after the touchdown edge
    assert all(out[10:])  # settled within the bounce time
    assert bouncy.edges > 2


def test_measurements_are_quantized_noisy_and_seeded(ghent):
    robot = ghent.robot

    def run(seed):
        drv = MujocoDriver(robot, clamped=True, seed=seed,
                           start_q=np.array([1.5, 0.4, -0.8])).open()
        rows = []
        for _ in range(400):
            drv.write(Command(np.array([10.0, -5.0])))
            m = drv.read()
            q, v = drv.state()
            rows.append([*m.q, *m.dq, *m.tau_nm, *q[1:], *v[1:]])
        return np.array(rows)

    a = run(3)
    np.testing.assert_array_equal(a, run(3))
    assert not np.array_equal(a, run(4))
    res = 2 * math.pi / 2**17
    np.testing.assert_allclose(np.round(a[:, 0:2] / res) * res, a[:, 0:2], atol=1e-12)
    assert np.max(np.abs(a[:, 0:2] - a[:, 6:8])) <= res / 2 + 1e-12
    dv = a[:, 2:4] - a[:, 8:10]
    assert np.std(dv) == pytest.approx(0.01, rel=0.15)
    dtau = a[:, 4:6] - np.array([10.0, -5.0])
    assert np.std(dtau) == pytest.approx(0.3, rel=0.15)


def test_driver_effects_act_on_the_torque_and_the_measurements(ghent):
    """torque_scale on the torque path, encoder_offset on the measurement (MuJoCo has neither)."""
    q0 = np.array([1.5, 0.0, 0.0])
    plain = MujocoDriver(ghent.robot, clamped=True, start_q=q0, noise=PERFECT).open()
    effects = {**ghent.robot.effects.to_table(), "torque_scale": {"hip": 1.0, "knee": 0.5},
               "encoder_offset": {"hip": 0.01, "knee": 0.0}}
    scaled = MujocoDriver(ghent.robot.with_effects(effects), clamped=True, start_q=q0,
                          noise=PERFECT).open()
    for _ in range(100):
        plain.write(Command(np.array([0.0, 20.0])))
        scaled.write(Command(np.array([0.0, 40.0])))
    np.testing.assert_allclose(plain.state()[0], scaled.state()[0], atol=1e-9)
    assert scaled.read().q[0] == pytest.approx(plain.read().q[0] + 0.01, abs=1e-12)
    assert scaled.tau_applied[1] == pytest.approx(20.0)


def test_options_are_checked(ghent):
    with pytest.raises(TypeError):
        open_driver("mujoco", robot=ghent.robot, stiffness=3.0)
    with pytest.raises(DriverError, match="divide"):
        MujocoDriver(ghent.robot, timestep_s=3e-4)
    with pytest.raises(DriverError, match="time constant"):
        MujocoDriver(ghent.robot, contact=MujocoContact(time_constant_s=2e-4))
    with pytest.raises(ValueError, match="time_constant_s"):
        MujocoContact(time_constant_s=-1.0)


def test_hopper_run_on_mujoco(hopper, tmp_path):
    """The runtime (supervisor included) on the MuJoCo rig: a jump, a landing and the next
    push without a safety trip (the rig's noisy torques stay below the trip level)."""
    out = hopper("run", "--driver", "mujoco", "--fast", "--duration", "3", "--mj-time-constant",
                 "0.002", "--out", tmp_path, "--json")
    assert out["driver"] == "mujoco"
    assert out["ticks"] == 3000
    assert out["apex_source"] == "rail"  # the plant's true height, logged as the sim's is
    assert len(out["apex_heights"]) >= 1 and out["apex_heights"][0] > 1.2
    assert not out["safety"]["latched"], out["safety"]["faults"]
