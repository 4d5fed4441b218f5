import json
import math

import numpy as np
import pyarrow.parquet as pq
import pytest
from mcap.reader import make_reader

from hopper_rt.logs.export import export_log
from hopper_rt.logs.mcap import TOPICS
from hopper_rt.logs.store import read_log, write_interchange_csv


@pytest.fixture(scope="module")
def run_log(tmp_path_factory, hopper):
    out = tmp_path_factory.mktemp("export") / "run"
    hopper("run", "--duration", "1.5", "--fast", "--estimator", "kalman", "--out", out)
    return out


def test_csv_and_parquet_exports_carry_the_interchange_columns(run_log, tmp_path):
    log = read_log(run_log)
    csv = read_log(export_log(run_log, "csv", tmp_path / "x.csv"))
    np.testing.assert_array_equal(csv.q, log.q)
    np.testing.assert_array_equal(csv.columns["tau_out_knee"], log.columns["tau_out_knee"])
    table = pq.read_table(export_log(run_log, "parquet", tmp_path / "x.parquet"))
    for col in ("t", "q_hip", "tau_cmd_hip", "tau_out_hip", "phase", "safety_latched", "y_est"):
        assert col in table.column_names
    np.testing.assert_array_equal(table.column("q_knee").to_numpy(), log.q[:, 2])


def test_csv_and_parquet_exports_keep_every_channel_of_the_log(run_log, tmp_path):
    # log.bin is the recording: every channel in it comes out of both exports, values exact
    log = read_log(run_log)
    meta = json.loads((run_log / "meta.json").read_text())
    recorded = [c for c in meta["columns"] if c in log.columns]
    for col in ("trip_code", "seq", "lateness_us", "compute_us", "driver_us", "var_dy",
                "b_rail_est", "t_meas", "target", "var_y"):
        assert col in recorded
    csv = read_log(export_log(run_log, "csv", tmp_path / "all.csv"))
    table = pq.read_table(export_log(run_log, "parquet", tmp_path / "all.parquet"))
    for col in recorded:
        assert col in csv.columns, col
        assert col in table.column_names, col
        np.testing.assert_array_equal(csv.columns[col], log.columns[col], err_msg=col)
        np.testing.assert_array_equal(table.column(col).to_numpy(), log.columns[col],
                                      err_msg=col)
    assert list(csv.columns)[:3] == ["t", "q_rail", "q_hip"]  # interchange columns first


def test_export_of_a_log_without_a_rail_encoder_reads_back(tmp_path):
    # an interchange CSV as the rig writes it (no q_rail): the export must not invent an
    # all-empty q_rail column, which no reader would accept
    t = np.arange(200) * 1e-3
    src = write_interchange_csv(tmp_path / "rig.csv", {
        "t": t, "q_hip": 0.3 + 0.1 * np.sin(t), "q_knee": -0.6 + 0.1 * np.cos(t),
        "tau_hip": np.ones_like(t), "tau_knee": -np.ones_like(t),
        "contact": np.ones_like(t), "phase": np.full_like(t, 3.0)})
    out = read_log(export_log(src, "csv", tmp_path / "out.csv"))
    assert "q_rail" not in out.columns and "phase" in out.columns
    np.testing.assert_allclose(out.columns["dq_hip"], np.gradient(0.3 + 0.1 * np.sin(t), t))


def _messages(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        counts = {c.topic: summary.statistics.channel_message_counts[i]
                  for i, c in summary.channels.items()}
        schemas = {c.topic: json.loads(summary.schemas[c.schema_id].data)
                   for c in summary.channels.values()}
        msgs = {}
        for _, channel, message in reader.iter_messages():
            msgs.setdefault(channel.topic, []).append(
                (message.log_time, json.loads(message.data)))
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    return counts, schemas, msgs, meta


def test_mcap_export_for_foxglove_has_every_channel_per_tick(run_log, tmp_path):
    log = read_log(run_log)
    n = len(log)
    counts, schemas, msgs, meta = _messages(export_log(run_log, "mcap", tmp_path / "x.mcap"))
    assert set(counts) == set(TOPICS)  # every channel of a runtime log has its topic
    assert all(v == n for v in counts.values())
    joints = msgs["/hopper/joints"]
    np.testing.assert_array_equal([m["q_hip"] for _, m in joints], log.q[:, 1])
    np.testing.assert_array_equal([m["tau_out_knee"] for _, m in joints],
                                  log.columns["tau_out_knee"])
    # times: the run's start time plus t, strictly increasing, 1 ms apart
    stamps = np.array([t for t, _ in joints])
    assert np.all(np.diff(stamps) == 1_000_000)
    assert abs(stamps[0] * 1e-9 - 1.7e9) < 1e9  # an epoch time, not t = 0
    ctl = msgs["/hopper/controller"]
    assert {m["phase_name"] for _, m in ctl} <= {"FLIGHT", "TOUCHDOWN", "LIFTOFF"}
    assert [m["phase"] for _, m in ctl] == log.columns["phase"].tolist()
    est = msgs["/hopper/estimator"][-1][1]
    assert est["b_rail_est"] == pytest.approx(log.columns["b_rail_est"][-1])
    assert "b_rail_est" in schemas["/hopper/estimator"]["properties"]
    assert json.loads(meta["hopper"]["controller"])["target_height_m"] > 0
    assert meta["hopper"]["driver"] == "sim"


def test_mcap_export_of_an_interchange_csv_writes_nan_as_null(tmp_path):
    t = np.arange(5) * 1e-3
    cols = {"t": t, "q_hip": np.full(5, 0.5), "q_knee": np.full(5, -1.0),
            "tau_hip": np.array([1.0, math.nan, 3.0, 4.0, 5.0]), "tau_knee": np.zeros(5),
            "motor_temp_c": np.full(5, 41.5)}
    src = write_interchange_csv(tmp_path / "bench.csv", cols)
    counts, _, msgs, _ = _messages(export_log(src, "mcap", tmp_path / "bench.mcap"))
    assert "/hopper/rail" not in counts  # no rail encoder, no contact column
    assert [m["tau_hip"] for _, m in msgs["/hopper/joints"]] == [1.0, None, 3.0, 4.0, 5.0]
    assert msgs["/hopper/joints"][0][0] == 0  # no start time: the log's own t
    assert msgs["/hopper/other"][0][1] == {"motor_temp_c": 41.5}
