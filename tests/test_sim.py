import math

import numpy as np
import pytest

from hopper_rt.core.errors import SimulationError
from hopper_rt.core.sim import SensorNoise, SimOptions, Simulator


@pytest.fixture
def frictionless(ghent):
    return ghent.robot.with_effects({})


def test_flight_conserves_energy_without_friction(frictionless):
    sim = Simulator(frictionless, SimOptions(actuator_limits="none"))
    q0 = sim.model.neutral(0.5, height_m=3.0)
    sim.reset(q0, np.array([1.0, 0.3, -0.4]))  # swinging legs (inside the end stops)
    e0 = sim.energy()
    for _ in range(600):
        sim.step(np.zeros(2))
    assert sim.mode == "flight"
    assert abs(sim.energy() - e0) / e0 < 1e-3  # issue target: 0.1 %
    assert abs(sim.energy() - e0) / e0 < 1e-8  # what RK4 at 1 ms actually achieves


def test_touchdown_time_is_located_inside_the_step(frictionless):
    sim = Simulator(frictionless, SimOptions(actuator_limits="none"))
    q0 = sim.model.neutral(0.4, height_m=1.5)
    sim.reset(q0)
    drop = sim.model.foot_position_world(q0)[1]
    expected = math.sqrt(2 * drop / 9.81)  # the leg is frozen: free fall of the whole body
    for _ in range(1000):
        sim.step(np.zeros(2))
        if any(e.kind == "touchdown" for e in sim.events):
            break
    td = next(e for e in sim.events if e.kind == "touchdown")
    assert td.t_s == pytest.approx(expected, abs=1e-6)
    assert td.t_s % 1e-3 > 1e-6  # not rounded to the control step


def test_plastic_impact_stops_the_foot_and_loses_energy(frictionless):
    sim = Simulator(frictionless, SimOptions(actuator_limits="none"))
    sim.reset(sim.model.neutral(0.4, height_m=1.2))
    e0 = sim.energy()
    while not sim.in_contact:
        sim.step(np.zeros(2))
    J = sim.model.jacobian_foot_world(sim.q)
    assert sim.mode in ("stick", "slide")
    assert abs(J[1] @ sim.v) < 1e-9  # no normal velocity after the plastic impulse
    if sim.mode == "stick":
        assert abs(J[0] @ sim.v) < 1e-9
    assert sim.energy() < e0 - 1.0  # a plastic impact dissipates


def test_standing_ground_force_equals_weight(ghent):
    sim = Simulator(ghent.robot, SimOptions(actuator_limits="all"))
    sim.reset(sim.model.neutral(0.6))
    for _ in range(1500):  # PD holds the pose
        m = sim.measurement
        sim.step(800 * (np.array([0.6, -1.2]) - m.q) - 40 * m.dq)
    assert sim.mode == "stick"
    assert sim.grf[1] == pytest.approx(sim.model.total_mass_kg * 9.81, rel=1e-3)
    assert sim.model.foot_position_world(sim.q)[1] == pytest.approx(0.0, abs=1e-9)


def test_leg_that_pulls_takes_off(ghent):
    sim = Simulator(ghent.robot, SimOptions(actuator_limits="none"))
    sim.reset(sim.model.neutral(0.6))
    for _ in range(50):
        sim.step(np.array([150.0, -300.0]))  # fold the leg hard: the foot leaves
    assert sim.mode == "flight"
    assert any(e.kind == "takeoff" for e in sim.events)


def test_friction_cone_violation_slides(ghent):
    robot = ghent.robot
    sim = Simulator(robot, SimOptions(actuator_limits="none"))
    sim.reset(sim.model.neutral(0.6))
    for _ in range(30):
        sim.step(np.array([-250.0, 0.0]))  # hip torque alone: a large horizontal force
    assert any(e.kind == "foot_slip" for e in sim.events)


def test_trampoline_is_a_spring_under_the_foot(ghent):
    robot = ghent.robot.with_effects({})
    sim = Simulator(robot, SimOptions(actuator_limits="none", ground="trampoline"))
    k, h = sim.k_tramp, sim.h_tramp
    q0 = sim.model.neutral(0.5)
    q0[0] += h - 0.02  # foot 2 cm into the trampoline
    sim.reset(q0)
    assert sim.mode == "trampoline"
    # hold the leg rigid with a stiff PD; the force is the spring force
    x = h - sim.model.foot_position_world(sim.q)[1]
    _, lam = sim._accel(sim.q, sim.v, np.zeros(2), "trampoline")
    assert x == pytest.approx(0.02)
    assert lam[1] == pytest.approx(k * x, rel=1e-9)
    # a rigid leg on the spring oscillates at sqrt(k/m)
    ys = []
    for _ in range(3000):
        m = sim.measurement
        sim.step(3000 * (np.array([0.5, -1.0]) - m.q) - 30 * m.dq)
        ys.append(sim.q[0])
    ys = np.array(ys)
    crossings = np.flatnonzero(np.diff(np.sign(ys - ys.mean())) > 0)
    period = np.mean(np.diff(crossings)) * 1e-3
    m_tot = sim.model.total_mass_kg
    assert period == pytest.approx(2 * math.pi * math.sqrt(m_tot / k), rel=0.03)


def test_effects_are_applied_by_the_simulator(ghent):
    def fall(effects, v0):
        robot = ghent.robot.with_effects(effects)
        sim = Simulator(robot, SimOptions(actuator_limits="none", clamped=False))
        sim.reset(sim.model.neutral(0.4, height_m=3.0), np.array([v0, 0.0, 0.0]))
        for _ in range(300):
            sim.step(np.zeros(2))
        return sim
    free = fall({}, 2.0)
    rail = fall({"rail_viscous": {"b": 50.0}}, 2.0)
    assert rail.q[0] < free.q[0] - 0.01
    coul = fall({"rail_coulomb": {"f": 40.0}}, 2.0)
    assert coul.q[0] < free.q[0] - 0.01


def test_torque_limit_and_speed_limit(ghent):
    sim = Simulator(ghent.robot, SimOptions(actuator_limits="all", clamped=True))
    sim.reset(np.array([1.5, 0.3, -0.6]))
    for _ in range(2000):
        rotor = 0.43 * sim.a[2]  # the clutch carries tau - I_act qdd (qdd of the last step)
        sim.step(np.array([0.0, 400.0]))
        # the speed governor may only reduce it further
        assert sim.tau_applied[1] <= 270 + rotor + 1e-6
    speed = 57 * 2 * math.pi / 60
    assert abs(sim.v[2]) <= speed * 1.001 or sim.q[2] > 0.6  # at the end stop
    assert any(e.kind == "clutch_slip" for e in sim.events)


def test_sensor_noise_is_seeded(ghent):
    def run(seed):
        sim = Simulator(ghent.robot, SimOptions(noise=SensorNoise.realistic(), seed=seed,
                                                clamped=True))
        sim.reset(np.array([1.5, 0.3, -0.6]))
        out = [sim.step(np.array([1.0, 2.0])).tau_nm.copy() for _ in range(20)]
        return np.array(out)
    np.testing.assert_array_equal(run(3), run(3))
    assert not np.array_equal(run(3), run(4))


def test_non_finite_command_is_refused(ghent):
    sim = Simulator(ghent.robot)
    with pytest.raises(SimulationError, match="non-finite"):
        sim.step(np.array([math.nan, 0.0]))


def test_hanging_base_stays_clamped(ghent):
    sim = Simulator(ghent.robot, SimOptions(clamped=True))
    sim.reset(np.array([1.2, 0.5, -1.0]))
    for _ in range(500):
        sim.step(np.array([5.0, -3.0]))
    assert sim.q[0] == pytest.approx(1.2)
    assert sim.mode == "clamped"


def test_take_off_does_not_chatter(ghent):
    # At lift-off the pinned foot can need a pull while the free foot would fall back into
    # the ground: the simulator must let it slide off, not re-touch every microsecond.
    from hopper_rt.studies.scenario import run_jumping

    res = run_jumping(ghent.robot, ghent.controller, duration_s=3.0, target=1.5,
                      limits=ghent.safety.ground,
                      options=SimOptions(actuator_limits="torque"))
    touchdowns = np.array([e.t_s for e in res.events if e.kind == "touchdown"])
    per_ms = np.bincount(np.floor(touchdowns * 1e3).astype(int))
    assert touchdowns.size >= 2  # it hops
    assert per_ms.max() <= 2  # before the fix: 7 (the step's cap of mode switches)
    # the plant's clock keeps pace with the controller's (no step ends short)
    assert np.allclose(np.diff(res.t), 1e-3, atol=1e-9)


def test_contact_events_cost_a_few_integrations(ghent):
    """Events are located on the step's interpolant first: a touchdown or take-off costs at most
    6 RK4 integrations (it took 5-14 when every trial point was integrated)."""
    from hopper_rt.control.controller import Controller, Phase
    from hopper_rt.control.estimator import BallisticEstimator
    from hopper_rt.core.model import HopperModel
    from hopper_rt.core.sim import Simulator

    sim = Simulator(ghent.robot, SimOptions(actuator_limits="torque"))
    ctl = Controller(HopperModel(ghent.robot), ghent.controller)
    est = BallisticEstimator()
    sim.reset(sim.model.neutral(ghent.controller.touchdown.start_angle_rad))
    est.reset(float(sim.q[0]), True)
    ctl.reset(Phase.LIFTOFF)
    worst = {}
    m = sim.measurement
    for _ in range(4000):
        kin = ctl.kinematics(m.q, m.dq)
        tau = ctl.update(m.t_s, m.q, m.dq, m.contact, est.update(m.t_s, m.contact, kin), kin)
        n_events, n_rk4 = len(sim.events), sim.integrations
        sim.step(tau)
        for ev in sim.events[n_events:]:
            if ev.kind in ("touchdown", "takeoff") and len(sim.events) - n_events == 1:
                worst[ev.kind] = max(worst.get(ev.kind, 0), sim.integrations - n_rk4)
    assert set(worst) == {"touchdown", "takeoff"}
    assert max(worst.values()) <= 6, worst


# --- the thesis's plant (thesis 5.1.2): no rotor in the dynamics, the limit T_slip - I_act qdd
def test_thesis_plant_below_its_limit_is_the_leg_without_rotors(ghent):
    """Below the limit the thesis's plant is exactly the robot without the armature effect."""
    from hopper_rt.core.effects import Armature

    no_rotor = ghent.robot.with_effects(ghent.robot.effects.without(Armature))
    runs = []
    for robot, plant in ((ghent.robot, "thesis"), (no_rotor, "ours")):
        sim = Simulator(robot, SimOptions(clamped=True, plant=plant))
        sim.reset(np.array([1.5, 0.2, -0.8]))
        for i in range(300):
            sim.step(np.array([20.0 * math.sin(i * 0.02), -15.0]))
        runs.append(sim)
    assert float(runs[0].model.model.armature.max()) == 0.0
    np.testing.assert_array_equal(runs[0].q, runs[1].q)
    np.testing.assert_array_equal(runs[0].v, runs[1].v)
    # and the rotors make a difference: our plant with them moves less
    ours = Simulator(ghent.robot, SimOptions(clamped=True))
    ours.reset(np.array([1.5, 0.2, -0.8]))
    for i in range(300):
        ours.step(np.array([20.0 * math.sin(i * 0.02), -15.0]))
    assert abs(ours.q[2] - runs[0].q[2]) > 0.05


def test_thesis_plant_at_its_limit_is_a_rotor_driven_at_the_slip_torque(ghent):
    """Where T_slip - I_act qdd binds, the joint gets T_slip less what accelerates the rotor:
    the same motion as our plant (rotors in the dynamics) driven at exactly +-T_slip, whose
    clutch then carries T_slip - I |qdd| < T_slip and does not slip. The law holds at each
    instant, with that instant's acceleration."""
    q0 = np.array([1.5, -0.4, -1.2])
    thesis = Simulator(ghent.robot, SimOptions(clamped=True, plant="thesis"))
    ours = Simulator(ghent.robot, SimOptions(clamped=True))
    thesis.reset(q0)
    ours.reset(q0)
    for _ in range(80):  # until the knee nears its end stop
        thesis.step(np.array([1000.0, -1000.0]))  # both limits bind
        ours.step(np.array([270.0, -270.0]))
        assert thesis.a[1] > 0.0 > thesis.a[2]
        np.testing.assert_allclose(thesis.tau_applied, [270.0 - 0.43 * thesis.a[1],
                                                        -270.0 - 0.43 * thesis.a[2]], atol=1e-9)
    np.testing.assert_allclose(thesis.q, ours.q, atol=1e-9)
    np.testing.assert_allclose(thesis.v, ours.v, atol=1e-8)
    assert thesis.q[1] > q0[1] + 0.3  # it moved
    assert any(e.kind == "clutch_slip" for e in thesis.events)
    assert not any(e.kind == "clutch_slip" for e in ours.events)


def test_thesis_plant_jumps_through_the_pipeline(ghent):
    """Closed loop on the thesis's plant: the controller's model drops the rotors as the plant
    does, the velocity trip is off (no speed limit), the leg hops and the limit binds."""
    from hopper_rt.studies.scenario import run_jumping, study_limits

    opts = SimOptions(plant="thesis")
    assert math.isinf(study_limits(ghent.safety.ground, opts).velocity_limit_rad_s)
    assert study_limits(ghent.safety.ground, SimOptions()) == ghent.safety.ground
    res = run_jumping(ghent.robot, ghent.controller, duration_s=4.0, target=1.5,
                      limits=ghent.safety.ground, options=opts)
    assert not res.failed and not res.slips
    assert len(res.apex_heights) >= 2
    assert res.event_counts().get("clutch_slip", 0) >= 1
    assert np.abs(res.tau_applied).max() < 270.0 + 0.43 * 200.0  # bounded by the law
