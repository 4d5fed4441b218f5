"""The fused C++ tick against the Python tick: whole runs both ways, every log row compared.

Each scenario is built twice from scratch, once with the fused tick (``rt.tick == "C++"``, asserted,
so a test cannot pass on the Python path twice) and once with ``HOPPER_RT_TICK_PYTHON=1``; the
logs must agree column by column, and so must the Python parts' state after the run (the fused
tick puts it back). The scenarios reach every phase, both estimators, both trip actions and every
injected fault kind; each asserts it did.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from hopper_rt.bringup import fault_matrix
from hopper_rt.control.controller import Phase
from hopper_rt.core import compiled
from hopper_rt.core.clock import FakeClock
from hopper_rt.core.sim import SimOptions
from hopper_rt.drivers.faults import FAULT_KINDS, FaultInjector, FaultSpec
from hopper_rt.drivers.sim import SimDriver
from hopper_rt.logs.store import LOG_COLUMNS, MemoryLog, read_log
from hopper_rt.runtime.pipeline import build_runtime, open_log
from hopper_rt.runtime.replay import replay_log
from hopper_rt.safety.supervisor import TripCode

EXT, WHY = compiled.tick_core()
pytestmark = pytest.mark.skipif(EXT is None, reason=f"the C++ tick is not built: {WHY}")

TIMING = ("compute_us", "driver_us")
"""Columns measured on the machine's clock (the fake clock makes them 0 on both paths anyway)."""
RTOL = 1e-9


def _both(monkeypatch, scenario):
    """Run ``scenario()`` (returns ``(rt, log, extra)``) on the fused tick and on Python's."""
    monkeypatch.delenv(compiled.TICK_PYTHON_ENV, raising=False)
    fused = scenario()
    assert fused[0].tick == "C++", fused[0].tick
    monkeypatch.setenv(compiled.TICK_PYTHON_ENV, "1")
    python = scenario()
    assert python[0].tick.startswith("Python"), python[0].tick
    monkeypatch.delenv(compiled.TICK_PYTHON_ENV)
    return fused, python


def _assert_same_logs(a: MemoryLog, b: MemoryLog, ways: tuple[str, str] = ("fused", "Python")
                      ) -> None:
    """Every row of two runs' logs, column by column (``ways`` names them in the message)."""
    assert a.n == b.n > 0
    for i, name in enumerate(a.columns):
        if name in TIMING:
            continue
        x, y = a.data[:a.n, i], b.data[:b.n, i]
        bad = ~np.isclose(x, y, rtol=RTOL, atol=RTOL, equal_nan=True)
        if bad.any():
            k = int(np.argmax(bad))
            raise AssertionError(f"column {name} differs first at row {k}: {ways[0]} {x[k]!r}, "
                                 f"{ways[1]} {y[k]!r} ({int(bad.sum())} rows differ)")


def _state(rt) -> dict:
    """The Python parts' state after a run (what the fused tick must have put back)."""
    ctl, est, sup = rt.controller, rt.estimator, rt.supervisor
    s = dataclasses.asdict(ctl.state)
    s["tau_nm"] = list(ctl.state.tau_nm)
    out = {"controller": s, "estimate": dataclasses.asdict(est.estimate),
           "faults": [f.as_dict() for f in sup.faults],
           "clamps": [dataclasses.astuple(c) for c in sup.clamps],
           "clamp_counts": dict(sup.clamp_counts), "latched": sup.latched,
           "latch_tick": sup.latch_tick, "tick": sup.tick, "ring": sup.ring_snapshot(),
           "dumps": list(sup.dumps), "out": list(sup.out)}
    if hasattr(est, "kf"):
        out["kf_x"], out["kf_P"] = est.kf.x.copy(), est.kf.P.copy()
    return out


def _assert_same_state(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for key in a:
        x, y = a[key], b[key]
        if key in ("ring", "kf_x", "kf_P", "out"):
            np.testing.assert_allclose(x, y, rtol=RTOL, atol=RTOL, err_msg=key)
        elif key == "dumps":
            assert len(x) == len(y)
            for u, v in zip(x, y, strict=True):
                np.testing.assert_allclose(u, v, rtol=RTOL, atol=RTOL, err_msg=key)
        elif key in ("controller", "estimate"):
            for f in x:
                u, v = x[f], y[f]
                if isinstance(u, float | list):
                    np.testing.assert_allclose(u, v, rtol=RTOL, atol=RTOL, err_msg=f"{key}.{f}")
                else:
                    assert u == v, f"{key}.{f}: {u!r} != {v!r}"
        elif key in ("faults", "clamps"):
            assert len(x) == len(y), key
            for u, v in zip(x, y, strict=True):
                items = zip(u.values(), v.values(), strict=True) if isinstance(u, dict) else (
                    zip(u, v, strict=True))
                for p, q in items:
                    if isinstance(p, float):
                        assert math.isclose(p, q, rel_tol=RTOL, abs_tol=RTOL) or (
                            math.isnan(p) and math.isnan(q)), (key, u, v)
                    else:
                        assert p == q, (key, u, v)
        else:
            assert x == y, f"{key}: {x!r} != {y!r}"


def _jumping(rf, estimator, ticks, faults=(), stage="ground", until_latched=False,
             warmup_ticks=0, realtime=False, target=None, limits=None):
    def scenario():
        clock = FakeClock(0)
        inner = SimDriver(rf.robot, SimOptions(actuator_limits="torque"),
                          start_angle_rad=rf.controller.touchdown.start_angle_rad)
        drv = FaultInjector(inner, list(faults), clock=clock) if faults else inner
        log = MemoryLog(LOG_COLUMNS, ticks)
        drv.open()
        try:
            rt = build_runtime(rf, drv, stage=stage, limits=limits, estimator=estimator,
                               sink=log, clock=clock, realtime=realtime,
                               warmup_ticks=warmup_ticks, target=target)
            rt.start()
            stats = rt.run(ticks=ticks, until=(lambda: rt.supervisor.latched)
                           if until_latched else None)
        finally:
            drv.close()
        return rt, log, stats
    return scenario


@pytest.mark.parametrize("robot", ["ghent", "dfki"])
@pytest.mark.parametrize("estimator", ["kalman", "ballistic"])
def test_jumping_runs_agree_row_by_row(monkeypatch, robot, estimator, request):
    rf = request.getfixturevalue(robot)
    (rt, a, _), (rt_py, b, _) = _both(monkeypatch, _jumping(rf, estimator, 3000))
    _assert_same_logs(a, b)
    _assert_same_state(_state(rt), _state(rt_py))
    phases = set(a.column("phase").astype(int))
    assert {Phase.FLIGHT, Phase.TOUCHDOWN, Phase.LIFTOFF} <= phases, phases
    assert not rt.supervisor.latched


def test_a_second_run_continues_from_the_python_parts(monkeypatch, ghent):
    """Two runs on one Runtime, the state changed in Python between them (a target height)."""
    def scenario():
        clock = FakeClock(0)
        drv = SimDriver(ghent.robot, SimOptions(actuator_limits="torque"),
                        start_angle_rad=ghent.controller.touchdown.start_angle_rad)
        log = MemoryLog(LOG_COLUMNS, 3000)
        drv.open()
        rt = build_runtime(ghent, drv, estimator="kalman", sink=log, clock=clock)
        rt.start()
        rt.run(ticks=1500)
        rt.controller.state.target_m += 0.1
        rt.run(ticks=1500)
        drv.close()
        return rt, log, None
    (rt, a, _), (rt_py, b, _) = _both(monkeypatch, scenario)
    _assert_same_logs(a, b)
    _assert_same_state(_state(rt), _state(rt_py))
    assert a.column("target")[-1] == pytest.approx(a.column("target")[0] + 0.1)


@pytest.mark.parametrize("kind", FAULT_KINDS)
def test_every_injected_fault_trips_the_same_way(monkeypatch, ghent, kind):
    spec = FaultSpec(kind, 800, 10000 if kind in ("stream_stop", "frozen_encoder") else 5,
                     0 if kind != "inf" else 1,
                     {"drop": 3, "encoder_jump": 0.5, "slow_tick": 3e-3}.get(kind, 0.0))
    (rt, a, _), (rt_py, b, _) = _both(
        monkeypatch, _jumping(ghent, "kalman", 1500, faults=[spec], realtime=True))
    _assert_same_logs(a, b)
    _assert_same_state(_state(rt), _state(rt_py))
    if kind == "delay":  # five repeats of a frame: stale
        assert rt.supervisor.latched
    if rt.supervisor.latched:
        assert a.column("safety_latched")[-1] == 1.0
        assert int(a.column("trip_code")[-1]) == int(rt.supervisor.first_fault.code)


@pytest.mark.parametrize("action", ["zero", "damp"])
def test_both_trip_actions_after_an_encoder_jump(monkeypatch, ghent, action):
    limits = dataclasses.replace(ghent.safety.stage("ground"), trip_action=action)
    spec = FaultSpec("encoder_jump", 1200, 1, 1, 0.5)
    (rt, a, _), (rt_py, b, _) = _both(
        monkeypatch, _jumping(ghent, "kalman", 2000, faults=[spec], limits=limits))
    _assert_same_logs(a, b)
    _assert_same_state(_state(rt), _state(rt_py))
    assert rt.supervisor.first_fault.code == TripCode.ENCODER_JUMP
    phases = a.column("phase")
    assert phases[-1] == Phase.SAFE
    if action == "damp":  # the hip still trusted: damped, not zero, right after the trip
        k = rt.supervisor.latch_tick
        assert np.any(a.column("tau_out_hip")[k + 1:k + 50] != 0.0)


def test_a_study_stops_on_the_tick_the_latch_trips(monkeypatch, ghent):
    """``until`` reads the Python supervisor during the run: the trip is put back at once."""
    spec = FaultSpec("nan", 900, 1, 0, 0.0)
    (rt, a, s), (rt_py, b, s_py) = _both(
        monkeypatch, _jumping(ghent, "kalman", 3000, faults=[spec], until_latched=True))
    assert s.ticks == s_py.ticks == 901
    _assert_same_logs(a, b)
    _assert_same_state(_state(rt), _state(rt_py))


def test_warm_up_overruns_and_a_stall(monkeypatch, ghent):
    spec = FaultSpec("slow_tick", 600, 1, 0, 0.2)  # one 200 ms stall after the warm-up
    (rt, a, _), (rt_py, b, _) = _both(
        monkeypatch, _jumping(ghent, "kalman", 1000, faults=[spec], realtime=True,
                              warmup_ticks=20))
    _assert_same_logs(a, b)
    _assert_same_state(_state(rt), _state(rt_py))
    assert np.all(a.column("tau_out_hip")[:20] == 0.0)  # the warm-up holds
    assert rt.supervisor.first_fault.code == TripCode.OVERRUN


def test_the_ground_stage_fault_matrix_gives_the_same_verdicts(monkeypatch, ghent):
    """The ground stage's squat moves the standing set-point through the run's target."""
    for case in fault_matrix.CASES:
        monkeypatch.delenv(compiled.TICK_PYTHON_ENV, raising=False)
        fused = fault_matrix.run_case(ghent, case, stage="ground")
        monkeypatch.setenv(compiled.TICK_PYTHON_ENV, "1")
        python = fault_matrix.run_case(ghent, case, stage="ground")
        monkeypatch.delenv(compiled.TICK_PYTHON_ENV)
        assert fused == python, case.name
        assert fused["passed"], fused


def test_a_replay_agrees(monkeypatch, ghent, tmp_path):
    clock = FakeClock(0)
    drv = SimDriver(ghent.robot, SimOptions(actuator_limits="torque"),
                    start_angle_rad=ghent.controller.touchdown.start_angle_rad)
    src = tmp_path / "run"
    log = open_log(src, {"driver": "sim"}, csv=False)
    with drv:
        rt = build_runtime(ghent, drv, estimator="kalman", sink=log, clock=clock)
        rt.start()
        rt.run(ticks=2500)
    log.close()
    results = {}
    for path in ("fused", "python"):
        if path == "python":
            monkeypatch.setenv(compiled.TICK_PYTHON_ENV, "1")
        results[path] = replay_log(src, ghent, out=tmp_path / path, plot=False)
    monkeypatch.delenv(compiled.TICK_PYTHON_ENV)
    a, b = read_log(tmp_path / "fused"), read_log(tmp_path / "python")
    assert sorted(a.columns) == sorted(b.columns)
    for name in a.columns:
        if name not in TIMING:
            np.testing.assert_allclose(a.columns[name], b.columns[name], rtol=RTOL, atol=RTOL,
                                       err_msg=name)
    for name in ("t", "q", "dq", "tau"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert {"tau_out_hip", "phase", "y_est"} <= set(a.columns)
    assert results["fused"]["max_command_difference"] == pytest.approx(
        results["python"]["max_command_difference"], abs=RTOL)


def _record(rf, folder, ticks, faults=(), estimator="kalman"):
    """A run of the simulated rig's pipeline, logged (the replays' input)."""
    clock = FakeClock(0)
    inner = SimDriver(rf.robot, SimOptions(actuator_limits="torque"),
                      start_angle_rad=rf.controller.touchdown.start_angle_rad)
    drv = FaultInjector(inner, list(faults), clock=clock) if faults else inner
    log = open_log(folder, {"driver": "sim", "warmup_ticks": 25}, csv=False)
    with drv:
        rt = build_runtime(rf, drv, estimator=estimator, sink=log, clock=clock)
        rt.start()
        rt.run(ticks=ticks)
    log.close()


@pytest.mark.parametrize("fault", [None, "nan", "sequence_replay", "drop"])
def test_a_replay_in_blocks_is_the_replay_tick_by_tick(monkeypatch, ghent, tmp_path, fault):
    """Blocks of ticks in one C++ call (``TickCore.replay``) against the fused tick one tick at
    a time (a stop condition keeps the loop tick by tick) and the Python tick: the same log
    rows, state and driver bookkeeping; with the log's target, a warm-up and a trip."""
    from hopper_rt.drivers.replay import ReplayDriver
    from hopper_rt.runtime.replay import LoggedTarget

    faults = [] if fault is None else [FaultSpec(fault, 1700, 1, 0, 3.0)]
    _record(ghent, tmp_path / "in", 2600, faults)
    src = read_log(tmp_path / "in")
    outs, rts = {}, {}
    for way in ("blocks", "ticks", "python"):
        monkeypatch.setenv(compiled.TICK_PYTHON_ENV, "1" if way == "python" else "")
        drv = ReplayDriver(log=src)
        log = MemoryLog(LOG_COLUMNS, 2600)
        with drv:
            rt = build_runtime(ghent, drv, estimator="kalman", sink=log, clock=FakeClock(0),
                               warmup_ticks=25,
                               target=LoggedTarget(src.t.tolist(),
                                                   (src.columns["target"] + 0.05).tolist()))
            rt.start()
            stats = rt.run(ticks=2600, until=(lambda: False) if way == "ticks" else None,
                           progress=lambda f: None)
        assert (rt.tick == "C++") == (way != "python"), (way, rt.tick)
        outs[way], rts[way] = (log, stats, drv), rt
    monkeypatch.delenv(compiled.TICK_PYTHON_ENV)
    for way in ("ticks", "python"):
        _assert_same_logs(outs["blocks"][0], outs[way][0])
        _assert_same_state(_state(rts["blocks"]), _state(rts[way]))
        a, b = outs["blocks"][2], outs[way][2]
        np.testing.assert_allclose(a.commands, b.commands, rtol=RTOL, atol=RTOL)
        assert (a.i, a._last_seq, a.repeats, a.missed_frames, a.out_of_order, a.last_gap,
                a.went_back) == (b.i, b._last_seq, b.repeats, b.missed_frames, b.out_of_order,
                                 b.last_gap, b.went_back)
        ma, mb = a.measurement, b.measurement
        for f in ("t_s", "seq", "contact", "estop", "q_rail_m", "fault"):
            u, v = getattr(ma, f), getattr(mb, f)
            assert u == v or (isinstance(u, float) and math.isnan(u) and math.isnan(v)), f
        for f in ("q", "dq", "tau_nm"):
            np.testing.assert_array_equal(getattr(ma, f), getattr(mb, f))
    log = outs["blocks"][0]
    assert np.all(log.column("tau_out_hip")[:25] == 0.0)  # the warm-up
    np.testing.assert_allclose(log.column("target")[100:],
                               src.columns["target"][100:2600] + 0.05)
    if fault == "nan":
        assert rts["blocks"].supervisor.first_fault.code == TripCode.NON_FINITE
    elif fault is not None:
        assert rts["blocks"].supervisor.first_fault.code == TripCode.STALE_DATA
    else:
        assert not rts["blocks"].supervisor.latched


def test_a_replay_in_blocks_waits_for_the_log_writer(ghent, tmp_path):
    """A ring smaller than the replay: the blocks wait for the writer process, no row lost."""
    from hopper_rt.drivers.replay import ReplayDriver
    from hopper_rt.logs.store import LogWriter

    _record(ghent, tmp_path / "in", 3000)
    drv = ReplayDriver(tmp_path / "in")
    w = LogWriter(tmp_path / "out", LOG_COLUMNS, {}, background=True, ring_rows=1200)
    with drv:
        rt = build_runtime(ghent, drv, estimator="kalman", sink=w, clock=FakeClock(0))
        rt.start()
        rt.run(ticks=3000)
    w.close(csv=False)
    assert rt.tick == "C++" and not w.failed
    out = read_log(tmp_path / "out")
    assert len(out) == 3000
    np.testing.assert_array_equal(out.columns["seq"], np.arange(3000) + out.columns["seq"][0])


def test_other_parts_run_the_python_tick(ghent):
    from hopper_rt.control.joint_pd import JointPD
    from hopper_rt.core.model import HopperModel

    drv = SimDriver(ghent.robot, SimOptions(actuator_limits="torque"))
    drv.open()
    try:
        pd = JointPD(HopperModel(ghent.robot), ghent.controller, kp=50.0, kd=2.0,
                     setpoint=lambda t: (0.5, -1.0))
        rt = build_runtime(ghent, drv, controller=pd, clock=FakeClock(0))
        assert rt.tick == "Python (the controller is a JointPD)"
        rt = build_runtime(ghent, drv, estimator="kalman", clock=FakeClock(0))
        assert rt.tick == "C++"
        rt.supervisor.trip = lambda *a, **k: None
        rt2 = build_runtime(ghent, drv, estimator="kalman", supervisor=rt.supervisor,
                            clock=FakeClock(0))
        assert rt2.tick == "Python (the supervisor's trip is replaced)"
        # replaced after the runtime was built: the run asks again
        rt3 = build_runtime(ghent, drv, estimator="kalman", clock=FakeClock(0))
        rt3.start()
        assert rt3.run(ticks=3).tick == "C++"
        rt3.supervisor.trip = lambda *a, **k: None
        assert rt3.run(ticks=3).tick == "Python (the supervisor's trip is replaced)"
    finally:
        drv.close()


def test_which_tick_runs_is_reported(monkeypatch):
    assert compiled.describe(compiled.status(import_all=False)).endswith("; tick: C++")
    monkeypatch.setenv(compiled.TICK_PYTHON_ENV, "1")
    info = compiled.status(import_all=False)
    assert info["tick"] == {"compiled": False,
                            "reason": f"{compiled.TICK_PYTHON_ENV} is set"}
    assert compiled.describe(info).endswith(
        f"; tick: Python ({compiled.TICK_PYTHON_ENV} is set)")


@pytest.mark.parametrize("t_log", [[0.0, 0.001, 0.002, 0.002, 0.004, 0.007],
                                   [0.0, 0.002, 0.001, 0.003, 0.005, 0.004]])
def test_the_logged_target_ahead_is_the_target_call_by_call(t_log):
    """``LoggedTarget.values`` (a replay in blocks) against its calls one by one, times going
    back and forth, on a sorted log (with a repeated time) and an unsorted one."""
    from hopper_rt.runtime.replay import LoggedTarget

    targets = [1.0, 1.1, 1.2, 1.3, 1.4, 1.5]
    ts = [-0.001, 0.0, 0.0015, 0.002, 0.0005, 0.0041, 0.01, 0.003, 0.003, 0.0069]
    one, ahead = LoggedTarget(t_log, targets), LoggedTarget(t_log, targets)
    calls = [one(t) for t in ts[:5]]
    got = list(ahead.values(ts[:5]))
    assert ahead.cursor == one.cursor
    calls += [one(t) for t in ts[5:]]
    got += list(ahead.values(ts[5:]))
    assert got == calls and len(set(calls)) > 3
