import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from hopper_rt.control.controller import Phase
from hopper_rt.core.errors import LogFormatError
from hopper_rt.core.sim import SimOptions
from hopper_rt.drivers.sim import SimDriver
from hopper_rt.logs.export import export_log
from hopper_rt.logs.store import LogWriter, read_log, write_interchange_csv
from hopper_rt.runtime.loop import LOG_COLUMNS, FakeClock, MonotonicClock
from hopper_rt.runtime.pipeline import build_runtime
from hopper_rt.runtime.replay import replay_log
from hopper_rt.safety.supervisor import TripCode


class SlowSimDriver(SimDriver):
    """The real simulated rig; its write takes `cost_ns[tick]` of (fake) time."""

    def __init__(self, clock, costs, **kw):
        super().__init__(**kw)
        self.clock, self.costs, self.k = clock, costs, 0

    def _write(self, command):
        super()._write(command)
        self.clock.advance(self.costs.get(self.k, 0))
        self.k += 1


def make_runtime(ghent, clock, costs, writer=None, realtime=True, warmup_ticks=0):
    """The pipeline of ``hopper run`` (build_runtime) on the simulated rig whose write takes
    ``costs[tick]`` of fake time."""
    drv = SlowSimDriver(clock, costs, robot=ghent.robot,
                        options=SimOptions(actuator_limits="torque"),
                        start_angle_rad=ghent.controller.touchdown.start_angle_rad)
    drv.open()
    rt = build_runtime(ghent, drv, sink=writer, clock=clock, realtime=realtime,
                       warmup_ticks=warmup_ticks)
    rt.start()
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


def record_sim_run(ghent, folder, ticks=1500):
    """A run of the simulated rig as fast as possible, logged to ``folder``."""
    w = LogWriter(folder, LOG_COLUMNS, {"test": True})
    rt, _ = make_runtime(ghent, FakeClock(0), costs={}, writer=w, realtime=False)
    rt.run(ticks=ticks)
    w.close()
    return read_log(folder)


def test_log_is_complete_and_replay_reproduces_commands(ghent, tmp_path):
    log = record_sim_run(ghent, tmp_path / "run")
    assert len(log) == 1500
    res = replay_log(tmp_path / "run", ghent, out=tmp_path / "replay")
    assert res["ticks"] == 1500
    assert res["max_command_difference"] == 0.0
    assert res["trips"] == []
    assert res["differing_ticks"] == 0 and res["first_difference_tick"] is None
    assert (tmp_path / "replay" / "plot.png").stat().st_size > 10_000


def test_replay_locates_where_a_controller_change_alters_the_commands(ghent, tmp_path):
    import dataclasses

    log = record_sim_run(ghent, tmp_path / "run")
    # the same robot with a stiffer flight PD: only flight ticks may change
    ctl = dataclasses.replace(ghent.controller, flight=dataclasses.replace(
        ghent.controller.flight, kp_nm_rad=ghent.controller.flight.kp_nm_rad * 1.5))
    changed = dataclasses.replace(ghent, controller=ctl)
    res = replay_log(tmp_path / "run", changed, out=tmp_path / "replay")
    first = res["first_difference_tick"]
    phase = log.columns["phase"]
    first_flight = int(np.flatnonzero(phase == int(Phase.FLIGHT))[0])
    # in the first flight: its first tick's hip term is zero (the set-point starts at the
    # take-off angle) and its knee may sit at the saturation, so the change shows within ticks
    assert first_flight <= first <= first_flight + 5 and phase[first] == int(Phase.FLIGHT)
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
    # whole rows in order: a kill inside a block's write can cut it at a page boundary (seen:
    # 4710 rows, 10 of the last block's 100), and the reader drops the torn row's bytes
    assert n >= 1000
    np.testing.assert_array_equal(log.tau[:, 0], np.arange(n, dtype=float))
    np.testing.assert_allclose(log.t, np.arange(n) * 1e-3)


@pytest.mark.parametrize("start", ["fork", "spawn"])
def test_background_writer_saves_every_committed_row_when_the_loop_is_killed(tmp_path, start):
    folder = tmp_path / "crash-bg"
    _write_then_kill_9(folder, "1", 1, 0.0002, 0.8, start)
    deadline = time.time() + 60
    n_prev = -1
    while time.time() < deadline:  # the orphaned writer drains the ring, then exits
        time.sleep(0.3)
        if not (folder / "log.bin").exists():
            continue  # a spawned writer on a busy machine is still starting
        n = (folder / "log.bin").stat().st_size
        if n == n_prev and n > 0:
            break
        n_prev = n
    log = read_log(folder)
    n = len(log)
    assert n > 100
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
    assert_names(read_log, p, row, column, words)


def assert_names(reader, p, row, column, words):
    """``reader(p)`` raises a LogFormatError naming the file, the row, the column and why."""
    with pytest.raises(LogFormatError) as e:
        reader(p)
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
    meta = json.loads((out / "meta.json").read_text())
    assert meta["robot_file_text"].startswith("#")
    # which path ran (compiled core or Python), in the summary and the log's meta
    from hopper_rt.core.compiled import status

    assert res["core"]["path"] == meta["core"] == status()["path"]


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
    # speeds depend on the machine's load: their figures are the benchmark's, not this test's
    assert res["ticks"] == 1000 and res["replay_speedup"] > 0 and res["sim_realtime_factor"] > 0
    assert res["replay_max_command_difference"] == 0.0  # the replay reproduces its recording
    targets = res["targets"]
    assert set(targets) == {"tick_compute_p99_us", "missed_per_10k", "replay_speedup",
                            "missed_over_floor_per_10k"}
    assert targets["replay_speedup"]["met"] == (res["replay_speedup"] >= 100)
    assert targets["missed_per_10k"]["value"] == res["missed_per_10k"]
    # the deadline figure judged against the machine: the loop's misses less the floor's
    assert res["missed_over_floor_per_10k"] == pytest.approx(
        res["missed_per_10k"] - res["floor_missed_per_10k"], abs=1e-2)
    assert len(res["missed_by_round"]) == res["bench_rounds"]
    assert res["core"]["path"] in ("compiled", "python", "mixed")
    # the CSV formatter's figure beside its Python peer (the texts compared by the bench)
    assert res["log_csv_python_us_per_row"] > 0 and res["log_csv_columns"] > 5
    assert (res["log_csv_us_per_row"] is None) == (not res["core"]["terms"]["compiled"])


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
    deadline = time.monotonic() + 60.0  # a loaded machine's writer may lag: wait for it
    while not seen and time.monotonic() < deadline:
        seen = w.failure()
        time.sleep(0.01)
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
    # no tear: every row whole and in order (a lagging writer may drop rows, never mix them)
    i = rows[:, 3]
    assert np.all(np.diff(i) > 0)
    np.testing.assert_array_equal(rows[:, 4], -i)
    np.testing.assert_array_equal(rows[:, 0], i * 1e-3)
    np.testing.assert_array_equal(rows[:, 1:3], np.tile([0.1, -0.2], (len(rows), 1)))


def test_hopper_run_says_when_the_disk_stopped_the_log(tmp_path):
    import resource

    def small_files():  # in the child: 5 MB files at most (the 3.7 MB ring fits)
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (5_000_000, 5_000_000))

    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "hopper_rt.app.main", "run", "--fast",
                        "--duration", "30", "--out", str(out), "--json"],
                       capture_output=True, text=True, timeout=300, preexec_fn=small_files)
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


def test_the_compiled_csv_rows_are_the_python_paths_text():
    # the log writer's CSV formatter (C++) against repr(float), the Python path
    from hopper_rt.core import compiled

    mod, why = compiled.terms_core()
    if mod is None:
        assert os.environ.get("CI") != "true", why  # CI builds it
        pytest.skip(why)
    rng = np.random.default_rng(7)
    special = [0.0, -0.0, 1.0, -1.0, 0.1, 1e-5, 1e-4, 1.5e-4, 9.999e-5, 1e15, 1e16, 1.5e16,
               123456789012345678.0, 1234567890123456.0, 5e-324, -2.2250738585072014e-308,
               1.7976931348623157e308, np.nan, -np.nan, np.inf, -np.inf, 0.30000000000000004,
               2.5, 1e-300, 1e100, 99999999999999999.0, 100000.0, 12.5, -0.001, 1 / 3]
    bits = rng.integers(0, 2**64, 20_000, dtype=np.uint64).view(np.float64)  # any double
    data = np.concatenate([
        np.array(special * 2).reshape(-1, 6),
        bits.reshape(-1, 8)[:, :6],
        rng.standard_normal((300, 6)) * 10.0 ** rng.integers(-30, 30, (300, 6)),
        rng.integers(-10**6, 10**6, (50, 6)).astype(float)])
    import io

    ref = "".join(",".join(map(repr, row)) + "\n" for row in data.tolist())
    assert mod.csv_rows(data) == ref
    from hopper_rt.logs.store import csv_rows

    assert csv_rows(data, compiled=True) == ref and csv_rows(data[:50], compiled=False) == "".join(
        ",".join(map(repr, row)) + "\n" for row in data[:50].tolist())
    assert np.array_equal(np.loadtxt(io.StringIO(ref), delimiter=","), data, equal_nan=True)
    assert mod.csv_rows(data[:, ::3]) == mod.csv_rows(np.ascontiguousarray(data[:, ::3]))
    assert mod.csv_rows(np.empty((0, 4))) == ""
    small = data[-50:].astype(np.float32)  # converted, as the Python path converts it
    assert mod.csv_rows(small) == "".join(",".join(map(repr, r)) + "\n" for r in small.tolist())


def test_rows_the_writer_could_not_keep_are_reported(tmp_path):
    w = LogWriter(tmp_path / "slow", ["t", "q_hip", "q_knee", "tau_hip", "tau_knee"], {},
                  background=True, ring_rows=100, flush_s=0.5)
    for i in range(1000):  # ten rings' worth before the writer looks again
        w.row()[:] = (i * 1e-3, 0.0, 0.0, float(i), 0.0)
        w.commit()
    w.close()
    import re

    dropped = int(re.search(r"(\d+) rows dropped", w.failed).group(1))
    rows = np.fromfile(tmp_path / "slow" / "log.bin", dtype="<f8").reshape(-1, 5)
    assert 0 < dropped and len(rows) + dropped == 1000  # counted, not silently lost
    # whole rows in order, the last ring's worth among them: a writer that read the loop's
    # count just before the close may also drop the slot the loop could still be filling
    assert np.all(np.diff(rows[:, 3]) > 0) and rows[-1, 3] == 999.0
    assert np.allclose(rows[:, 0] * 1e3, rows[:, 3]) and len(rows) >= 99


# --- one pipeline: time, warm-up, stop signals, failed writes, verdicts ---------------------
def test_a_missed_slot_shows_in_the_logged_time(ghent, tmp_path):
    # before: the log's t was tick x period, whatever slots were missed
    clock = FakeClock(0)
    w = LogWriter(tmp_path / "late", LOG_COLUMNS, {})
    rt, _ = make_runtime(ghent, clock, costs={10: 2_500_000}, writer=w)
    stats = rt.run(ticks=30)
    w.close()
    t = read_log(tmp_path / "late").t
    dt = np.round(np.diff(t) * 1e3, 9)
    assert dt[10] == 3.0 and np.all(np.delete(dt, 10) == 1.0)  # slots 11 and 12 missed
    assert stats.slots == 32 and stats.overruns == 2


def test_warm_up_ticks_are_at_zero_torque_and_their_overruns_do_not_count(ghent):
    # before: the first, slow ticks of a process latched OVERRUN at tick 5
    slow_start = {k: 3_000_000 for k in range(10)}  # 3 ms each
    rt, _ = make_runtime(ghent, FakeClock(0), costs=slow_start)
    rt.run(ticks=50)
    assert rt.supervisor.latched and rt.supervisor.first_fault.code.name == "OVERRUN"
    from hopper_rt.logs.store import MemoryLog

    log = MemoryLog(LOG_COLUMNS, 200)
    rt, _ = make_runtime(ghent, FakeClock(0), costs=slow_start, writer=log, warmup_ticks=20)
    stats = rt.run(ticks=200)
    assert not rt.supervisor.latched and stats.overruns == 0 and stats.warmup_overruns > 0
    out = np.column_stack((log.column("tau_out_hip"), log.column("tau_out_knee")))
    assert np.all(out[:20] == 0.0) and np.any(out[20:] != 0.0)


class RecordingSimDriver(SimDriver):
    """The simulated rig recording every command it was sent; sends itself ``signum`` on the
    write of tick ``at`` (the outside world stopping the run)."""

    def __init__(self, signum=None, at=100, **kw):
        super().__init__(**kw)
        self.sent, self.signum, self.at = [], signum, at

    def _write(self, command):
        self.sent.append((command.enable, *command.tau_nm))
        if self.signum is not None and len(self.sent) == self.at:
            os.kill(os.getpid(), self.signum)
        super()._write(command)


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT])
def test_a_stop_signal_ends_the_loop_with_zero_torque_then_disable(ghent, signum):
    # before: SIGTERM ended hopper run without zero torque or disable
    drv = RecordingSimDriver(signum, robot=ghent.robot,
                             options=SimOptions(actuator_limits="torque"),
                             start_angle_rad=ghent.controller.touchdown.start_angle_rad)
    with drv:
        rt = build_runtime(ghent, drv, handle_signals=True)
        rt.start()
        previous = signal.getsignal(signum)
        stats = rt.run(ticks=5000)
        assert signal.getsignal(signum) is previous  # restored
    assert stats.interrupted and stats.stop_signal == signal.Signals(signum).name
    assert 100 <= stats.ticks <= 101
    enable, *last = drv.sent[-2]
    assert enable and last == [0.0, 0.0] and stats.zero_torque_written  # zero torque...
    assert drv.sent[-1] == (False, 0.0, 0.0)  # ... then the disable, as the driver closed


def test_a_failed_write_trips_on_the_same_tick(ghent):
    # before: 100 failed writes in a row never latched (the fault was set after the check)
    from hopper_rt.drivers.faults import FaultInjector, FaultSpec

    inner = SimDriver(ghent.robot, SimOptions(actuator_limits="torque"),
                      start_angle_rad=ghent.controller.touchdown.start_angle_rad)
    drv = FaultInjector(inner, [FaultSpec("write_exception", 0, ticks=100)])
    with drv:
        rt = build_runtime(ghent, drv)
        rt.start()
        stats = rt.run(ticks=100)
    f = rt.supervisor.first_fault
    assert f.code.name == "DRIVER" and f.tick == 0 and "write failed" in f.detail
    assert "write failed" in stats.error


def test_the_robot_files_estimator_and_the_period_reach_every_part(ghent):
    import dataclasses

    from hopper_rt.control.kalman import KalmanHeightEstimator

    rf = dataclasses.replace(ghent, controller=dataclasses.replace(ghent.controller,
                                                                   estimator="kalman"))
    drv = SimDriver(ghent.robot, SimOptions(control_period_s=2e-3))
    rt = build_runtime(rf, drv, period_s=2e-3)
    assert isinstance(rt.estimator, KalmanHeightEstimator) and rt.estimator.period_s == 2e-3
    assert rt.supervisor.period_s == 2e-3 and rt.period_ns == 2_000_000


def test_hopper_run_period_reaches_the_plant_and_the_log(tmp_path, hopper):
    out = tmp_path / "p2"
    res = hopper("run", "--fast", "--duration", "0.6", "--period", "0.002", "--estimator",
                 "kalman", "--out", out, "--json")
    log = read_log(out)
    assert res["ticks"] == 300 == len(log)
    np.testing.assert_allclose(np.diff(log.t), 0.002)
    np.testing.assert_allclose(np.diff(log.columns["t_meas"]), 0.002)  # the plant's own step
    assert np.isfinite(log.columns["b_rail_est"]).all()  # the Kalman filter ran


def _wait_for_rows(folder, rows=500, timeout_s=120):
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        p = folder / "log.bin"
        if p.exists() and p.stat().st_size >= rows * len(LOG_COLUMNS) * 8:
            return
        time.sleep(0.05)
    raise AssertionError(f"{folder}: the run did not start within {timeout_s} s")


@pytest.mark.parametrize("how", ["SIGTERM", "Ctrl-C"])
def test_hopper_run_stopped_from_outside_closes_everything_quietly(tmp_path, how):
    out = tmp_path / "stop"
    p = subprocess.Popen([sys.executable, "-m", "hopper_rt.app.main", "run", "--fast",
                          "--duration", "600", "--out", str(out), "--json"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True)
    try:
        _wait_for_rows(out)
        if how == "SIGTERM":
            p.send_signal(signal.SIGTERM)
        else:  # a terminal's Ctrl-C reaches the whole process group
            os.killpg(p.pid, signal.SIGINT)
        stdout, stderr = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, stderr
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr
    res = json.loads(stdout)
    assert res["interrupted"] and res["zero_torque_written"]
    assert res["stop_signal"] == ("SIGTERM" if how == "SIGTERM" else "SIGINT")
    names = {q.name for q in out.iterdir()}
    assert {"log.csv", "log.bin", "summary.json", "plot.png"} <= names
    assert "log.csv.part" not in names
    assert len(read_log(out / "log.csv")) == res["ticks"]


TRIP_THEN_KILL = textwrap.dedent("""
    # argv: folder. A run that trips (e-stop at tick 100) and is killed (-9) at tick 400,
    # before the loop could write anything at its end
    import os, signal, sys
    from hopper_rt.core.sim import SimOptions
    from hopper_rt.drivers.faults import FaultInjector, FaultSpec
    from hopper_rt.drivers.sim import SimDriver
    from hopper_rt.robots import load_robot
    from hopper_rt.runtime.pipeline import build_runtime, open_log

    class Killed(SimDriver):
        n = 0
        def _write(self, command):
            self.n += 1
            if self.n == 400:
                os.kill(os.getpid(), signal.SIGKILL)
            super()._write(command)

    rf = load_robot("ghent")
    inner = Killed(rf.robot, SimOptions(actuator_limits="torque"), start_angle_rad=1.3)
    drv = FaultInjector(inner, [FaultSpec("estop", 100, ticks=10)])
    drv.open()
    log = open_log(sys.argv[1], {})
    rt = build_runtime(rf, drv, sink=log)
    rt.start()
    rt.run(ticks=1000)
""")


def test_trip_dumps_are_written_by_the_log_writer_and_survive_kill_9(tmp_path):
    folder = tmp_path / "killed"
    r = subprocess.run([sys.executable, "-c", TRIP_THEN_KILL, str(folder)], timeout=180)
    assert r.returncode == -signal.SIGKILL
    t_end = time.monotonic() + 60  # the orphaned writer drains the ring, then exits
    dumps = []
    while time.monotonic() < t_end and not dumps:
        dumps = sorted(folder.glob("trip_*_tick*.csv"))
        time.sleep(0.05)
    assert [d.name for d in dumps] == ["trip_0_tick100.csv"]
    rows = np.genfromtxt(dumps[0], delimiter=",", names=True)
    assert len(rows) == 101  # ticks 0..100: all there were, up to the trip
    assert rows["trip_code"][-1] == TripCode.ESTOP and np.all(rows["trip_code"][:-1] == 0)
    for name in ("t", "cmd_hip", "out_knee", "lateness_s"):
        assert name in rows.dtype.names


def test_a_latched_run_exits_non_zero_and_names_the_first_fault(tmp_path, hopper):
    # before: a latched run printed apexes of a collapsed leg and exited 0 without saying why
    out = tmp_path / "ref"
    hopper("run", "--fast", "--duration", "3", "--out", out)
    cols = dict(read_log(out).columns)
    cols["q_knee"] = cols["q_knee"].copy()
    cols["q_knee"][2000:] = np.nan  # the knee encoder dies at t = 2 s
    bad = write_interchange_csv(tmp_path / "bad.csv", cols)
    r = subprocess.run([sys.executable, "-m", "hopper_rt.app.main", "run", "--driver", "replay",
                        "--log", str(bad), "--fast", "--out", str(tmp_path / "rep"), "--json"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 1, r.stderr
    res = json.loads(r.stdout)
    assert res["verdict"].startswith("TRIPPED at t=2.000 s (tick 2000): NON_FINITE, knee q is nan")
    assert res["safety"]["first_fault"]["code"] == "NON_FINITE"
    assert res["apexes_until_t"] < 2.0  # apexes only from before the trip
    text = subprocess.run([sys.executable, "-m", "hopper_rt.app.main", "run", "--driver",
                           "replay", "--log", str(bad), "--fast", "--out", str(tmp_path / "r2")],
                          capture_output=True, text=True, timeout=300)
    assert text.returncode == 1 and "TRIPPED at t=2.000 s" in text.stdout


def test_no_hand_written_tick_remains():
    """Only the runtime calls the supervisor's check and ticks a controller: every other loop
    goes through it (a hand-written loop is where safety goes missing)."""
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    allowed = {root / "hopper_rt" / "runtime" / "loop.py"}
    offenders = []
    for folder in ("hopper_rt", "drivers", "calib", "safety", "tools"):
        for path in (root / folder).rglob("*.py"):
            if path in allowed or path.parent.name == "control":
                continue
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute):
                    recv = node.func.value
                    name = recv.id if isinstance(recv, ast.Name) else (
                        recv.attr if isinstance(recv, ast.Attribute) else "")
                    if node.func.attr == "check" and "sup" in name.lower():
                        offenders.append(f"{path.relative_to(root)}:{node.lineno} {name}.check")
                    if node.func.attr == "update" and name in ("ctl", "controller", "leg"):
                        offenders.append(f"{path.relative_to(root)}:{node.lineno} {name}.update")
    # the bring-up pattern delegates to the leg impedance inside its own update (one tick)
    offenders = [o for o in offenders if not o.startswith("hopper_rt/bringup/stage.py")
                 or "leg.update" not in o]
    assert not offenders, offenders


# --- the interchange CSV: time and text ----------------------------------------------------
def _series(tmp_path, t, name="x.csv", **extra):
    n = len(t)
    cols = {"t": np.asarray(t, dtype=float), "q_hip": np.full(n, 0.5), "q_knee": np.full(n, -1.0),
            "tau_hip": np.zeros(n), "tau_knee": np.zeros(n), **extra}
    return write_interchange_csv(tmp_path / name, cols)


@pytest.mark.parametrize("t,row,words", [
    (np.r_[np.arange(1000), np.arange(1050, 2000)] * 1e-3, 1002, "a gap of 51 ms"),
    (np.arange(1000) * 1.0, 3, "look like milliseconds"),
    (np.arange(1000) * 1e-2, 3, "sampled every 10 ms"),
    (np.cumsum(np.r_[np.full(500, 1e-3), 1.3e-3, np.full(500, 1e-3)]), 502,
     "uneven time step of 1.3 ms"),
])
def test_replay_input_time_is_checked_naming_the_row(ghent, tmp_path, t, row, words):
    # before: a 50 ms gap, t in milliseconds and 100 Hz data were accepted silently
    from hopper_rt.drivers.replay import ReplayDriver

    assert_names(ReplayDriver, _series(tmp_path, t), row, "t", words)


def test_another_rate_replays_when_resampled_explicitly(ghent, tmp_path, hopper):
    p = _series(tmp_path, np.arange(200) * 1e-2, contact=np.ones(200))
    r = subprocess.run([sys.executable, "-m", "hopper_rt.app.main", "replay", str(p), "--out",
                        str(tmp_path / "no")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "resample" in r.stderr and "Traceback" not in r.stderr
    res = hopper("replay", p, "--resample", "--out", tmp_path / "yes", "--json")
    assert res["ticks"] == 1991  # 1.99 s at 1 ms


def test_binary_files_are_clear_errors_not_tracebacks(tmp_path):
    # before: a UnicodeDecodeError traceback (for a log, and for a robot file)
    from hopper_rt.core.errors import ModelFileError
    from hopper_rt.robots import load_robot

    blob = tmp_path / "blob.csv"
    blob.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(LogFormatError, match="not a text CSV"):
        read_log(blob)
    robot = tmp_path / "robot.toml"
    robot.write_bytes(b"\xff\xfe\x00binary")
    with pytest.raises(ModelFileError, match="not a UTF-8 text file"):
        load_robot(path=robot)
    for argv in (["replay", str(blob)], ["run", "--model", str(robot), "--fast"]):
        r = subprocess.run([sys.executable, "-m", "hopper_rt.app.main", *argv,
                            "--out", str(tmp_path / "o")], capture_output=True, text=True,
                           timeout=300)
        assert r.returncode == 2 and r.stderr.startswith("hopper: error:"), r.stderr
        assert "Traceback" not in r.stderr


def test_unknown_columns_are_warned_with_the_likely_name(tmp_path):
    from hopper_rt.core.errors import LogFormatWarning

    p = _series(tmp_path, np.arange(10) * 1e-3, tau_cmd_hipp=np.zeros(10))
    with pytest.warns(LogFormatWarning, match="column 'tau_cmd_hipp'.*did you mean 'tau_cmd_hip'"):
        read_log(p)


def test_hopper_bench_check_says_whether_this_machine_holds_1_khz(tmp_path):
    r = subprocess.run([sys.executable, "-m", "hopper_rt.app.main", "bench", "--check", "--json"],
                       capture_output=True, text=True, timeout=120)
    res = json.loads(r.stdout)
    assert set(res) >= {"missed_per_10k", "worst_lateness_ms", "holds_1khz", "text"}
    assert r.returncode == (0 if res["holds_1khz"] else 1)  # the verdict, not a timing test
    assert ("CANNOT HOLD 1 kHz" in res["text"]) != res["holds_1khz"]
