import dataclasses
import math

import numpy as np
import pytest

from hopper_rt.control.contact import ContactGains
from hopper_rt.control.controller import Controller, Phase
from hopper_rt.control.estimator import BallisticEstimator, HeightEstimate
from hopper_rt.core.metrics import nrmse
from hopper_rt.core.model import HopperModel
from hopper_rt.core.sim import SimOptions
from hopper_rt.studies.scenario import run_jumping


@pytest.fixture
def thesis_ctl(ghent):
    """The thesis's laws (no contact-consistent correction, the switches are the phase)."""
    cfg = dataclasses.replace(ghent.controller, stance_force_mode="thesis",
                              contact=ContactGains(mode="raw"))
    return Controller(HopperModel(ghent.robot), cfg)


def est(y=0.8, dy=0.0, apex=math.nan, flight=False):
    return HeightEstimate(y_m=y, dy_m_s=dy, last_apex_m=apex, flight=flight)


def test_flight_pd_by_hand(thesis_ctl):
    c = thesis_ctl
    c.reset(Phase.FLIGHT)
    c.state.airborne = True
    f = c.config.flight
    q, dq = np.array([0.5, -0.9]), np.array([0.3, -0.2])
    tau = c.update(1.0, q, dq, False, est()).copy()
    # right after take-off the set-point blends; long after, it is the flight angle
    c.state.phase_start_s = -10.0
    tau = c.update(1.0, q, dq, False, est())
    th = f.angle_rad
    assert tau[0] == pytest.approx(f.kp_nm_rad * (th - 0.5) - f.kd_nm_s_rad * 0.3)
    assert tau[1] == pytest.approx(f.kp_nm_rad * (-2 * th + 0.9) - f.kd_nm_s_rad * -0.2)


def test_touchdown_impedance_by_hand(thesis_ctl, ghent):
    c = thesis_ctl
    m_tot = 13.2
    td, foot = c.config.touchdown, c.config.foot
    assert c.k_leg == pytest.approx(td.omega_rad_s ** 2 * m_tot)
    assert c.d_leg == pytest.approx(2 * m_tot * td.omega_rad_s * td.zeta)
    c.reset(Phase.TOUCHDOWN)
    c.state.stance_start_s = 0.0
    q, dq = np.array([0.6, -1.3]), np.array([1.0, -2.0])
    tau = c.update(0.001, q, dq, True, est(dy=-2.0))
    th = td.start_angle_rad
    lu = ll = 0.45
    xf = lu * np.sin(0.6) + ll * np.sin(0.6 - 1.3)
    vxf = lu * np.cos(0.6) * 1.0 + ll * np.cos(-0.7) * (1.0 - 2.0)
    k_f, d_f = foot.omega_rad_s ** 2 * m_tot, 2 * m_tot * foot.omega_rad_s * foot.zeta
    fx = k_f * (foot.offset_m - xf) - d_f * vxf
    exp_h = c.k_leg * (th - 0.6) - c.d_leg * 1.0 + (lu * np.cos(0.6) + ll * np.cos(-0.7)) * fx
    exp_k = c.k_leg * (-2 * th + 1.3) - c.d_leg * -2.0 + ll * np.cos(-0.7) * fx
    assert tau[0] == pytest.approx(exp_h)
    assert tau[1] == pytest.approx(exp_k)


def test_energy_shaping_by_hand(thesis_ctl):
    c = thesis_ctl
    c.reset(Phase.LIFTOFF)
    c.state.stance_start_s = 0.0
    c.state.target_m = 1.4
    c.state.last_apex_m = 1.2
    c.state.e_mult = 0.8
    q, dq = np.array([1.0, -2.0]), np.array([-0.5, 1.0])
    y = 0.9 * np.cos(1.0)
    vy = 0.6
    tau = c.update(0.01, q, dq, True, est(y=y, dy=vy))
    m, g = 13.2, 9.81
    e_cur = 0.8 * (m * g * y + 0.5 * m * vy ** 2)  # step 1
    k_rel = (m * g * 1.4) / (m * g * 1.2)  # step 2
    y_lo = 0.9 * np.cos(c.config.liftoff.liftoff_angle_rad)
    f = k_rel * (m * g * 1.4 - e_cur) / (y_lo - y)  # step 3
    assert c.state.k_rel == pytest.approx(k_rel)
    assert c.state.f_step_n == pytest.approx(f)
    # step 4: tau = -S J^T [0, F] (the foot pushes down on the ground); foot term adds 0 here
    J = c.model.jacobian_foot_world(np.array([0.0, 1.0, -2.0]))
    fx_term = J[0, 1:] * 0.0
    if c.config.foot.omega_rad_s > 0:
        pytest.skip("foot impedance is on in this file")
    np.testing.assert_allclose(tau, -J[1, 1:] * f + fx_term, rtol=1e-9)
    assert tau[1] > 0  # the knee extends


@pytest.mark.parametrize("mode", ["debounced", "raw"])
def test_switching_rules(ghent, mode):
    """The phase follows the estimator's debounced flight flag (default) or the raw switches
    (``contact.mode = "raw"``, the thesis); each run gets the other signal wrong on purpose."""
    cfg = dataclasses.replace(ghent.controller, contact=ContactGains(mode=mode))
    c = Controller(HopperModel(ghent.robot), cfg)

    def update(t, q, dq, closed, **kw):
        # the signal the mode does not use says the opposite
        if mode == "debounced":
            return c.update(t, q, dq, not closed, est(flight=not closed, **kw))
        return c.update(t, q, dq, closed, est(flight=closed, **kw))

    c.reset(Phase.FLIGHT)
    q, dq = np.array([0.35, -0.7]), np.zeros(2)
    update(0.0, q, dq, False)
    update(0.001, q, dq, True, apex=1.3)
    assert c.state.phase == Phase.TOUCHDOWN
    # contact bounce inside the debounce window keeps the stance
    update(0.002, q, dq, False)
    assert c.state.phase == Phase.TOUCHDOWN
    # still moving down fast: stays in touchdown
    update(0.05, np.array([0.8, -1.6]), np.array([2.0, -4.0]), True)
    assert c.state.phase == Phase.TOUCHDOWN
    # compressed and slow: lift-off
    th = c.config.touchdown.start_angle_rad
    update(0.2, np.array([th, -2 * th]), np.array([0.01, -0.02]), True)
    assert c.state.phase == Phase.LIFTOFF
    # foot leaves: flight
    update(0.5, np.array([0.3, -0.6]), np.zeros(2), False)
    assert c.state.phase == Phase.FLIGHT
    # SAFE is left only by reset
    c.force_safe(0.6)
    tau = update(0.601, q, dq, True)
    assert c.state.phase == Phase.SAFE and np.all(tau == 0)
    update(0.7, q, dq, False)
    assert c.state.phase == Phase.SAFE


def test_trampoline_formulas(ghent):
    cfg = dataclasses.replace(ghent.controller, trampoline=dataclasses.replace(
        ghent.controller.trampoline, enabled=True, stiffness_n_m=5000.0, height_m=0.2))
    c = Controller(HopperModel(ghent.robot), cfg)
    m = 13.2
    k_des = cfg.touchdown.omega_rad_s ** 2 * m
    if k_des < 5000:
        assert 1 / k_des == pytest.approx(1 / c.k_leg + 1 / 5000.0)  # springs in series
    c2 = Controller(HopperModel(ghent.robot), dataclasses.replace(
        cfg, touchdown=dataclasses.replace(cfg.touchdown, omega_rad_s=10.0)))
    assert 1 / (100 * m) == pytest.approx(1 / c2.k_leg + 1 / 5000.0)
    # compression solution: 1/2 K x^2 + m g (h + y_hip - x) = m g y_peak
    c2.state.last_apex_m = 1.3
    kin = c2.kinematics(np.array([0.8, -1.6]), np.zeros(2))
    y_cur = c2.current_height_m(kin, est())
    x = 0.2 + kin.height_m - y_cur
    g = 9.81
    assert 0.5 * 5000 * x ** 2 + m * g * y_cur == pytest.approx(m * g * 1.3, rel=1e-9)


def test_controller_has_no_hidden_state_between_instances(ghent):
    a = Controller(HopperModel(ghent.robot), ghent.controller)
    b = Controller(HopperModel(ghent.robot), ghent.controller)
    a.reset(Phase.FLIGHT)
    b.reset(Phase.FLIGHT)
    q, dq = np.array([0.4, -0.8]), np.array([0.1, 0.1])
    for t in (0.0, 0.001, 0.002):
        ta = a.update(t, q, dq, False, est()).copy()
        tb = b.update(t, q, dq, False, est()).copy()
        np.testing.assert_array_equal(ta, tb)


def test_short_closed_loop_jump(ghent):
    res = run_jumping(ghent.robot, ghent.controller, duration_s=4.0,
                      options=SimOptions(actuator_limits="torque"), target=1.3)
    assert len(res.apex_heights) >= 2
    assert not res.slips
    assert not res.failed
    assert abs(res.apex_heights[-1] - 1.3) < 0.15


def test_nrmse_definition():
    assert nrmse(np.array([1.0, 1.0]), np.array([1.0, 1.0])) == 0.0
    assert nrmse(np.array([1.5, 1.5]), np.array([1.4, 1.6])) == pytest.approx(0.1 / 1.5)


def test_ballistic_estimator_in_flight():
    e = BallisticEstimator(9.81)
    from hopper_rt.control.estimator import LegKinematics
    kin = LegKinematics(height_m=0.8, vy_m_s=3.0)
    e.reset(0.8, True)
    e.update(0.0, True, kin)
    out = e.update(0.2, False, kin)
    assert out.y_m == pytest.approx(0.8 + 3.0 * 0.2 - 0.5 * 9.81 * 0.04)
    out = e.update(0.9, True, LegKinematics(height_m=0.85, vy_m_s=-2.0))
    assert out.last_apex_m == pytest.approx(0.8 + 3.0 ** 2 / (2 * 9.81), rel=2e-3)


def test_a_flight_that_never_leaves_the_ground_becomes_a_touchdown(ghent, dfki):
    # Lift-off can end (the energy target is met) while the foot is still down; if the leg
    # then never leaves the ground, the flight PD must not be left carrying the body.
    c = Controller(HopperModel(ghent.robot), ghent.controller)
    c.reset(Phase.FLIGHT, 0.0)
    c.state.airborne = False  # entered from lift-off with the foot still down
    q, dq = np.array([1.0, -2.0]), np.zeros(2)
    phases = []
    for k in range(150):
        c.update(k * 1e-3, q, dq, True, est(apex=1.2))
        phases.append(c.state.phase)
    left = next(k for k, p in enumerate(phases) if p != Phase.FLIGHT)
    assert left == 100  # FLIGHT_GROUNDED_S: a closed switch just after lift-off is no landing
    assert phases[left] == Phase.TOUCHDOWN
    assert c.state.apex_count == 0  # and it was no jump: no apex, no E_mult adaptation
    # the untuned DFKI leg hit exactly this and collapsed after its second hop; tuned and with
    # the fix it keeps hopping near its target
    res = run_jumping(dfki.robot, dfki.controller, duration_s=8.0,
                      options=SimOptions(actuator_limits="torque"))
    assert len(res.apex_heights) >= 10 and not res.slips
    target = dfki.controller.target_height_m
    assert np.all(np.abs(res.apex_heights[-4:] - target) < 0.1 * target)


def test_kinematics_give_the_centre_of_mass_relative_to_the_hip(ghent):
    """The centre-of-mass offset the Kalman filter uses must not depend on what the stance
    computations did before (they place the model's hip at the leg height)."""
    model = HopperModel(ghent.robot)
    ctl = Controller(model, ghent.controller)
    q, dq = np.array([0.5, -1.0]), np.array([0.3, -0.2])
    fresh = ctl.kinematics(q, dq).com_offset_m
    ctl.reset(Phase.LIFTOFF)
    ctl.update(0.0, q, dq, True, est())  # contact-consistent lift-off: the stance model runs
    assert ctl._q3[0] != 0.0
    again = ctl.kinematics(q, dq).com_offset_m
    pin_com = model.com_height_rate(np.array([0.0, *q]), np.array([0.0, *dq]))[0]
    assert again == pytest.approx(fresh, abs=1e-12)
    assert again == pytest.approx(pin_com, abs=1e-12)
    assert -0.5 < again < 0.0  # below the hip axis: the legs hang under it
