import dataclasses
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hopper_rt.bringup.fault_matrix import CASES, run_case, run_matrix
from hopper_rt.bringup.reaction import reaction_problem
from hopper_rt.core.types import Measurement
from hopper_rt.robots import load_robot
from hopper_rt.safety import Supervisor, TripCode
from hopper_rt.safety.config import STAGES

GHENT = load_robot("ghent")
LIM = dataclasses.replace(GHENT.safety.stage("ground"), torque_limit_nm=100.0,
                          trip_torque_nm=150.0, velocity_limit_rad_s=6.0,
                          rate_limit_nm_s=50000.0, hip_rad=(-0.5, 1.5), knee_rad=(-2.8, 0.3),
                          trip_action="zero")
DAMP = dataclasses.replace(LIM, trip_action="damp", damp_nm_s_rad=20.0, damp_s=0.5,
                           damp_max_nm=60.0)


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


def test_encoder_jump_frozen_stale_overrun_stall_watchdog():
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
    s.check(meas(), np.zeros(2), stale_ticks=LIM.max_missed_frames)
    assert not s.latched  # a repeated frame now and then is normal
    s.check(meas(), np.zeros(2), stale_ticks=LIM.max_missed_frames + 1)
    assert s.first_fault.code == TripCode.STALE_DATA and "stalled" in s.first_fault.detail
    s = Supervisor(LIM)
    s.check(meas(seq=5), np.zeros(2), out_of_order=True)
    assert s.first_fault.code == TripCode.STALE_DATA and "backwards" in s.first_fault.detail
    s = Supervisor(LIM)
    for k in range(LIM.overrun_trip_ticks):
        s.check(meas(seq=k), np.zeros(2), overrun=True)
    assert s.first_fault.code == TripCode.OVERRUN
    s = Supervisor(LIM)
    s.check(meas(), np.zeros(2), stall_s=LIM.stall_limit_s * 0.9)
    assert not s.latched  # within the stall limit
    s.check(meas(seq=1), np.zeros(2), stall_s=2.0)  # one stall of 2 s: trips at once
    assert s.first_fault.code == TripCode.OVERRUN and "stalled 2000" in s.first_fault.detail
    s = Supervisor(LIM)
    s.check(meas(), np.zeros(2), watchdog_ok=False)
    assert s.first_fault.code == TripCode.WATCHDOG


def test_first_fault_is_kept_and_later_ones_appended():
    s = Supervisor(LIM)
    s.check(meas(tau=(200.0, 0.0)), np.zeros(2))
    s.check(meas(tau=(200.0, 0.0), dq=(9.0, 0.0), seq=1), np.zeros(2))
    assert s.first_fault.code == TripCode.TORQUE and len(s.faults) >= 2
    assert len(s.dumps) == 1 and s.dumps[0].shape[1] == 12  # ring buffer dumped once
    assert s.first_fault.describe().startswith("TORQUE, measured hip torque 200.0 N m")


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


# --- the damp trip action: only from a velocity the supervisor still trusts -------------------
def _steady(s, n=20, q=(0.5, -1.0), dq=(0.0, 0.0), cmd=(-3.6, 2.0), t0=0):
    """``n`` consistent ticks: positions advancing with the reported velocity."""
    q = np.array(q, dtype=float)
    dt = s.period_s
    for k in range(n):
        s.check(meas(q=tuple(q), dq=dq, seq=t0 + k, t=(t0 + k) * dt), np.array(cmd))
        q = q + np.array(dq) * dt
    return q


def test_damp_ignores_the_velocity_spike_that_tripped():
    # before: one velocity spike took the hip from -3.6 N m to -270 N m in one tick
    s = Supervisor(dataclasses.replace(GHENT.safety.stage("ground")))
    assert s.limits.trip_action == "damp"
    q = _steady(s, dq=(0.2, -0.4))
    out = s.check(meas(q=tuple(q), dq=(100.0, -0.4), seq=20, t=0.02), np.array([-3.6, 2.0]))
    assert s.first_fault.code == TripCode.VELOCITY and s.first_fault.joint == "hip"
    assert out[0] == 0.0  # the tripping signal is not damped on
    assert abs(out[1]) <= 2.0  # never above the knee's pre-trip torque
    for k in range(21, 60):  # the spike persists: the hip stays at zero for good
        q = q + np.array([0.2, -0.4]) * 1e-3
        out = s.check(meas(q=tuple(q), dq=(100.0, -0.4), seq=k, t=k * 1e-3), np.zeros(2))
        assert out[0] == 0.0 and abs(out[1]) <= 2.0


def test_damp_gives_zero_when_the_stream_stops():
    # before: a stopped stream got a constant torque from the frozen velocity
    s = Supervisor(DAMP)
    q = _steady(s, dq=(1.0, 0.0), cmd=(-10.0, 0.0))
    frozen = meas(q=tuple(q), dq=(1.0, 0.0), seq=19, t=0.02)
    for k in range(10):
        out = s.check(frozen, np.zeros(2), stale_ticks=k + 1)
        if s.latched:
            assert np.all(out == 0.0)
    assert s.latched and s.first_fault.code == TripCode.STALE_DATA


def test_damp_never_adds_energy_and_falls_within_the_rate_and_time():
    s = Supervisor(DAMP)
    q = _steady(s, n=30, dq=(1.0, -1.0), cmd=(40.0, -40.0))
    s.check(meas(q=tuple(q), dq=(1.0, -1.0), seq=30, t=0.03, estop=True), np.zeros(2))
    assert s.latched and s.first_fault.code == TripCode.ESTOP
    outs, prev = [], np.array([40.0, -40.0])
    for k in range(31, 31 + 700):
        # the leg reverses: the reported velocity (still consistent) changes sign at tick 200
        v = 1.0 if k < 230 else -1.0
        q = q + np.array([v, -v]) * 1e-3
        out = s.check(meas(q=tuple(q), dq=(v, -v), seq=k, t=k * 1e-3), np.zeros(2)).copy()
        assert out[0] * v <= 0.0 and out[1] * -v <= 0.0  # opposes the motion: takes energy
        outs.append(out)
        prev = out
    outs = np.array(outs)
    assert np.all(np.abs(outs) <= 40.0 + 1e-12)  # never above the pre-trip torque
    assert np.all(outs[500:] == 0.0)  # zero once damp_s is over
    assert np.abs(outs[:, 0]).max() > 0  # it damped meanwhile
    del prev


def test_damp_is_bounded_and_rate_limited_and_opposes_the_positions():
    lim = dataclasses.replace(DAMP, damp_max_nm=60.0)
    s = Supervisor(lim)
    step = lim.rate_limit_nm_s * s.period_s
    q = _steady(s, n=30, dq=(5.0, 0.0), cmd=(40.0, 0.0))
    s.check(meas(q=tuple(q), dq=(5.0, 0.0), seq=30, estop=True), np.zeros(2))
    out = s.out.copy()
    assert out[0] >= 40.0 - step - 1e-9  # from +40 towards -100: one rate-limited step
    for k in range(31, 80):
        q = q + np.array([5.0, 0.0]) * 1e-3
        out = s.check(meas(q=tuple(q), dq=(5.0, 0.0), seq=k), np.zeros(2)).copy()
        assert -40.0 - 1e-9 <= out[0] <= 0.0 + 40.0  # the pre-trip torque bounds it
    assert out[0] < -30.0  # it does damp, down to the decaying bound
    s = Supervisor(lim)
    q = _steady(s, n=30, dq=(0.0, 0.0), cmd=(10.0, 0.0))
    s.check(meas(q=tuple(q), seq=30, estop=True), np.zeros(2))
    for k in range(31, 60):  # the drive says +0.3 rad/s, the encoder moves -0.1 rad/s
        q = q + np.array([-0.1, 0.0]) * 1e-3
        out = s.check(meas(q=tuple(q), dq=(0.3, 0.0), seq=k), np.zeros(2))
        assert out[0] * -0.1 <= 0.0  # never pushes along the motion the positions show


def test_damp_zero_when_the_velocity_disagrees_with_the_positions():
    s = Supervisor(DAMP)
    q = _steady(s, dq=(0.0, 0.0), cmd=(20.0, 20.0))
    s.check(meas(q=tuple(q), seq=20, estop=True), np.zeros(2))
    # the drive reports 2 rad/s but the encoder does not move: not trusted, 0 N m
    out = s.check(meas(q=tuple(q), dq=(2.0, 2.0), seq=21), np.zeros(2))
    assert np.all(out == 0.0)


def test_replay_of_a_velocity_spike_in_a_log_stays_safe(ghent, tmp_path):
    # The case: a log whose hip velocity reads 100 rad/s from t = 2.5 s, replayed with
    # the shipped ground limits (trip action damp). Before: -270 N m on the hip for 500 ms.
    from test_runtime import record_sim_run

    from hopper_rt.logs.store import read_log, write_interchange_csv
    from hopper_rt.runtime.replay import replay_log

    log = record_sim_run(ghent, tmp_path / "run", ticks=3200)
    cols = dict(log.columns)
    cols["dq_hip"] = cols["dq_hip"].copy()
    cols["dq_hip"][log.t >= 2.5] = 100.0
    p = write_interchange_csv(tmp_path / "spike.csv", {k: v for k, v in cols.items()
                                                        if k not in ("t_meas",)})
    res = replay_log(p, ghent, out=tmp_path / "rep")
    trip = res["trips"][0]
    assert trip["code"] == "VELOCITY" and trip["joint"] == "hip"
    k = trip["tick"]
    rep = read_log(tmp_path / "rep")
    out = np.column_stack((rep.columns["tau_out_hip"], rep.columns["tau_out_knee"]))
    lim = ghent.safety.stage("ground")
    assert reaction_problem(out, k, lim, 1e-3, untrusted=(True, False)) == ""
    assert np.all(out[k:, 0] == 0.0)


# --- the fault matrix: every stage, its shipped trip action ------------------------------------
def test_fault_matrix_passes_with_the_shipped_settings(ghent):
    rows = run_matrix(ghent)
    assert {r["stage"] for r in rows} == set(STAGES)
    assert {r["trip_action"] for r in rows} == {"zero", "damp"}
    failed = [r for r in rows if not r["passed"]]
    assert not failed, failed


@pytest.mark.slow
def test_fault_matrix_passes_with_the_shipped_settings_dfki(dfki):
    failed = [r for r in run_matrix(dfki) if not r["passed"]]
    assert not failed, failed


@pytest.mark.parametrize("stage", ["dummy", "ground"])
def test_fault_matrix_fails_when_the_trip_is_disabled(ghent, stage):
    case = next(c for c in CASES if c.kind == "stream_stop")
    assert run_case(ghent, case, stage=stage)["passed"]
    assert not run_case(ghent, case, trip_enabled=False, stage=stage)["passed"]


def test_a_write_failure_trips_on_its_tick(ghent):
    # before: a failed write was set after the check and overwritten by the next read
    case = next(c for c in CASES if c.kind == "write_exception")
    r = run_case(ghent, case)
    assert r["passed"] and r["tripped"] == "DRIVER" and r["latency_ticks"] == 0


def test_one_long_stall_trips_on_the_next_tick(ghent):
    # before: a 2 s stall held the last command for 2 s and never tripped
    case = next(c for c in CASES if c.name.startswith("one stall"))
    r = run_case(ghent, case)
    assert r["passed"] and r["tripped"] == "OVERRUN" and r["latency_ticks"] == 1


# --- property tests: plausible sequences, mostly unlatched ------------------------------------
@st.composite
def plausible_runs(draw, max_ticks=80):
    """A run of measurements a real leg could give (positions moving with the reported
    velocity, finite; starting anywhere, often near a limit and heading for it), with large
    commands that the envelope, the clamp and the rate limit must shape, and now and then one
    fault (NaN, a jump, a spike, the e-stop, a position beyond the limits, a NaN command)."""
    n = draw(st.integers(5, max_ticks))
    lims = ((-0.5, 1.5), (-2.8, 0.3))
    q, v = [0.0, 0.0], [0.0, 0.0]
    for j, (lo, hi) in enumerate(lims):
        where = draw(st.sampled_from(["inside", "low", "high"]))
        if where == "inside":
            q[j], v[j] = draw(st.floats(lo + 0.1, hi - 0.1)), draw(st.floats(-3.0, 3.0))
        elif where == "low":
            q[j], v[j] = draw(st.floats(lo - 0.05, lo + 0.2)), draw(st.floats(-3.0, 0.5))
        else:
            q[j], v[j] = draw(st.floats(hi - 0.2, hi + 0.05)), draw(st.floats(-0.5, 3.0))
    fault_tick = draw(st.one_of(st.none(), st.none(), st.integers(0, n - 1)))
    fault = draw(st.sampled_from(["nan", "jump", "spike", "estop", "beyond", "torque",
                                  "nan_cmd"]))
    # the per-tick values from a seeded generator: one draw, not 4 n (fast to generate)
    rng = np.random.default_rng(draw(st.integers(0, 2 ** 32 - 1)))
    scale = draw(st.sampled_from([10.0, 100.0, 400.0]))
    cmds = rng.uniform(-scale, scale, (n, 2)).tolist()
    acc = rng.uniform(-30.0, 30.0, (n, 2)).tolist()
    ticks = []
    for k in range(n):
        a = acc[k]
        for j in (0, 1):
            v[j] = max(-5.0, min(5.0, v[j] + a[j] * 1e-3))
            q[j] += v[j] * 1e-3
        qq, vv, tau, estop, cmd = list(q), list(v), [0.0, 0.0], False, cmds[k]
        if k == fault_tick:
            if fault == "nan":
                qq[0] = math.nan
            elif fault == "jump":
                qq[1] += 0.3
            elif fault == "spike":
                vv[0] = 50.0
            elif fault == "estop":
                estop = True
            elif fault == "beyond":
                qq[0] = 2.5
            elif fault == "torque":
                tau[1] = 500.0
            else:
                cmd = (math.nan, cmd[1])
        ticks.append((tuple(qq), tuple(vv), tuple(tau), estop, cmd))
    return ticks


def check_run(supervisor_cls, limits, ticks):
    """The supervisor's promises on one run (raises AssertionError on a broken one)."""
    s = supervisor_cls(limits)
    step = limits.rate_limit_nm_s * s.period_s
    d, vmax = limits.brake_distance_rad, limits.velocity_limit_rad_s
    prev = np.zeros(2)
    pre_trip = None
    was_latched = False
    for k, (q, dq, tau, estop, cmd) in enumerate(ticks):
        m = meas(q=q, dq=dq, tau=tau, seq=k, t=k * 1e-3, estop=estop)
        out = s.check(m, np.array(cmd)).copy()
        assert np.all(np.isfinite(out))
        assert np.all(np.abs(out) <= limits.torque_limit_nm + 1e-9)
        if not np.isfinite([*q, *dq, *tau, *cmd]).all():
            assert s.latched, f"tick {k}: a non-finite value did not trip"
        if s.latched and not was_latched:
            pre_trip = np.abs(prev)
        if not s.latched:
            # the rate limit (a drop to zero by the envelope is not rate-limited)
            assert np.all((np.abs(out - prev) <= step + 1e-9) | (out == 0.0))
            for j, (lo, hi) in enumerate((limits.hip_rad, limits.knee_rad)):
                x, v, u = q[j], dq[j], out[j]
                if x >= hi and u > 0 or x <= lo and u < 0:
                    raise AssertionError(f"tick {k}: torque {u} pushes joint {j} at {x} past "
                                         "its limit")
                if (v > 0 and hi - x < d and v > vmax * (hi - x) / d and u > 0
                        or v < 0 and x - lo < d and -v > vmax * (x - lo) / d and u < 0):
                    raise AssertionError(f"tick {k}: torque {u} drives joint {j} at {x} rad, "
                                         f"{v} rad/s into its limit inside the braking distance")
                if not lo - d <= x <= hi + d:
                    raise AssertionError(f"tick {k}: joint {j} at {x} beyond its limit, not "
                                         "tripped")
        elif limits.trip_action == "zero":
            assert np.all(out == 0.0)
        else:
            assert np.all(np.abs(out) <= pre_trip + 1e-9)  # never above the pre-trip torque
        if was_latched:
            assert s.latched  # never clears without the reset protocol
        was_latched = s.latched
        prev = out
    return s


EXAMPLES = settings(max_examples=300, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@EXAMPLES
@given(plausible_runs())
def test_property_zero(ticks):
    check_run(Supervisor, LIM, ticks)


@EXAMPLES
@given(plausible_runs())
def test_property_damp(ticks):
    check_run(Supervisor, DAMP, ticks)


@pytest.mark.slow
@settings(max_examples=2500, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(plausible_runs(), st.sampled_from([LIM, DAMP]))
def test_property_many_examples(ticks, limits):
    check_run(Supervisor, limits, ticks)


def test_property_strategy_is_mostly_unlatched():
    # before: 2 of 869 generated ticks were unlatched, so a missing clamp went unnoticed
    from hypothesis import find

    total = unlatched = 0

    def count(ticks):
        nonlocal total, unlatched
        s = check_run(Supervisor, LIM, ticks)
        total += len(ticks)
        unlatched += s.latch_tick if s.latched else len(ticks)
        return False

    with pytest.raises(Exception):  # noqa: B017 - find() raises NoSuchExample: we only count
        # derandomized: the fraction is a property of the strategy, not of one random draw
        # (random draws of 150 examples give 0.54-0.75)
        find(plausible_runs(), count, settings=settings(max_examples=150, deadline=None,
                                                        database=None, derandomize=True))
    assert total > 2000 and unlatched / total > 0.5, (unlatched, total)


# --- bring-up stages -------------------------------------------------------------------------
@pytest.mark.parametrize("stage", ["dummy", "one-actuator", "hanging", "ground"])
def test_stage_passes_with_the_trip_and_fails_without(ghent, tmp_path, stage):
    from hopper_rt.bringup.stage import run_stage

    ok = run_stage(ghent, stage, tmp_path / "on")
    assert ok["passed"], ok["checks"]
    assert any(ghent.safety.stage(stage).trip_action in c["check"] for c in ok["checks"])
    bad = run_stage(ghent, stage, tmp_path / "off", trip_enabled=False)
    assert not bad["passed"]
    assert (tmp_path / "on" / "plot.png").exists()


def test_stage_without_pull_does_not_trip(ghent, tmp_path):
    from hopper_rt.bringup.stage import run_stage

    res = run_stage(ghent, "hanging", tmp_path / "nopull", pull=False)
    trip = next(c for c in res["checks"] if c["check"].startswith("torque trip"))
    assert not trip["passed"]  # nothing pulled, nothing tripped


def test_stage_on_a_driver_sees_stale_data_and_always_closes(ghent, tmp_path):
    # before: hopper stage on a driver ran without stale-data or overrun inputs and without
    # try/finally
    from hopper_rt.bringup.stage import run_stage, sim_stage_driver
    from hopper_rt.drivers.faults import FaultInjector, FaultSpec
    from hopper_rt.logs.store import read_log

    inner = sim_stage_driver(ghent, "dummy")
    drv = FaultInjector(inner, [FaultSpec("stream_stop", 500, ticks=100000)])
    res = run_stage(ghent, "dummy", tmp_path / "stale", driver=drv, realtime=False, max_s=2.0)
    log = read_log(tmp_path / "stale")
    k = int(np.argmax(log.columns["safety_latched"] > 0))
    assert log.columns["trip_code"][k] == TripCode.STALE_DATA and 500 <= k <= 503
    assert not res["passed"] and not drv.is_open and not inner.is_open

    class Broken(FaultInjector):
        def _write(self, command):
            if self.k == 300 and not getattr(self, "hit", False):
                self.hit = True
                raise KeyboardInterrupt  # the operator's Ctrl-C, mid-tick
            super()._write(command)

    inner = sim_stage_driver(ghent, "dummy")
    drv = Broken(inner, [])
    with pytest.raises(KeyboardInterrupt):
        run_stage(ghent, "dummy", tmp_path / "broken", driver=drv, realtime=False)
    assert not inner.is_open  # closed: zero torque and disable
    assert len(read_log(tmp_path / "broken")) >= 300  # the log was closed and kept


def test_replay_shows_a_nan_at_exactly_its_tick(ghent, tmp_path):
    from test_runtime import record_sim_run

    from hopper_rt.logs.store import read_log, write_interchange_csv
    from hopper_rt.runtime.replay import replay_log

    log = record_sim_run(ghent, tmp_path / "run", ticks=1000)
    cols = dict(log.columns)
    assert replay_log(tmp_path / "run", ghent, out=tmp_path / "rep0")["trips"] == []
    cols["q_knee"] = cols["q_knee"].copy()
    cols["q_knee"][400] = np.nan
    p = write_interchange_csv(tmp_path / "nan.csv", cols)
    assert np.isnan(read_log(p).q[400, 2])
    out = replay_log(p, ghent, out=tmp_path / "rep")
    assert out["trips"][0]["tick"] == 400 and out["trips"][0]["code"] == "NON_FINITE"
    assert out["trips"][0]["joint"] == "knee"


def test_a_nan_trips_at_its_own_tick_without_velocity_columns(ghent, tmp_path):
    # before: the whole differentiated velocity column became NaN: a trip at tick 0
    from test_runtime import record_sim_run

    from hopper_rt.logs.store import read_log, write_interchange_csv
    from hopper_rt.runtime.replay import replay_log

    log = record_sim_run(ghent, tmp_path / "run", ticks=1000)
    keep = ("t", "q_rail", "q_hip", "q_knee", "tau_hip", "tau_knee", "tau_cmd_hip",
            "tau_cmd_knee", "contact")
    cols = {k: log.columns[k].copy() for k in keep}
    cols["q_hip"][600] = np.nan
    p = write_interchange_csv(tmp_path / "nan.csv", cols)
    back = read_log(p)
    assert "dq_hip" in back.differentiated
    assert np.isnan(back.dq[600, 1]) and np.isfinite(np.delete(back.dq[:, 1], 600)).all()
    out = replay_log(p, ghent, out=tmp_path / "rep")
    assert out["trips"][0]["tick"] == 600 and out["trips"][0]["code"] == "NON_FINITE"
