"""The simulated rig in blocks of ticks (``TickCore.simulate``) against the same run tick by tick.

A run as fast as possible on the simulated rig goes in blocks: one C++ call runs the fused tick
and the simulator's compiled step for many ticks (``Runtime._blocks``). Each scenario here runs
twice from scratch in one process: once in blocks (``stats.blocks == "sim"``, asserted, so a test
cannot pass tick by tick twice) and once tick by tick, its stop condition wrapped so that the
runtime cannot know it is safe for blocks. Every log row, the Python parts' state, the
simulator's state and events and the driver's bookkeeping must agree. The scenarios reach the
periods the compiled step hands to the Python path (the trampoline's stance, a knee contact, a
non-finite disturbance that makes the write fail), a trip, a warm-up and a stop condition.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_tick_fused import _assert_same_logs

from hopper_rt.control.controller import Phase
from hopper_rt.core import compiled
from hopper_rt.core.clock import FakeClock
from hopper_rt.core.sim import SimOptions, Simulator
from hopper_rt.drivers.sim import PlantChannels, SimDriver
from hopper_rt.logs.store import LOG_COLUMNS, MemoryLog
from hopper_rt.runtime.pipeline import build_runtime
from hopper_rt.safety.supervisor import TripCode
from hopper_rt.studies.scenario import _Constant, run_jumping

EXT, WHY = compiled.tick_core()
pytestmark = pytest.mark.skipif(EXT is None, reason=f"the C++ tick is not built: {WHY}")

RTOL = 1e-9


class KneeOrTrip:
    """A study's stop condition (as ``run_jumping``'s): the knee on the ground, or a trip."""

    after_python_steps = True

    def __init__(self, sim: Simulator) -> None:
        self.sim = sim
        self.rt = None
        self.calls = 0

    def __call__(self) -> bool:
        self.calls += 1
        knee = any(ev.kind == "knee_contact" for ev in self.sim.events[-3:])
        return knee or self.rt.supervisor.latched


def _run(rf, blocks, ticks, *, options=None, start_height_m=None, stop=True, channels=True,
         warmup_ticks=0, limits=None, disturb=None, progress=None, target=None, parts=None):
    """One run on the simulated rig; ``blocks`` False: its stop condition keeps it tick by tick."""
    opts = options or SimOptions(actuator_limits="torque")
    sim = Simulator(rf.robot, opts)
    ctl = rf.controller
    if start_height_m is None:
        q0 = sim.model.neutral(ctl.touchdown.start_angle_rad)
        if sim.ground == "trampoline":
            q0[0] += sim.h_tramp - sim.model.total_mass_kg * rf.robot.gravity_m_s2 / sim.k_tramp
        phase = Phase.LIFTOFF
    else:
        q0 = sim.model.neutral(ctl.flight.angle_rad, height_m=start_height_m)
        phase = Phase.FLIGHT
    drv = SimDriver(plant=sim, start_q=q0)
    ex = PlantChannels(sim) if channels else None
    log = MemoryLog(LOG_COLUMNS + (ex.columns if ex else []), ticks)
    until = KneeOrTrip(sim) if stop else None
    wrapped = until if blocks else (lambda: until is not None and until())
    with drv:
        if disturb is not None:
            sim.external_torque[:] = disturb
        rt = build_runtime(rf, drv, limits=limits, sink=log, clock=FakeClock(0),
                           estimator="kalman", extras=ex, truth=ex.truth if ex else None,
                           warmup_ticks=warmup_ticks, target=target or _Constant(1.4))
        if until is not None:
            until.rt = rt
        if parts is not None:  # what the caller keeps if the run raises
            parts.update(rt=rt, log=log, sim=sim, drv=drv)
        rt.start(phase, height_m=float(sim.q[0]))
        stats = rt.run(ticks=ticks, until=wrapped, progress=progress)
    return rt, log, stats, sim, drv, until


def _assert_same(a, b):
    """Two runs of :func:`_run`: the same rows, parts, plant and driver."""
    rt_a, log_a, st_a, sim_a, drv_a, _ = a
    rt_b, log_b, st_b, sim_b, drv_b, _ = b
    assert st_a.blocks == "sim" and st_b.blocks == "", (st_a.blocks, st_b.blocks)
    assert (st_a.ticks, st_a.slots, st_a.error) == (st_b.ticks, st_b.slots, st_b.error)
    assert log_a.n == st_a.ticks
    _assert_same_logs(log_a, log_b, ("blocks", "ticks"))
    sa, sb = rt_a.supervisor, rt_b.supervisor
    assert (sa.latched, sa.tick, [f.as_dict() for f in sa.faults]) == (
        sb.latched, sb.tick, [f.as_dict() for f in sb.faults])
    assert rt_a.controller.state.phase == rt_b.controller.state.phase
    np.testing.assert_allclose(rt_a.estimator.kf.x, rt_b.estimator.kf.x, rtol=RTOL, atol=RTOL)
    # the plant
    for f in ("q", "v", "a", "grf", "tau_applied", "tau_reported", "_tau_drive",
              "contact_point", "external_torque"):
        np.testing.assert_allclose(getattr(sim_a, f), getattr(sim_b, f), rtol=RTOL, atol=RTOL,
                                   err_msg=f)
    for f in ("t", "_h_next", "_slide_sign", "_slid_m"):
        assert math.isclose(getattr(sim_a, f), getattr(sim_b, f), rel_tol=RTOL, abs_tol=RTOL), f
    for f in ("seq", "mode", "_loaded", "_clutch_slipping", "_clutch_slipping_now",
              "_stiff_periods", "integrations", "rejected_steps", "core_steps",
              "core_event_steps"):
        assert getattr(sim_a, f) == getattr(sim_b, f), f
    assert [(e.kind, e.detail) for e in sim_a.events] == [(e.kind, e.detail) for e in sim_b.events]
    np.testing.assert_allclose([e.t_s for e in sim_a.events], [e.t_s for e in sim_b.events],
                               rtol=RTOL, atol=RTOL)
    fa, fb = sim_a.foot_events, sim_b.foot_events
    for f in ("last_takeoff_s", "clearance_m", "_last_knee_s"):
        assert getattr(fa, f) == pytest.approx(getattr(fb, f), rel=RTOL, abs=RTOL), f
    np.testing.assert_allclose(list(fa._bounces), list(fb._bounces), rtol=RTOL, atol=RTOL)
    # the driver's read and its bookkeeping
    for f in ("_last_seq", "repeats", "missed_frames", "out_of_order", "last_gap", "went_back"):
        assert getattr(drv_a, f) == getattr(drv_b, f), f
    assert drv_a.truth() == pytest.approx(drv_b.truth(), rel=RTOL, abs=RTOL)
    ma, mb = drv_a.measurement, drv_b.measurement
    for f in ("t_s", "seq", "contact", "estop", "fault"):
        assert getattr(ma, f) == getattr(mb, f), f
    assert math.isnan(ma.q_rail_m) and math.isnan(mb.q_rail_m)
    for f in ("q", "dq", "tau_nm"):
        np.testing.assert_allclose(getattr(ma, f), getattr(mb, f), rtol=RTOL, atol=RTOL)


def _both(rf, ticks, **kw):
    a = _run(rf, True, ticks, **kw)
    b = _run(rf, False, ticks, **kw)
    _assert_same(a, b)
    return a


def test_jumping_in_blocks_is_jumping_tick_by_tick(ghent):
    """Three seconds of hops from standing: touchdowns, take-offs, slides, all compiled."""
    seen = []
    rt, log, stats, sim, _, until = _both(ghent, 3000, progress=seen.append)
    assert stats.ticks == 3000 and not rt.supervisor.latched
    kinds = {e.kind for e in sim.events}
    assert {"takeoff", "touchdown"} <= kinds, kinds
    # no period on the Python path (the run's end writes zero torque, and so does the close)
    assert sim.core_steps == sim.seq == 3002
    assert until.calls < 200  # asked after each block only: no period ran in Python
    assert len(seen) == 200 and seen[:100] == seen[100:] and seen[99] == 1.0  # both runs


def test_a_drop_without_the_studys_channels(ghent):
    """From 1.2 m in flight, the driver's own truth, no extras and no stop condition."""
    rt, log, stats, sim, _, _ = _both(ghent, 1500, start_height_m=1.2, stop=False,
                                      channels=False)
    assert log.columns == LOG_COLUMNS and "touchdown" in {e.kind for e in sim.events}


def test_the_trampolines_stance_runs_on_the_python_path(ghent):
    """The compiled step gives the trampoline's contact back: those periods run in Python,
    inside the block, and the stop condition is asked after each of them."""
    rt, log, stats, sim, _, until = _both(ghent, 1500, options=SimOptions(
        actuator_limits="torque", ground="trampoline"))
    assert 0 < sim.core_steps < sim.seq, (sim.core_steps, sim.seq)
    assert until.calls >= sim.seq - sim.core_steps


def test_a_collapse_stops_at_the_knee_contact(ghent):
    """A payload the leg cannot carry: the knee reaches the ground (a Python period) and the
    stop condition ends the run on that tick, in blocks as tick by tick."""
    rt, log, stats, sim, _, _ = _both(ghent, 3000, options=SimOptions(
        actuator_limits="torque", extra_payload_kg=60.0))
    assert stats.ticks < 3000
    assert "knee_contact" in {e.kind for e in sim.events}


@pytest.mark.parametrize("stop", [True, False])
def test_a_non_finite_disturbance_fails_the_write_and_trips(ghent, stop):
    """A NaN on the hip's disturbance: the step cannot integrate, its Python path raises, the
    write fails, the supervisor trips and zero torque follows, as tick by tick; without a stop
    condition the run goes on, every write failing."""
    rt, log, stats, sim, drv, _ = _both(ghent, 200 if stop else 50, disturb=(math.nan, 0.0),
                                        stop=stop)
    first = rt.supervisor.first_fault
    assert first.code == TripCode.DRIVER and first.detail.startswith("write failed: ")
    assert "non-finite state" in first.detail and "non-finite state" in stats.error
    assert stats.ticks == (1 if stop else 50)
    assert np.all(log.column("tau_out_hip") == 0.0) and np.all(log.column("safety_latched") == 1.0)


def test_a_trip_ends_the_block_and_a_warm_up_holds(ghent):
    """A velocity limit the hop exceeds: the trip's tick ends a block, the Python parts see it,
    and the run's stop condition ends the run there; the warm-up's ticks hold zero torque."""
    import dataclasses

    limits = dataclasses.replace(ghent.safety.stage("ground"), velocity_limit_rad_s=6.0)
    rt, log, stats, sim, _, _ = _both(ghent, 3000, limits=limits, warmup_ticks=30)
    assert rt.supervisor.latched and stats.ticks < 3000
    assert np.all(log.column("tau_out_hip")[:30] == 0.0)


class _FailingTarget:
    """A target that raises at ``t_s``: an error inside a block (as a Ctrl-C would be)."""

    pure_of_time = True

    def __init__(self, t_s: float) -> None:
        self.t_s = t_s

    def __call__(self, t: float) -> float:
        if t >= self.t_s:
            raise RuntimeError("the target is gone")
        return 1.4


def test_an_error_inside_a_block_keeps_its_rows_and_the_plant(ghent):
    """The error propagates; the rows before it are in the log and the plant's state and events
    are back in the Simulator, as tick by tick."""
    runs = []
    for blocks in (True, False):
        parts: dict = {}
        with pytest.raises(RuntimeError, match="the target is gone"):
            _run(ghent, blocks, 2000, target=_FailingTarget(0.7504), parts=parts)
        runs.append(parts)
    a, b = runs
    n = a["log"].n
    assert n == b["log"].n == 751  # the ticks at t <= 0.750 s
    np.testing.assert_allclose(a["log"].data[:n], b["log"].data[:n], rtol=RTOL, atol=RTOL)
    for f in ("q", "v"):
        np.testing.assert_allclose(getattr(a["sim"], f), getattr(b["sim"], f), rtol=RTOL)
    assert a["sim"].seq == b["sim"].seq and a["sim"].t == pytest.approx(b["sim"].t, abs=1e-12)
    assert [e.kind for e in a["sim"].events] == [e.kind for e in b["sim"].events]


@pytest.mark.parametrize("case", ["clamped-all", "clamped-torque", "standing-all", "drop-none"])
def test_a_blocks_period_is_simulator_step(ghent, case):
    """The block's own period (the torque path: the clutch law one step late, the speed
    governor, the clutch-slip event; the compiled step; the measurement) against
    ``Simulator.step``, open loop, with commands beyond the clutch's slip torque that a
    supervised run never sends: every state, record and event after each chunk of periods."""
    where, limits = case.split("-")
    opts = SimOptions(actuator_limits=limits, clamped=where == "clamped")
    a, b = Simulator(ghent.robot, opts), Simulator(ghent.robot, opts)
    assert a.block_ready() == ""
    q0 = {"clamped": [1.5, 0.3, -0.6], "standing": None, "drop": None}[where]
    if where == "standing":
        q0 = a.model.neutral(ghent.controller.touchdown.start_angle_rad)
    elif where == "drop":
        q0 = a.model.neutral(0.35, height_m=1.1)
    for sim in (a, b):
        sim.reset(np.array(q0, dtype=float))
    t = np.arange(1200) * 1e-3
    commands = np.column_stack((300.0 * np.sin(7.0 * t), 420.0 * np.sign(np.sin(3.0 * t))))
    python = 0
    for chunk in np.array_split(commands, 6):
        python += a._core.run_periods(a, np.ascontiguousarray(chunk))
        for tau in chunk:
            b.step(tau)
        for f in ("q", "v", "a", "grf", "tau_applied", "tau_reported", "_tau_drive"):
            np.testing.assert_allclose(getattr(a, f), getattr(b, f), rtol=RTOL, atol=RTOL,
                                       err_msg=f)
        assert (a.t, a.seq, a.mode, a._clutch_slipping) == (
            pytest.approx(b.t, abs=1e-12), b.seq, b.mode, b._clutch_slipping)
        np.testing.assert_allclose(a.measurement.dq, b.measurement.dq, rtol=RTOL, atol=RTOL)
        assert a.measurement.contact == b.measurement.contact
    assert [(e.kind, e.detail) for e in a.events] == [(e.kind, e.detail) for e in b.events]
    np.testing.assert_allclose([e.t_s for e in a.events], [e.t_s for e in b.events],
                               rtol=RTOL, atol=RTOL)
    assert (a.integrations, a.rejected_steps, a.core_steps, a.core_event_steps) == (
        b.integrations, b.rejected_steps, b.core_steps, b.core_event_steps)
    assert a.core_steps + python == a.seq == 1200
    if limits != "none":
        assert any(e.kind == "clutch_slip" for e in a.events)  # the law bound in the block
    if limits == "all" and where == "clamped":
        speed = 57 * 2 * math.pi / 60  # the governor held the knee below its speed limit
        assert np.all(np.abs(a.v[1:]) <= speed * 1.001) or a.q[2] > 0.6


def test_why_a_plant_runs_tick_by_tick(ghent):
    """``Simulator.block_ready`` names what the compiled block does not cover."""
    from hopper_rt.core.sensors import SensorNoise

    assert Simulator(ghent.robot, SimOptions()).block_ready() == ""
    noisy = Simulator(ghent.robot, SimOptions(noise=SensorNoise.realistic()))
    assert noisy.block_ready() == "sensor noise or a sensing effect"
    assert "thesis" in Simulator(ghent.robot, SimOptions(plant="thesis")).block_ready()
    patched = Simulator(ghent.robot, SimOptions())
    patched.step = lambda tau: None
    assert patched.block_ready() == "Simulator.step is replaced"
    rt, log, stats, *_ = _run(ghent, True, 100, options=SimOptions(noise=SensorNoise.realistic()))
    assert stats.blocks == "" and log.n == 100


def test_run_jumping_goes_in_blocks(ghent):
    """The studies' run: in blocks, and the same record as tick by tick."""
    a = run_jumping(ghent.robot, ghent.controller, duration_s=1.5, target=1.4,
                    limits=ghent.safety.stage("ground"), options=SimOptions())
    sim_step = Simulator.step
    try:  # a replaced step keeps the run tick by tick
        Simulator.step = lambda self, tau: sim_step(self, tau)  # type: ignore[method-assign]
        b = run_jumping(ghent.robot, ghent.controller, duration_s=1.5, target=1.4,
                        limits=ghent.safety.stage("ground"), options=SimOptions())
    finally:
        Simulator.step = sim_step  # type: ignore[method-assign]
    assert a.loop == "sim" and b.loop == ""
    for f in ("t", "q", "v", "tau_cmd", "tau_applied", "grf", "y_est", "tau_out"):
        np.testing.assert_allclose(getattr(a, f), getattr(b, f), rtol=RTOL, atol=RTOL,
                                   err_msg=f)
    assert [(e.kind, e.detail) for e in a.events] == [(e.kind, e.detail) for e in b.events]
    assert len(a.apex_heights) >= 1
