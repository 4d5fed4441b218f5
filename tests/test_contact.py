"""Contact that is not our rigid ground: the debounce, the compliant foot, the switches, and the
controller on them and on another engine."""

import dataclasses
import math

import numpy as np
import pytest

from hopper_rt.control.contact import ContactDebounce, ContactGains
from hopper_rt.control.estimator import BallisticEstimator, LegKinematics
from hopper_rt.core.sensors import SensorNoise, SwitchSettings
from hopper_rt.core.sim import SimOptions, Simulator
from hopper_rt.studies.scenario import run_jumping


def _compliant(robot, **kw):
    return dataclasses.replace(robot, contact=dataclasses.replace(
        robot.contact, ground="compliant", **kw))


# --- debounce ------------------------------------------------------------------------------------
def test_debounce_bridges_bounces_and_dates_the_takeoff_back():
    d = ContactDebounce(ContactGains(open_s=0.03, blank_s=0.05))
    d.reset(True)
    pattern = [True] * 10 + [False, True, False, False, True] + [True] * 10  # chatter
    for k, closed in enumerate(pattern):
        assert d.update(k * 1e-3, closed)
    t_last = (len(pattern) - 1) * 1e-3
    k = len(pattern)
    while d.update(k * 1e-3, False):
        k += 1
    assert k * 1e-3 == pytest.approx(t_last + 0.03)  # open 30 ms without a break
    assert d.takeoff_s == pytest.approx(t_last)  # dated back to the last closed sample
    # a closure within the blanking time after the take-off is a bounce, a later one a landing
    assert not d.update(t_last + 0.04, True)
    assert d.update(t_last + 0.051, True)


def test_raw_mode_is_the_switch():
    d = ContactDebounce(ContactGains(mode="raw"))
    d.reset(True)
    assert [d.update(k * 1e-3, c) for k, c in enumerate([True, False, True, False])] == [
        True, False, True, False]


def test_ballistic_estimate_starts_where_the_foot_left():
    """Take-off with switch chatter: the flight is predicted from the last closed sample, and the
    apex is that of the true ballistic flight (the kinematics of the chattering ticks, a leg
    swinging in the air, do not enter it)."""
    g = 9.81
    e = BallisticEstimator(g)
    e.reset(0.5, True)
    y0, v0 = 0.8, 3.0
    for k in range(100):  # stance, rising at v0
        e.update(k * 1e-3, True, LegKinematics(height_m=y0 - v0 * (0.099 - k * 1e-3),
                                               vy_m_s=v0))
    swing = LegKinematics(height_m=0.95, vy_m_s=8.0)  # the leg extends in the air
    for k, closed in enumerate([False, False, True, False, True, False, False]):
        e.update(0.1 + k * 1e-3, closed, swing if not closed else LegKinematics(y0, v0))
    t_left = 0.104  # the last closed sample (the kinematics there: y0, v0)
    for k in range(107, 400):
        out = e.update(k * 1e-3, False, swing)
    assert out.flight
    t = 0.399 - t_left
    assert out.y_m == pytest.approx(y0 + v0 * t - 0.5 * g * t * t, abs=1e-9)
    out = e.update(0.8, True, LegKinematics(height_m=0.85, vy_m_s=-2.0))
    assert out.last_apex_m == pytest.approx(y0 + v0 ** 2 / (2 * g), rel=1e-9)


# --- the compliant foot -------------------------------------------------------------------------
@pytest.mark.parametrize("model,exponent", [("spring_damper", 1.0), ("hunt_crossley", 1.5)])
def test_compliant_standing_sinks_to_carry_the_weight(ghent, model, exponent):
    robot = _compliant(ghent.robot, foot_model=model, foot_stiffness_n_m=3e5,
                       foot_exponent=exponent)
    sim = Simulator(robot, SimOptions(actuator_limits="none"))
    sim.reset(sim.model.neutral(0.6))
    for _ in range(1500):
        m = sim.measurement
        sim.step(1500 * (np.array([0.6, -1.2]) - m.q) - 60 * m.dq)
    weight = sim.model.total_mass_kg * 9.81
    assert sim.in_contact and sim.mode == "compliant"
    assert sim.grf[1] == pytest.approx(weight, rel=1e-3)
    sink = -sim.model.foot_position_world(sim.q)[1]
    assert sink == pytest.approx((weight / 3e5) ** (1 / exponent), rel=1e-3)


def test_compliant_force_laws_by_hand(ghent):
    robot = _compliant(ghent.robot, foot_model="spring_damper", foot_stiffness_n_m=2e5,
                       foot_damping_n_s_m=1500.0, shear_stiffness_n_m=1e5,
                       shear_damping_n_s_m=800.0)
    sim = Simulator(robot)
    sim._anchor_x = 0.01
    fx, fy = sim._foot_force(np.array([0.012, -0.002]), np.array([0.1, -0.3]))
    assert fy == pytest.approx(2e5 * 0.002 + 1500.0 * 0.3)
    assert fx == pytest.approx(-1e5 * 0.002 - 800.0 * 0.1)
    # the floor never pulls; friction is capped at mu Fy
    assert sim._foot_force(np.array([0.0, -0.001]), np.array([0.0, 1.0])) == (0.0, 0.0)
    fx, fy = sim._foot_force(np.array([0.05, -0.002]), np.array([0.0, 0.0]))
    assert fx == pytest.approx(-robot.contact.friction_coefficient * fy)
    hc = Simulator(_compliant(ghent.robot, foot_model="hunt_crossley", foot_stiffness_n_m=4e6,
                              foot_exponent=1.5, foot_hc_damping_s_m=0.5))
    _, fy = hc._foot_force(np.array([0.0, -0.004]), np.array([0.0, -0.2]))
    assert fy == pytest.approx(4e6 * 0.004 ** 1.5 * (1 + 0.5 * 0.2))


def test_compliant_drop_rebounds_less_with_more_damping(ghent):
    """A leg dropped onto the floor (joints held by a PD): the foot springs back up after the
    impact, less the more damped the floor; no energy is created."""
    def drop(zeta):
        k = 3e5
        robot = _compliant(ghent.robot.with_effects({}), foot_model="spring_damper",
                           foot_stiffness_n_m=k,
                           foot_damping_n_s_m=2 * zeta * math.sqrt(k * 13.2))
        sim = Simulator(robot, SimOptions(actuator_limits="none"))
        sim.reset(sim.model.neutral(0.4, height_m=1.2))
        e0 = sim.energy()
        rebound, landed = 0.0, None
        for i in range(600):
            m = sim.measurement
            sim.step(400 * (np.array([0.4, -0.8]) - m.q) - 20 * m.dq)
            if sim.in_contact and landed is None:
                landed = i
            if landed is not None and i < landed + 40:  # the foot's upward speed
                rebound = max(rebound, float(sim.model.jacobian_foot_world(sim.q)[1] @ sim.v))
        return rebound, sim.energy() - e0

    soft, soft_de = drop(0.1)
    hard, hard_de = drop(1.5)
    assert soft > 0.2 and hard < 0.1 * soft
    assert soft_de < 0.0 and hard_de < 0.0


def test_compliant_foot_slips_outside_the_cone(ghent):
    sim = Simulator(_compliant(ghent.robot), SimOptions(actuator_limits="none"))
    sim.reset(sim.model.neutral(0.6))
    for _ in range(60):
        sim.step(np.array([-250.0, 0.0]))  # hip torque alone: a large horizontal force
    assert any(e.kind == "foot_slip" for e in sim.events)


def test_switches_threshold_and_bounce_in_the_simulated_measurement(ghent):
    robot = dataclasses.replace(ghent.robot, contact=dataclasses.replace(
        ghent.robot.contact, switches=SwitchSettings(thresholds_n=(60.0,), bounce_s=0.005)))
    sim = Simulator(robot, SimOptions(actuator_limits="none"))
    sim.reset(sim.model.neutral(0.4, height_m=1.0))
    out = []
    for _ in range(300):
        m = sim.measurement
        sim.step(600 * (np.array([0.4, -0.8]) - m.q) - 30 * m.dq)
        out.append((sim.in_contact, sim.measurement.contact, sim.grf[1]))
    touching, closed, force = np.array(out).T
    first = int(np.argmax(touching))
    assert not closed[:first].any()  # the switch stays open in flight
    assert 0 < closed[first:first + 5].sum() < 5  # it chatters after the touchdown...
    assert closed[-100:].all() and np.all(force[-100:] > 60.0)  # ...then carries the weight
    # outside the bounce windows a switch is closed exactly when the force exceeds its threshold
    settled = np.ones(len(out), bool)
    edges = np.flatnonzero(np.diff((force > 60.0).astype(int))) + 1
    for e in edges:
        settled[e:e + 6] = False
    np.testing.assert_array_equal(closed[settled], (force > 60.0)[settled])


# --- the controller on them --------------------------------------------------------------------
def test_controller_hops_on_a_stiff_compliant_foot(ghent):
    """k = 1e6 N/m, critically damped: before the touchdown brake and the clutch solved at each
    step the leg collapsed at its first landing."""
    k = 1e6
    robot = _compliant(ghent.robot, foot_model="spring_damper", foot_stiffness_n_m=k,
                       foot_damping_n_s_m=2 * math.sqrt(k * 13.2), shear_stiffness_n_m=k / 2,
                       shear_damping_n_s_m=math.sqrt(k * 13.2))
    res = run_jumping(robot, ghent.controller, duration_s=6.0, target=1.3,
                      options=SimOptions(actuator_limits="torque"))
    assert not res.failed and not res.slips
    assert len(res.apex_heights) >= 3
    assert np.all(np.abs(res.apex_heights[1:] - 1.3) < 0.1)


@pytest.mark.parametrize("time_constant_s", [0.002, pytest.param(0.004, marks=pytest.mark.slow),
                                             pytest.param(0.007, marks=pytest.mark.slow), 0.010])
def test_controller_hops_on_mujoco(ghent, time_constant_s):
    """The issue's 'done when': on MuJoCo (2-10 ms) at 1.3 m, NRMSE < 0.10 after two jumps, no
    collapse, no slip, with the rig's sensors and bouncing switches."""
    pytest.importorskip("mujoco")
    from hopper_rt.core.mjcf import MujocoContact

    res = run_jumping(ghent.robot, ghent.controller, duration_s=9.0, target=1.3,
                      engine="mujoco", options=SimOptions(seed=2),
                      mujoco={"contact": MujocoContact(time_constant_s=time_constant_s),
                              "switches": SwitchSettings.rig(20.0, 0.004)})
    assert not res.failed and not res.slips
    assert len(res.apex_heights) >= 5
    assert res.nrmse() < 0.10


def test_the_controller_before_failed_on_mujoco(ghent):
    """The same run with the switches as the phase and no touchdown brake: the stiff contact
    throws the leg out of its lift-off and it no longer reaches the target."""
    pytest.importorskip("mujoco")
    from hopper_rt.core.mjcf import MujocoContact

    ctl = dataclasses.replace(ghent.controller, contact=ContactGains(mode="raw"),
                              touchdown=dataclasses.replace(ghent.controller.touchdown,
                                                            brake=False))
    res = run_jumping(ghent.robot, ctl, duration_s=5.0, target=1.3, engine="mujoco",
                      mujoco={"contact": MujocoContact(time_constant_s=0.002),
                              "noise": SensorNoise()})
    assert len(res.apex_heights) == 0 or np.max(res.apex_heights) < 1.1
