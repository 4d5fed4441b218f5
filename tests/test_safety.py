import dataclasses
import math

import numpy as np
import pytest
from hopper_rt.safety import Supervisor, TripCode
from hypothesis import given, settings
from hypothesis import strategies as st

from hopper_rt.bringup.fault_matrix import CASES, run_case, run_matrix
from hopper_rt.core.types import Measurement
from hopper_rt.robots import load_robot

LIM = dataclasses.replace(load_robot("ghent").safety.stage("ground"), torque_limit_nm=100.0,
                          trip_torque_nm=150.0, velocity_limit_rad_s=6.0,
                          rate_limit_nm_s=50000.0, hip_rad=(-0.5, 1.5), knee_rad=(-2.8, 0.3),
                          trip_action="zero")


def meas(q=(0.5, -1.0), dq=(0.0, 0.0), tau=(0.0, 0.0), seq=0, t=0.0, **kw):
    m = Measurement(t_s=t, seq=seq, **kw)
    m.q[:] = q
    m.dq[:] = dq
    m.tau_nm[:] = tau
    return m


def test_clamps_are_counted_and_recorded():
    s = Supervisor(LIM)
    out = s.check(meas(), np.array([40.0, -500.0]))
    assert out[1] == pytest.approx(-50.0)  # rate limit: 50 N m per tick from 0
    for k in range(1, 5):
        out = s.check(meas(seq=k), np.array([40.0, -500.0]))
    assert out[1] == -100.0 and out[0] == 40.0
    assert s.clamp_counts["torque"] >= 3 and s.clamp_counts["rate"] >= 1
    c = next(c for c in s.clamps if c.stage == "torque")
    assert c.joint == "knee" and c.value == -500.0 and c.limit == 100.0


def test_outward_torque_is_removed_at_a_limit_and_braked_near_it():
    s = Supervisor(LIM)
    out = s.check(meas(q=(1.5, -1.0)), np.array([30.0, 0.0]))
    assert out[0] == 0.0  # pushing past the upper hip limit
    out = s.check(meas(q=(1.5, -1.0), seq=1), np.array([-30.0, 0.0]))
    assert out[0] == pytest.approx(-30.0)  # pulling back in is allowed
    s2 = Supervisor(LIM)
    out = s2.check(meas(q=(1.45, -1.0), dq=(3.0, 0.0)), np.array([20.0, 0.0]))
    assert out[0] == 0.0  # fast towards the limit inside the braking distance


@pytest.mark.parametrize("m,code,joint", [
    (dict(tau=(0.0, 200.0)), TripCode.TORQUE, "knee"),
    (dict(q=(2.0, -1.0)), TripCode.POSITION, "hip"),
    (dict(dq=(0.0, 7.0)), TripCode.VELOCITY, "knee"),
    (dict(q=(math.nan, -1.0)), TripCode.NON_FINITE, "hip"),
    (dict(estop=True), TripCode.ESTOP, "-"),
    (dict(fault="drive 2 overcurrent"), TripCode.DRIVER, "-"),
])
def test_trip_sources_latch_to_zero_on_the_same_tick(m, code, joint):
    s = Supervisor(LIM)
    s.check(meas(), np.array([10.0, 10.0]))
    out = s.check(meas(seq=1, **m), np.array([10.0, 10.0]))
    assert s.latched and np.all(out == 0.0)
    f = s.first_fault
    assert f.code == code and f.joint == joint and f.tick == 1


def test_encoder_jump_frozen_stale_overrun_watchdog():
    s = Supervisor(LIM)
    s.check(meas(q=(0.5, -1.0)), np.zeros(2))
    s.check(meas(q=(0.7, -1.0), seq=1), np.zeros(2))
    assert s.first_fault.code == TripCode.ENCODER_JUMP
    s = Supervisor(dataclasses.replace(LIM, frozen_ticks=10, frozen_torque_nm=5.0))
    for k in range(30):  # a static hold under load is not a frozen encoder
        s.check(meas(tau=(20.0, 0.0), seq=k), np.zeros(2))
    assert not s.latched
    for k in range(30, 45):  # the count stands still while the drive reports speed
        s.check(meas(tau=(20.0, 0.0), dq=(0.5, 0.0), seq=k), np.zeros(2))
    assert s.first_fault.code == TripCode.ENCODER_FROZEN
    s = Supervisor(LIM)
    s.check(meas(), np.zeros(2), missed_frames=3)
    assert s.first_fault.code == TripCode.STALE_DATA
    s = Supervisor(LIM)
    for k in range(LIM.overrun_trip_ticks):
        s.check(meas(seq=k), np.zeros(2), overrun=True)
    assert s.first_fault.code == TripCode.OVERRUN
    s = Supervisor(LIM)
    s.check(meas(), np.zeros(2), watchdog_ok=False)
    assert s.first_fault.code == TripCode.WATCHDOG


def test_first_fault_is_kept_and_later_ones_appended():
    s = Supervisor(LIM)
    s.check(meas(tau=(200.0, 0.0)), np.zeros(2))
    s.check(meas(tau=(200.0, 0.0), dq=(9.0, 0.0), seq=1), np.zeros(2))
    assert s.first_fault.code == TripCode.TORQUE and len(s.faults) >= 2
    assert len(s.dumps) == 1 and s.dumps[0].shape[1] == 12  # ring buffer dumped once


def test_reset_protocol():
    s = Supervisor(LIM)
    s.check(meas(estop=True), np.zeros(2))
    assert s.latched
    for k in range(1, 50):  # a latch never clears itself
        s.check(meas(seq=k), np.zeros(2))
    assert s.latched
    m = meas(seq=50)
    assert not s.request_reset(True, meas(estop=True), np.zeros(2))  # e-stop still pressed
    assert not s.request_reset(True, m, np.zeros(2))  # no rising edge: still held
    s.request_reset(False, m, np.zeros(2))
    assert not s.request_reset(True, m, np.array([1.0, 0.0]))  # commands not zero
    s.request_reset(False, m, np.zeros(2))
    assert not s.request_reset(True, meas(dq=(1.0, 0.0)), np.zeros(2))  # moving
    s.request_reset(False, m, np.zeros(2))
    assert not s.request_reset(True, m, np.zeros(2), data_fresh=False)
    s.request_reset(False, m, np.zeros(2))
    assert s.request_reset(True, m, np.zeros(2))
    assert not s.latched
    out = s.check(meas(seq=51), np.array([10.0, 10.0]))
    assert np.all(out == 0.0)  # a fresh enable must follow
    s.enable()
    out = s.check(meas(seq=52), np.array([10.0, 10.0]))
    assert out[0] == 10.0


def test_limits_tighten_but_never_loosen():
    t = LIM.tightened(torque_limit_nm=50.0, hip_rad=(-0.2, 1.0))
    assert t.torque_limit_nm == 50.0
    with pytest.raises(ValueError, match="loosens"):
        LIM.tightened(torque_limit_nm=200.0)
    with pytest.raises(ValueError, match="loosens"):
        LIM.tightened(hip_rad=(-1.0, 1.5))


finite_or_not = st.one_of(st.floats(-1e4, 1e4), st.just(math.nan), st.just(math.inf),
                          st.just(-math.inf))


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(finite_or_not, finite_or_not, finite_or_not, finite_or_not,
                          finite_or_not, finite_or_not, st.booleans()), min_size=1, max_size=60))
def test_property_output_is_finite_bounded_rate_limited_and_latch_holds(seq):
    s = Supervisor(LIM)
    prev = np.zeros(2)
    was_latched = False
    step = LIM.rate_limit_nm_s * 1e-3
    for k, (q0, q1, dq0, tau1, c0, c1, estop) in enumerate(seq):
        m = meas(q=(np.clip(q0, -5, 5) if math.isfinite(q0) else q0, -1.0),
                 dq=(dq0 / 1e3 if math.isfinite(dq0) else dq0, 0.0), tau=(0.0, tau1), seq=k,
                 estop=estop)
        out = s.check(m, np.array([c0, c1])).copy()
        assert np.all(np.isfinite(out))
        assert np.all(np.abs(out) <= LIM.torque_limit_nm)
        if s.latched:
            assert np.all(out == 0.0)  # trip_action zero
        else:
            assert np.all(np.abs(out - prev) <= step + 1e-9)
        if was_latched:
            assert s.latched  # never clears without the reset protocol
        was_latched = s.latched
        prev = out


def test_fault_matrix_passes(ghent):
    rows = run_matrix(ghent)
    failed = [r for r in rows if not r["passed"]]
    assert not failed, failed


def test_fault_matrix_fails_when_the_trip_is_disabled(ghent):
    case = next(c for c in CASES if c.kind == "stream_stop")
    assert run_case(ghent, case)["passed"]
    assert not run_case(ghent, case, trip_enabled=False)["passed"]


@pytest.mark.parametrize("stage", ["dummy", "one-actuator", "hanging", "ground"])
def test_stage_passes_with_the_trip_and_fails_without(ghent, tmp_path, stage):
    from hopper_rt.bringup.stage import run_stage

    ok = run_stage(ghent, stage, tmp_path / "on")
    assert ok["passed"], ok["checks"]
    bad = run_stage(ghent, stage, tmp_path / "off", trip_enabled=False)
    assert not bad["passed"]
    assert (tmp_path / "on" / "plot.png").exists()


def test_stage_without_pull_does_not_trip(ghent, tmp_path):
    from hopper_rt.bringup.stage import run_stage

    res = run_stage(ghent, "hanging", tmp_path / "nopull", pull=False)
    trip = next(c for c in res["checks"] if c["check"].startswith("torque trip"))
    assert not trip["passed"]  # nothing pulled, nothing tripped


def test_replay_shows_a_nan_at_exactly_its_tick(ghent, tmp_path):
    import numpy as np
    from test_runtime import make_runtime

    from hopper_rt.logs.store import LogWriter, read_log, write_interchange_csv
    from hopper_rt.runtime.loop import LOG_COLUMNS, FakeClock
    from hopper_rt.runtime.replay import replay_log

    w = LogWriter(tmp_path / "run", LOG_COLUMNS, {})
    rt, _ = make_runtime(ghent, FakeClock(0), costs={}, writer=w, realtime=False)
    rt.run(ticks=1000)
    w.close()
    log = read_log(tmp_path / "run")
    cols = dict(log.columns)
    assert replay_log(tmp_path / "run", ghent, out=tmp_path / "rep0")["trips"] == []
    cols["q_knee"] = cols["q_knee"].copy()
    cols["q_knee"][400] = np.nan
    p = write_interchange_csv(tmp_path / "nan.csv", cols)
    assert np.isnan(read_log(p).q[400, 2])
    out = replay_log(p, ghent, out=tmp_path / "rep")
    assert out["trips"][0]["tick"] == 400 and out["trips"][0]["code"] == "NON_FINITE"
    assert out["trips"][0]["joint"] == "knee"
