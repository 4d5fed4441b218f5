"""The simulator's compiled step (C++, ``hopper_rt.core._simcore``) against the Python path.

The Python simulator is the reference. The compiled core takes a control step only when it can
take all of it: the switches of a hop on the rigid ground (touchdown, take-off, a slip out of
the cone, a slide's end, and mode chatter: the rest of a step in one mode) it locates and
switches itself, the others it gives back. So both must give the same states, contact forces
and events, to 1e-9 (a chatter step: see :func:`lockstep`), over every contact mode (flight,
stick, slide, trampoline, clamped, compliant), every event (touchdown, take-off, lift-off
slide, foot slip, clutch slip, bounce) and every force effect it has (joint and rail Coulomb
friction, stiction, joint springs), on our plant and the thesis's.
"""

import dataclasses
import os

import numpy as np
import pytest

from hopper_rt.core.sim import MODES, SimOptions, Simulator
from hopper_rt.studies.scenario import run_jumping


def _built():
    try:
        from hopper_rt.core import _simcore  # noqa: F401
    except ImportError:
        return False
    return True


def _switched_off():
    """The run asks for the Python simulator (the reference path's own run of the suite)."""
    from hopper_rt.core import compiled

    return compiled.pure_requested() or compiled.flag_set(compiled.SIM_PYTHON_ENV)


pytestmark = [
    pytest.mark.skipif(not _built() and os.environ.get("CI") != "true",
                       reason="the C++ step is not built here (no C++ compiler at install time)"),
    pytest.mark.skipif(_switched_off(), reason="the compiled step is switched off "
                       "(HOPPER_RT_PURE_PYTHON or HOPPER_RT_SIM_PYTHON): nothing to compare"),
]


def pair(robot, **kw):
    """A Python-path simulator and a compiled one, same settings."""
    py = Simulator(robot, SimOptions(**kw))
    py._core, py.core = None, "Python (test)"
    cc = Simulator(robot, SimOptions(**kw))
    assert cc.core == "compiled (C++)", cc.core
    return py, cc


def lockstep(py, cc, q0, torques, v0=None):
    """Step both with the same torques; compare after every step, then give the compiled one
    the reference's continuous state (so the comparison is per step, not chaotic growth).

    States to 1e-9 (absolute), contact forces to 1e-9 relative. A step that ran out of mode
    switches (mode chatter: take-off, re-touch, slide and stick within 0.1 ms, each located to
    1 ns) carries the rounding of one located switch through the next ones: its states agree
    to 1e-9 relative (seen: 4.8e-9 rad/s at 16.8 rad/s), its contact force, a constraint force
    that moves ~300 N per rad/s there, to 1e-6 relative (seen: 1.4e-6 N at 1.6 N).
    """
    py.reset(q0, v0)
    cc.reset(q0, v0)
    modes: dict[str, int] = {}
    for k, tau in enumerate(torques):
        n_events, n_cc = len(py.events), len(cc.events)
        mp, mc = py.step(tau), cc.step(tau)
        assert py.mode == cc.mode, (k, py.mode, cc.mode)
        modes[py.mode] = modes.get(py.mode, 0) + 1
        ev_py, ev_cc = py.events[n_events:], cc.events[n_cc:]
        chatter = any(e.kind == "mode_chatter" for e in ev_py)
        modes["chatter steps"] = modes.get("chatter steps", 0) + chatter
        # the same events; their times to 1 ns (in a chatter step to 1 us: a re-touch after a
        # grazing take-off is located where the foot moves at ~1e-5 m/s)
        assert [(e.kind, e.detail) for e in ev_cc] == [(e.kind, e.detail) for e in ev_py], k
        np.testing.assert_allclose([e.t_s for e in ev_cc], [e.t_s for e in ev_py], rtol=0,
                                   atol=1e-6 if chatter else 1e-9, err_msg=f"step {k}")
        for a, b in ((py.q, cc.q), (py.v, cc.v), (mp.q, mc.q), (mp.dq, mc.dq)):
            np.testing.assert_allclose(b, a, rtol=1e-9 if chatter else 0.0, atol=1e-9,
                                       err_msg=f"step {k}")
        np.testing.assert_allclose(cc.grf, py.grf, rtol=1e-6 if chatter else 1e-9, atol=1e-6,
                                   err_msg=f"step {k}")
        np.testing.assert_allclose(cc.tau_applied, py.tau_applied, atol=1e-9)
        assert mp.contact == mc.contact
        cc.q, cc.v, cc.a = py.q.copy(), py.v.copy(), py.a.copy()
        cc._h_next, cc._anchor_x, cc._slid_m = py._h_next, py._anchor_x, py._slid_m
    return modes


def jumping_torques(rf, seconds, **kw):
    """The torques the closed loop commanded (supervisor output), to replay on both paths."""
    res = run_jumping(rf.robot, rf.controller, duration_s=seconds, target=1.5,
                      limits=rf.safety.ground, options=SimOptions(**kw))
    return res.tau_out, res


def test_a_core_with_other_switch_kinds_is_not_used(ghent, monkeypatch):
    """The Python path replays the core's switches by their numbers: a core whose numbering
    differs (a build of another source) is refused, and the simulator says why."""
    from hopper_rt.core import _simcore
    from hopper_rt.core.sim import CORE_SWITCHES

    assert tuple(_simcore.SWITCHES) == CORE_SWITCHES
    monkeypatch.setattr(_simcore, "SWITCHES", CORE_SWITCHES[1:] + CORE_SWITCHES[:1])
    sim = Simulator(ghent.robot)
    assert sim.core.startswith("Python (the C++ step records other switches"), sim.core


@pytest.mark.parametrize("plant", ["ours", "thesis"])
def test_accelerations_agree_in_every_mode(ghent, plant):
    """_accel of both paths at random states, in every mode, with every force effect."""
    robot = ghent.robot.with_effects({
        **ghent.robot.effects.to_table(),
        "joint_coulomb": {"hip": 3.0, "knee": 7.0, "variant": "stiction"},
        "rail_coulomb": {"f": 4.0}, "joint_spring": {"hip": 20.0, "knee": 30.0,
                                                      "rest_hip": 0.3, "rest_knee": -0.6}})
    rng = np.random.default_rng(5)
    for ground in ("rigid", "compliant"):
        py, cc = pair(robot, plant=plant, ground=ground)
        for mode in MODES:
            for _ in range(25):
                q = np.array([rng.uniform(0.3, 1.0), rng.uniform(-0.7, 1.7),
                              rng.uniform(-3.1, 0.7)])
                if mode == "compliant":
                    q[0] = py.model.hip_height_from_foot(q) - rng.uniform(0.0, 3e-3)
                v = rng.normal(0, 3, 3)
                tau = rng.uniform(-400, 400, 2)
                py._slide_sign = float(rng.choice([-1.0, 1.0]))
                py._anchor_x = float(py.model.foot_position_world(q)[0] + rng.normal(0, 1e-3))
                a, lam = py._accel(q, v, tau, mode)
                ac, l0, l1 = cc._core.accel_at(q, v, MODES.index(mode), tau, np.zeros(2),
                                               py._slide_sign, py._anchor_x)
                scale = max(1.0, float(np.abs(a).max()))
                np.testing.assert_allclose(ac, a, rtol=0, atol=1e-9 * scale, err_msg=mode)
                np.testing.assert_allclose([l0, l1], lam, rtol=0,
                                           atol=1e-9 * max(1.0, float(np.abs(lam).max())))


def test_jumping_on_rigid_ground_agrees_step_by_step(ghent):
    """Flight, touchdown, stick, lift-off slides and take-offs, on our plant."""
    torques, _ = jumping_torques(ghent, 3.0)
    py, cc = pair(ghent.robot)
    modes = lockstep(py, cc, py.model.neutral(ghent.controller.touchdown.start_angle_rad),
                     torques)
    assert modes.get("flight", 0) > 100 and modes.get("stick", 0) > 100
    assert {"touchdown", "takeoff"} <= {e.kind for e in py.events}
    # the compiled core took every step, the one that ran out of mode switches included
    assert modes["chatter steps"] >= 1
    assert cc.core_steps == len(torques)
    # and located and switched most touchdowns and take-offs itself
    switches = sum(e.kind in ("touchdown", "takeoff") for e in py.events)
    assert cc.core_event_steps >= 0.5 * switches > 0, (cc.core_event_steps, switches)


def test_thesis_plant_and_effects_agree_step_by_step(ghent):
    """The thesis's limit solved per stage, Coulomb friction with stiction, rail friction and
    springs, a drop with an impact."""
    robot = ghent.robot.with_effects({
        **ghent.robot.effects.to_table(),
        "joint_coulomb": {"hip": 2.0, "knee": 3.0, "variant": "stiction"},
        "rail_coulomb": {"f": 3.0}, "joint_spring": {"hip": 5.0, "knee": 5.0}})
    torques, _ = jumping_torques(dataclasses.replace(ghent, robot=robot), 2.5, plant="thesis")
    py, cc = pair(robot, plant="thesis")
    lockstep(py, cc, py.model.neutral(ghent.controller.touchdown.start_angle_rad), torques)
    assert any(e.kind == "clutch_slip" for e in py.events)
    assert cc.core_steps > 0.8 * len(torques)


def test_clamped_trampoline_and_compliant_agree_step_by_step(ghent):
    t = np.arange(1500) * 1e-3
    swing = np.column_stack((120 * np.sin(7 * t), -150 * np.sin(5 * t + 1)))
    py, cc = pair(ghent.robot, clamped=True)
    lockstep(py, cc, np.array([1.5, 0.3, -0.6]), swing)
    assert cc.core_steps > 0.9 * len(t)
    # jumping on the trampoline and on the compliant foot (the closed loop's torques replayed)
    for ground in ("trampoline", "compliant"):
        torques, _ = jumping_torques(ghent, 2.0, ground=ground)
        py, cc = pair(ghent.robot, ground=ground)
        q0 = py.model.neutral(ghent.controller.touchdown.start_angle_rad)
        if ground == "trampoline":
            q0[0] += py.h_tramp - py.model.total_mass_kg * 9.81 / py.k_tramp
        lockstep(py, cc, q0, torques)
        assert {"touchdown", "takeoff"} <= {e.kind for e in py.events}, ground
        assert cc.core_steps > 0.8 * len(torques) * cc.substeps, (ground, cc.core_steps)


def test_sliding_and_foot_slip_agree_step_by_step(ghent):
    """A low friction coefficient: the foot slides, sticks and slips."""
    robot = dataclasses.replace(ghent.robot, contact=dataclasses.replace(
        ghent.robot.contact, friction_coefficient=0.15))
    t = np.arange(1200) * 1e-3
    torques = np.column_stack((80 + 60 * np.sin(9 * t), -120 - 60 * np.sin(9 * t)))
    py, cc = pair(robot)
    modes = lockstep(py, cc, py.model.neutral(0.6), torques)
    assert modes.get("slide", 0) > 100
    assert {"foot_slip", "stick", "touchdown", "takeoff"} <= {e.kind for e in py.events}
    assert cc.core_steps > 0.9 * len(torques)
    assert cc.core_event_steps > 0  # touchdowns or take-offs switched by the core
