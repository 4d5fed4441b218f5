"""The simulator on extreme but valid robot files: error control, stiff steps, the clutch law.

Every robot file that loads must simulate: light legs, no armature, high damping, stiff springs,
stiff feet and trampolines. Fixed-step RK4 at 1 ms (``error_control=False``, the simulator as it
was) diverges on most of these files; the error-controlled simulator must not, and on the
nominal file it must give exactly the fixed-step result.
"""

from importlib import resources

import numpy as np
import pytest
import tomlkit

from hopper_rt.core.errors import SimulationError
from hopper_rt.core.sim import SimOptions, Simulator
from hopper_rt.robots import parse_robot

GHENT = (resources.files("hopper_rt") / "robots" / "ghent.toml").read_text()


def variant(*, armature=True, light=False, tiny=False, damping=None, spring=None, ground=None,
            foot_stiffness=None, trampoline_stiffness=None):
    """A valid robot file: the Ghent file edited as a user would (through the loader)."""
    doc = tomlkit.parse(GHENT)
    if not armature:
        del doc["effects"]["armature"]
    if light:  # 0.2 kg and 0.05 kg point-mass segments
        for seg, mass in (("upper_leg", 0.2), ("lower_leg", 0.05)):
            doc[seg]["mass_kg"], doc[seg]["inertia_com_kg_m2"] = mass, 0.0
            doc[seg]["com_from_joint_m"] = 0.2
    if tiny:  # 10 g and 1 g segments
        for seg, mass in (("upper_leg", 0.01), ("lower_leg", 0.001)):
            doc[seg]["mass_kg"], doc[seg]["inertia_com_kg_m2"] = mass, 0.0
    if damping is not None:
        doc["effects"]["joint_viscous"]["hip"] = doc["effects"]["joint_viscous"]["knee"] = damping
        doc["effects"]["rail_viscous"]["b"] = 10.0 * damping
    if spring is not None:
        t = tomlkit.table()
        t["hip"], t["knee"], t["rest_hip"], t["rest_knee"] = spring, spring, 0.6, -1.2
        doc["effects"]["joint_spring"] = t
    if ground is not None:
        doc["contact"]["ground"] = ground
    if foot_stiffness is not None:
        doc["contact"]["foot_model"] = "spring_damper"
        doc["contact"]["foot_stiffness_n_m"] = foot_stiffness
        doc["contact"]["foot_damping_n_s_m"] = 1e4
    if trampoline_stiffness is not None:
        doc["contact"]["trampoline_stiffness_n_m"] = trampoline_stiffness
    return parse_robot(tomlkit.dumps(doc), "variant.toml")


EXTREME = {
    "no armature": dict(armature=False),
    "light legs": dict(armature=False, light=True),
    "light legs, damping 200 N m s/rad": dict(armature=False, light=True, damping=200.0),
    "light legs, springs 2e4 N m/rad": dict(armature=False, light=True, spring=2e4),
    "1 g leg, damping 1000 N m s/rad": dict(armature=False, tiny=True, damping=1000.0),
    "light legs, foot 1e7 N/m": dict(armature=False, light=True, ground="compliant",
                                     foot_stiffness=1e7),
    "light legs, trampoline 1e6 N/m": dict(armature=False, light=True, ground="trampoline",
                                           trampoline_stiffness=1e6),
}


def bang_bang(sim, duration_s, drop_m=1.2):
    """Drop the leg and drive it with full torque square waves into its end stops."""
    sim.reset(sim.model.neutral(0.6, height_m=drop_m))
    for i in range(int(round(duration_s / 1e-3))):
        t = i * 1e-3
        sim.step(np.array([265.0 * np.sign(np.sin(2 * np.pi * 3 * t)),
                           -265.0 * np.sign(np.sin(2 * np.pi * 5 * t + 1))]))
    return sim


@pytest.mark.parametrize("name", list(EXTREME))
def test_every_extreme_file_simulates_finitely(name):
    rf = variant(**EXTREME[name])
    sim = bang_bang(Simulator(rf.robot, SimOptions()), 0.25)
    assert np.isfinite(sim.q).all() and np.isfinite(sim.v).all()
    assert sim.t == pytest.approx(0.25)
    # the leg stays inside its end stops' reach: 265 N m pushes 5000 N m/rad stops by 0.053 rad
    lim = rf.robot.joint_limits
    assert lim.hip_rad[0] - 0.2 < sim.q[1] < lim.hip_rad[1] + 0.2
    assert lim.knee_rad[0] - 0.2 < sim.q[2] < lim.knee_rad[1] + 0.2


def test_fixed_step_rk4_diverges_on_these_files():
    """The sweep has teeth: the simulator as it was raises on most extreme files."""
    diverged = []
    for name, kw in EXTREME.items():
        rf = variant(**kw)
        try:
            bang_bang(Simulator(rf.robot, SimOptions(error_control=False)), 0.25)
        except SimulationError:
            diverged.append(name)
    assert len(diverged) >= 5, diverged


def test_nominal_file_is_exactly_fixed_step_rk4(ghent):
    """On the nominal file every 1 ms step passes the error test: the same states, bit for bit,
    as fixed-step RK4 (events still located), through touchdowns, stance and take-offs."""
    from hopper_rt.studies.scenario import run_jumping

    runs = [run_jumping(ghent.robot, ghent.controller, duration_s=2.5, target=1.5,
                        limits=ghent.safety.ground, options=SimOptions(error_control=ec))
            for ec in (True, False)]
    assert len(runs[0].apex_heights) >= 1
    assert [e.kind for e in runs[0].events].count("touchdown") >= 2
    np.testing.assert_array_equal(runs[0].q, runs[1].q)
    np.testing.assert_array_equal(runs[0].v, runs[1].v)
    np.testing.assert_array_equal(runs[0].grf, runs[1].grf)


def test_error_control_meets_its_tolerance_where_fixed_steps_do_not():
    """The leg without armature swinging into its end stops (hanging): the error-controlled run
    at 1 ms control steps matches a fine fixed-step reference far better than fixed 1 ms RK4
    (whose error is 1.4e-4 rad here)."""
    rf = variant(armature=False)

    def swing(**kw):
        sim = Simulator(rf.robot, SimOptions(clamped=True, **kw))
        sim.reset(np.array([1.5, 0.0, -1.0]))
        for _ in range(300):
            sim.step(np.array([60.0, 30.0]))
        return sim

    ref = swing(error_control=False, substeps=100)
    ctl, fixed = swing(), swing(error_control=False)
    assert ref.q[1] > rf.robot.joint_limits.hip_rad[1]  # in the stop
    assert ctl.rejected_steps > 0  # the stops' impacts needed shorter steps
    err_ctl = np.abs(ctl.q - ref.q).max()
    err_fixed = np.abs(fixed.q - ref.q).max()
    assert err_ctl < 1e-5
    assert err_fixed > 20 * err_ctl


def test_stiff_damping_takes_rosenbrock_steps_and_the_overdamped_speed():
    """1 g segments with 1000 N m s/rad: explicit RK4 would need ~10^4 steps a millisecond.
    ROS2 takes a few, and the joint creeps at torque / damping."""
    rf = variant(armature=False, tiny=True, damping=1000.0)
    sim = Simulator(rf.robot, SimOptions(clamped=True, actuator_limits="none"))
    sim.reset(np.array([1.5, 0.0, -0.5]))
    for _ in range(100):
        sim.step(np.array([50.0, 0.0]))
    assert sim.stiff_steps > 0
    assert sim.integrations < 20 * 100
    assert sim.v[1] == pytest.approx(50.0 / 1000.0, rel=0.02)  # gravity: 0.2 % of the torque
    with pytest.raises(SimulationError, match="non-finite"):
        fixed = Simulator(rf.robot, SimOptions(clamped=True, actuator_limits="none",
                                               error_control=False))
        fixed.reset(np.array([1.5, 0.0, -0.5]))
        for _ in range(100):
            fixed.step(np.array([50.0, 0.0]))


def test_clutch_law_uses_the_rotor_that_is_in_the_dynamics():
    """Without the armature effect no rotor is in the dynamics, so the clutch passes at most
    its slip torque. (It used the actuator's 0.43 kg m^2 with the last step's acceleration: an
    explicit feedback of gain 0.43 / 0.04 that let 10^5 N m through in flight.)"""
    rf = variant(armature=False)
    sim = Simulator(rf.robot, SimOptions(error_control=False))
    sim.reset(sim.model.neutral(0.6, height_m=1.2))
    worst = 0.0
    for i in range(400):
        sim.step(np.array([265.0 if (i // 60) % 2 else -265.0, 400.0 if (i // 45) % 2 else -400.0]))
        worst = max(worst, float(np.abs(sim.tau_applied).max()))
    assert worst == pytest.approx(270.0)  # the knee's 400 N m is cut at the slip torque
    assert np.isfinite(sim.q).all()
