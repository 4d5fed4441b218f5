import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
from hopper_rt.drivers.sim import SimDriver
from hopper_rt.safety import Supervisor

from hopper_rt.control.controller import Controller, Phase
from hopper_rt.control.estimator import BallisticEstimator
from hopper_rt.core.errors import LogFormatError
from hopper_rt.core.model import HopperModel
from hopper_rt.core.sim import SimOptions
from hopper_rt.logs.export import export_log
from hopper_rt.logs.store import LogWriter, read_log, write_interchange_csv
from hopper_rt.runtime.loop import LOG_COLUMNS, FakeClock, MonotonicClock, Runtime
from hopper_rt.runtime.replay import replay_log


class SlowSimDriver(SimDriver):
    """The real simulated rig; its write takes `cost_ns[tick]` of (fake) time."""

    def __init__(self, clock, costs, **kw):
        super().__init__(**kw)
        self.clock, self.costs, self.k = clock, costs, 0

    def _write(self, command):
        super()._write(command)
        self.clock.advance(self.costs.get(self.k, 0))
        self.k += 1


def make_runtime(ghent, clock, costs, writer=None, realtime=True):
    model = HopperModel(ghent.robot)
    ctl = Controller(model, ghent.controller)
    est = BallisticEstimator()
    sup = Supervisor(ghent.safety.stage("ground"))
    drv = SlowSimDriver(clock, costs, robot=ghent.robot,
                        options=SimOptions(actuator_limits="torque"),
                        start_angle_rad=ghent.controller.touchdown.start_angle_rad)
    drv.open()
    est.reset(float(drv.sim.q[0]), True)
    ctl.reset(Phase.LIFTOFF)
    rt = Runtime(drv, ctl, est, sup, writer, clock=clock, realtime=realtime,
                 truth=lambda: (float(drv.sim.q[0]), float(drv.sim.v[0])))
    return rt, drv


def test_deadlines_on_a_fake_clock(ghent):
    clock = FakeClock(0)
    rt, _ = make_runtime(ghent, clock, costs={})
    stats = rt.run(ticks=200)
    assert stats.ticks == 200 and stats.overruns == 0
    assert np.all(stats.lateness_us == 0)
    assert clock.now_ns() == 199 * 1_000_000  # absolute deadlines: no drift


def test_overrun_is_counted_and_the_loop_resyncs(ghent):
    clock = FakeClock(0)
    rt, _ = make_runtime(ghent, clock, costs={10: 2_500_000})  # tick 10 takes 2.5 periods
    stats = rt.run(ticks=30)
    assert stats.overruns == 2  # it ran 10.0-12.5 ms: the slots at 11 and 12 ms were missed
    # no burst: the next tick starts at 13 ms, on the grid, then one per period
    assert stats.lateness_us[11] == 0.0
    assert clock.now_ns() == (29 + 2) * 1_000_000


@pytest.mark.parametrize("wait", ["spin", "sleep"])
def test_monotonic_clock_returns_at_the_deadline_never_before(wait):
    clock = MonotonicClock(wait)
    early = []
    for _ in range(50):
        deadline = clock.now_ns() + 300_000
        clock.sleep_until(deadline)
        early.append(deadline - clock.now_ns())
    assert max(early) <= 0
    with pytest.raises(ValueError, match="spin"):
        MonotonicClock("doze")


def _record_sim_run(ghent, folder, ticks=1500):
    """A run of the simulated rig as fast as possible, logged to ``folder``."""
    w = LogWriter(folder, LOG_COLUMNS, {"test": True})
    rt, _ = make_runtime(ghent, FakeClock(0), costs={}, writer=w, realtime=False)
    rt.run(ticks=ticks)
    w.close()
    return read_log(folder)


def test_log_is_complete_and_replay_reproduces_commands(ghent, tmp_path):
    log = _record_sim_run(ghent, tmp_path / "run")
    assert len(log) == 1500
    res = replay_log(tmp_path / "run", ghent, out=tmp_path / "replay")
    assert res["ticks"] == 1500
    assert res["max_command_difference"] == 0.0
    assert res["trips"] == []
    assert res["differing_ticks"] == 0 and res["first_difference_tick"] is None
    assert (tmp_path / "replay" / "plot.png").stat().st_size > 10_000


def test_replay_locates_where_a_controller_change_alters_the_commands(ghent, tmp_path):
    import dataclasses

    log = _record_sim_run(ghent, tmp_path / "run")
    # the same robot with a stiffer flight PD: only flight ticks may change
    ctl = dataclasses.replace(ghent.controller, flight=dataclasses.replace(
        ghent.controller.flight, kp_nm_rad=ghent.controller.flight.kp_nm_rad * 1.5))
    changed = dataclasses.replace(ghent, controller=ctl)
    res = replay_log(tmp_path / "run", changed, out=tmp_path / "replay")
    first = res["first_difference_tick"]
    phase = log.columns["phase"]
    # the first flight ticks (the take-off's retract may sit at the torque budget in both runs,
    # 0.95 of the slip torque: there the commands agree)
    flight0 = int(np.flatnonzero(phase == int(Phase.FLIGHT))[0])
    assert flight0 <= first < flight0 + 10 and phase[first] == int(Phase.FLIGHT)
    assert res["first_difference_phase"] == "FLIGHT"
    assert res["first_difference_t"] == pytest.approx(log.t[first])
    assert 0 < res["differing_ticks"] < 1500 and res["max_command_difference"] > 1.0


WRITER_SCRIPT = textwrap.dedent("""
    # argv: folder, background (0/1), pause every N rows, pause [s], writer start method
    import sys, time
    from hopper_rt.logs.store import LogWriter
    w = LogWriter(sys.argv[1], ["t", "q_hip", "q_knee", "tau_hip", "tau_knee"], {},
                  background=sys.argv[2] == "1", start_method=sys.argv[5])
    every, pause = int(sys.argv[3]), float(sys.argv[4])
    i = 0
    print("ready", flush=True)
    while True:
        r = w.row()
        r[:] = (i * 1e-3, 0.1, -0.2, float(i), -float(i))
        w.commit()
        i += 1
        if i % every == 0:
            time.sleep(pause)
""")


def _write_then_kill_9(folder, background, every, pause, seconds, start="fork"):
    p = subprocess.Popen([sys.executable, "-c", WRITER_SCRIPT, str(folder), background,
                          str(every), str(pause), start], stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "ready"
    time.sleep(seconds)
    os.kill(p.pid, signal.SIGKILL)
    p.wait()


def test_log_survives_kill_9(tmp_path):
    folder = tmp_path / "crash"
    _write_then_kill_9(folder, "0", 100, 0.01, 0.5)
    log = read_log(folder)  # no log.csv: read from the binary blocks
    n = len(log)
    assert n >= 1000 and n % 100 == 0  # whole blocks, nothing torn
    np.testing.assert_array_equal(log.tau[:, 0], np.arange(n, dtype=float))
    np.testing.assert_allclose(log.t, np.arange(n) * 1e-3)


@pytest.mark.parametrize("start", ["fork", "spawn"])
def test_background_writer_saves_every_committed_row_when_the_loop_is_killed(tmp_path, start):
    folder = tmp_path / "crash-bg"
    _write_then_kill_9(folder, "1", 1, 0.0002, 0.8, start)
    deadline = time.time() + 10
    n_prev = -1
    while time.time() < deadline:  # the orphaned writer drains the ring, then exits
        time.sleep(0.3)
        n = (folder / "log.bin").stat().st_size
        if n == n_prev:
            break
        n_prev = n
    log = read_log(folder)
    n = len(log)
    assert n > 500
    np.testing.assert_array_equal(log.tau[:, 0], np.arange(n, dtype=float))  # no gap, no tear
    # the CSV the writer was streaming is left as a part file, never as a log.csv
    assert not (folder / "log.csv").exists()
    part = np.loadtxt(folder / "log.csv.part", delimiter=",", skiprows=1, ndmin=2)
    assert 0 < len(part) <= n
    np.testing.assert_array_equal(part[:, 3], np.arange(len(part), dtype=float))


def _fill(w, n, late_from=None):
    for i in range(n):
        r = w.row()
        late = np.nan if late_from is None or i < late_from else float(i)
        r[:] = (i * 1e-3, 0.1 * i, np.nan, late)
        w.commit()
        if i % 500 == 0:
            time.sleep(0.06)  # let the writer process take several blocks


@pytest.mark.parametrize("start", ["fork", "spawn"])  # spawn: how the writer starts on Windows
def test_background_writer_streams_the_csv_without_never_measured_channels(tmp_path, start):
    cols = ["t", "q_hip", "q_rail", "tau_hip"]
    w = LogWriter(tmp_path / "a", cols, {}, background=True, start_method=start)
    _fill(w, 3000)
    w.close()
    assert not (tmp_path / "a" / "log.csv.part").exists()
    header = (tmp_path / "a" / "log.csv").read_text().splitlines()[0]
    assert header == "t,q_hip"  # q_rail and tau_hip never had a value
    data = np.loadtxt(tmp_path / "a" / "log.csv", delimiter=",", skiprows=1)
    np.testing.assert_array_equal(data[:, 1], 0.1 * np.arange(3000))  # %.17g round-trips


def test_a_channel_that_starts_late_is_still_in_the_csv(tmp_path):
    cols = ["t", "q_hip", "q_rail", "tau_hip"]
    w = LogWriter(tmp_path / "b", cols, {}, background=True)
    _fill(w, 3000, late_from=2500)  # after the writer decided on its first block
    w.close()
    header = (tmp_path / "b" / "log.csv").read_text().splitlines()[0]
    assert header == "t,q_hip,tau_hip"
    data = np.loadtxt(tmp_path / "b" / "log.csv", delimiter=",", skiprows=1)
    assert np.isnan(data[:2500, 2]).all()
    np.testing.assert_array_equal(data[2500:, 2], np.arange(2500, 3000, dtype=float))


def test_close_without_csv_leaves_only_the_binary_log(tmp_path):
    w = LogWriter(tmp_path / "c", ["t", "q_hip", "q_rail", "tau_hip"], {}, background=True)
    _fill(w, 1200)
    w.close(csv=False)
    assert sorted(p.name for p in (tmp_path / "c").iterdir()) == ["log.bin", "meta.json"]
    assert (tmp_path / "c" / "log.bin").stat().st_size == 1200 * 4 * 8


def _csv(tmp_path, text, name="bad.csv"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text).lstrip())
    return p


GOOD = """
t,q_hip,q_knee,tau_hip,tau_knee
0.000,0.5,-1.0,1,2
0.001,0.5,-1.0,1,2
0.002,0.51,-1.02,1,2
"""


def test_interchange_good_file_differentiates_velocities(tmp_path):
    log = read_log(_csv(tmp_path, GOOD, "good.csv"))
    assert "dq_hip" in log.differentiated and not log.has_rail
    assert log.dq[2, 1] == pytest.approx(10.0)


@pytest.mark.parametrize("text,row,column,words", [
    ("t,q_hip,tau_hip,tau_knee\n0,0.5,1,2\n", 1, "q_knee", "missing required column"),
    ("t,q_hip,q_knee,tau_hip,tau_knee\n0,0.5,,1,2\n0.001,0.5,,1,2\n", None, "q_knee",
     "entirely empty"),
    ("t,q_hip,q_knee,tau_hip,tau_knee\n0,0.5,-1,1,2\n0.002,0.5,-1,1,2\n0.001,0.5,-1,1,2\n", 4,
     "t", "not increasing"),
    ("t,q_hip,q_knee,tau_hip,tau_knee\n0,30,-60,1,2\n0.001,31,-62,1,2\n", 2, "q_hip", "degrees"),
    ("t,q_hip,q_knee,tau_hip,tau_knee\n0,0.5,-1,1,2\n0.001,0.5,abc,1,2\n", 3, "q_knee",
     "not a number"),
])
def test_interchange_bad_files_name_file_row_and_column(tmp_path, text, row, column, words):
    p = _csv(tmp_path, text)
    with pytest.raises(LogFormatError) as e:
        read_log(p)
    msg = str(e.value)
    assert str(p) in msg and words in msg and f"column '{column}'" in msg
    if row is not None:
        assert f"row {row}" in msg


def test_nan_values_pass_through_as_measurements(tmp_path):
    p = _csv(tmp_path, "t,q_hip,q_knee,tau_hip,tau_knee\n0,0.5,-1,1,2\n0.001,nan,-1,1,2\n"
                       "0.002,0.5,-1,1,2\n", "nan.csv")
    log = read_log(p)
    assert np.isnan(log.q[1, 1])


def test_hanging_log_is_detected(tmp_path):
    t = np.arange(100) * 1e-3
    p = write_interchange_csv(tmp_path / "hang.csv", {
        "t": t, "q_rail": np.full(100, 1.2), "q_hip": np.sin(t), "q_knee": -np.sin(t),
        "tau_hip": t, "tau_knee": t})
    assert read_log(p).hanging


def test_hopper_run_cli_end_to_end(tmp_path, hopper):
    out = tmp_path / "run"
    res = hopper("run", "--duration", "2", "--fast", "--out", out, "--json")
    for key in ("apex_heights", "nrmse", "tick_compute_p99_us", "missed_deadlines", "safety"):
        assert key in res
    assert len(res["apex_heights"]) >= 1
    assert (out / "log.csv").exists() and (out / "plot.png").exists()
    assert json.loads((out / "meta.json").read_text())["robot_file_text"].startswith("#")


def test_hopper_run_on_the_replay_driver_runs_the_log_length(tmp_path, hopper):
    out = tmp_path / "run"
    hopper("run", "--duration", "1.2", "--fast", "--out", out)
    res = hopper("run", "--driver", "replay", "--log", out, "--fast", "--out", tmp_path / "again",
                 "--json")
    assert res["ticks"] == 1200  # not the default 5 s: the log ends
    assert not res["safety"]["latched"]  # so no stale-data trip on a repeated last row


def test_kalman_run_logs_the_velocity_variance_and_the_rail_friction(tmp_path, hopper):
    out = tmp_path / "kalman"
    hopper("run", "--duration", "4", "--fast", "--estimator", "kalman", "--out", out)
    log = read_log(out / "log.csv")
    b = log.columns["b_rail_est"]
    assert np.isfinite(b).all()
    # the nominal plant has 0.5 N s/m; the filter starts there and stays near it
    assert abs(b[-1] - 0.5) < 0.3
    var_dy = log.columns["var_dy"]
    stance = log.columns["contact"] > 0.5
    assert (var_dy > 0).all() and np.median(var_dy[stance]) < np.median(var_dy[~stance])
    # a ballistic run has no friction estimate: the channel is left out of the CSV
    plain = tmp_path / "ballistic"
    hopper("run", "--duration", "1", "--fast", "--out", plain)
    assert "b_rail_est" not in (plain / "log.csv").read_text().splitlines()[0].split(",")


def test_hopper_bench_reports_the_issue_keys_and_its_verdict(tmp_path, hopper):
    res = hopper("bench", "--ticks", "1000", "--out", tmp_path / "bench", "--json")
    for key in ("tick_compute_p50_us", "tick_compute_p99_us", "tick_compute_p999_us",
                "lateness_p99_us", "missed_per_10k", "replay_speedup", "sim_realtime_factor",
                "floor_missed_per_10k", "machine_idle"):
        assert key in res
    assert 0 < res["tick_compute_p50_us"] <= res["tick_compute_p99_us"] \
        <= res["tick_compute_p999_us"]
    assert res["ticks"] == 1000 and res["replay_speedup"] > 1 and res["sim_realtime_factor"] > 1
    assert res["replay_max_command_difference"] == 0.0  # the replay reproduces its recording
    targets = res["targets"]
    assert set(targets) == {"tick_compute_p99_us", "missed_per_10k", "replay_speedup"}
    assert targets["replay_speedup"]["met"] == (res["replay_speedup"] >= 50)
    assert targets["missed_per_10k"]["value"] == res["missed_per_10k"]


FULL_DISK_SCRIPT = textwrap.dedent("""
    # the file-size limit makes the writer process's writes fail (EFBIG), as a full disk would
    import resource, signal, sys
    from pathlib import Path
    from hopper_rt.logs.store import LogWriter
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # fail the write instead of killing
    resource.setrlimit(resource.RLIMIT_FSIZE, (100_000, 100_000))  # the writer inherits it
    w = LogWriter(sys.argv[1], ["t", "q_hip", "q_knee", "tau_hip", "tau_knee"], {},
                  background=True, flush_s=0.01, ring_rows=1000)  # the ring is a file too
    import time
    seen = ""
    for i in range(20000):
        r = w.row()
        r[:] = (i * 1e-3, 0.1, -0.2, float(i), -float(i))
        w.commit()
        if i % 500 == 0:
            seen = seen or w.failure()
            time.sleep(0.02)
    w.close()
    print(repr(seen))
    print(repr(w.failed))
""")


def test_a_log_writer_that_cannot_write_is_reported_and_the_rows_it_wrote_stay(tmp_path):
    folder = tmp_path / "full"
    r = subprocess.run([sys.executable, "-c", FULL_DISK_SCRIPT, str(folder)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    seen, failed = (eval(line) for line in r.stdout.splitlines())  # noqa: S307 - our repr
    assert "File too large" in seen and "log writer" in seen  # noticed during the run
    assert failed == seen
    assert not (folder / "log.csv").exists()  # no CSV claimed to be complete
    raw = np.fromfile(folder / "log.bin", dtype="<f8")
    rows = raw[: raw.size // 5 * 5].reshape(-1, 5)
    assert 0 < len(rows) < 20000
    np.testing.assert_array_equal(rows[:, 3], np.arange(len(rows), dtype=float))  # no tear


def test_hopper_run_says_when_the_disk_stopped_the_log(tmp_path):
    import resource

    def small_files():  # in the child: 5 MB files at most (the 3.7 MB ring fits)
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (5_000_000, 5_000_000))

    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "hopper_rt.app.main", "run", "--fast", "--duration", "30",
                        "--out", str(out), "--json"], capture_output=True, text=True,
                       timeout=300, preexec_fn=small_files)
    assert r.returncode == 0, r.stderr  # the run itself completed, zero torque at the end
    res = json.loads(r.stdout)
    assert "File too large" in res["log_error"]
    assert res["ticks"] < 30000  # the summary covers what was recorded
    assert res["log"] == str(out)  # no log.csv: the folder (log.bin) is the record
    assert len(read_log(out)) == res["ticks"]


def test_hopper_run_no_csv_keeps_only_the_binary_log(tmp_path, hopper):
    out = tmp_path / "run"
    res = hopper("run", "--fast", "--duration", "1", "--no-csv", "--out", out, "--json")
    assert not (out / "log.csv").exists() and not (out / "log.csv.part").exists()
    assert res["log"] == str(out) and len(read_log(out)) == 1000
    exported = read_log(export_log(out, "csv", tmp_path / "later.csv"))  # the CSV, later
    np.testing.assert_array_equal(exported.q, read_log(out).q)


def test_rows_the_writer_could_not_keep_are_reported(tmp_path):
    w = LogWriter(tmp_path / "slow", ["t", "q_hip", "q_knee", "tau_hip", "tau_knee"], {},
                  background=True, ring_rows=100, flush_s=0.5)
    for i in range(1000):  # ten rings' worth before the writer looks again
        w.row()[:] = (i * 1e-3, 0.0, 0.0, float(i), 0.0)
        w.commit()
    w.close()
    import re

    dropped = int(re.search(r"(\d+) rows dropped", w.failed).group(1))
    kept = (tmp_path / "slow" / "log.bin").stat().st_size // (5 * 8)
    assert 0 < dropped <= 900 and kept + dropped == 1000  # counted, not silently lost
