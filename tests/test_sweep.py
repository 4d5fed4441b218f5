import shutil
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from hopper_rt.core.errors import ModelFileError
from hopper_rt.studies.sweep import load_spec, points, run_sweep

SPEC = """
experiment = "sim"
robot = "ghent"
duration_s = {duration}
metrics = ["nrmse", "max_apex", "slips", "peak_grf", "jumps"]
seeds = [0, 1]

[base]
actuator_limits = "torque"

[grid]
"controller.touchdown.zeta" = {zetas}
added_mass = [0.0, 5.0]
"""


def _spec(tmp_path, duration=1.2, zetas="[0.6, 0.8]"):
    p = tmp_path / "spec.toml"
    p.write_text(SPEC.format(duration=duration, zetas=zetas))
    return p


def _rows(path):
    return {r["key"]: r for r in pq.read_table(path).to_pylist()}


def _same(a, b):
    assert a.keys() == b.keys()
    for k in a:
        for m in ("nrmse", "max_apex", "slips", "peak_grf", "jumps"):
            assert a[k][m] == b[k][m], (k, m)


def test_spec_errors_name_file_and_key(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text('experiment = "sim"\nmetrics = ["speed"]\n')
    with pytest.raises(ModelFileError, match="bad.toml.*metrics"):
        load_spec(p)
    p.write_text('experiment = "sim"\ncolour = 1\n')
    with pytest.raises(ModelFileError, match="colour"):
        load_spec(p)
    p.write_text('experiment = "sim"\n')  # no base robot: the sweep would have none to run
    with pytest.raises(ModelFileError, match="bad.toml: key 'robot'"):
        load_spec(p)
    p.write_text('experiment = "sim"\nrobot = "ghent"\n[grid]\nactuator_limits = ["all", "al"]\n')
    with pytest.raises(ModelFileError, match="key 'grid.actuator_limits': 'al' is not one of"):
        load_spec(p)


def test_local_cluster_matches_serial_and_resumes(tmp_path):
    spec = _spec(tmp_path)
    assert len(points(load_spec(spec))) == 8
    serial = run_sweep(spec, tmp_path / "serial.parquet", serial=True)
    local = run_sweep(spec, tmp_path / "local.parquet", workers=2)
    assert serial["rows"] == local["rows"] == 8
    _same(_rows(tmp_path / "serial.parquet"), _rows(tmp_path / "local.parquet"))
    again = run_sweep(spec, tmp_path / "local.parquet", workers=2)
    assert again["computed"] == 0 and again["resumed"] == 8


def _free_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _start(cmd):
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


@pytest.fixture
def dask_cluster():
    # this interpreter's dask (the venv's), not another one first on PATH
    own = Path(sys.executable).with_name("dask")
    dask = str(own) if own.exists() else shutil.which("dask") or "dask"
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    sched = _start([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port),
                    "--no-dashboard"])
    deadline = time.monotonic() + 60.0  # wait for the scheduler to listen, not a fixed time
    while True:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1.0).close()
            break
        except OSError:
            if time.monotonic() > deadline or sched.poll() is not None:
                raise
            time.sleep(0.05)
    workers = [_start([dask, "worker", addr, "--nworkers", "1", "--nthreads", "1",
                       "--no-dashboard", "--host", "127.0.0.1"]) for _ in range(2)]
    from dask.distributed import Client

    with Client(addr, timeout=60) as c:
        c.wait_for_workers(2, timeout=60)
    yield addr, workers
    for p in [*workers, sched]:
        p.kill()
        p.wait()


def test_real_scheduler_and_two_workers_match_serial(tmp_path, dask_cluster):
    addr, _ = dask_cluster
    spec = _spec(tmp_path)
    run_sweep(spec, tmp_path / "serial.parquet", serial=True)
    res = run_sweep(spec, tmp_path / "remote.parquet", scheduler=addr)
    assert res["rows"] == 8
    _same(_rows(tmp_path / "serial.parquet"), _rows(tmp_path / "remote.parquet"))


def test_killing_a_worker_loses_no_finished_point(tmp_path, dask_cluster):
    addr, workers = dask_cluster
    spec = _spec(tmp_path, duration=2.0, zetas="[0.5, 0.6, 0.7, 0.8, 0.9]")  # 20 points
    out = tmp_path / "kill.parquet"
    parts = out.with_name(out.name + ".parts")
    result = {}
    t = threading.Thread(target=lambda: result.update(run_sweep(spec, out, scheduler=addr)))
    t.start()
    deadline = time.monotonic() + 600.0  # a condition, not a fixed time; never forever
    while len(list(parts.glob("*.parquet"))) < 3:
        assert t.is_alive() and time.monotonic() < deadline, ("the sweep finished no point", result)
        time.sleep(0.1)
    before = {p.name for p in parts.glob("*.parquet")}
    workers[0].kill()
    t.join(timeout=600)
    assert result["rows"] == 20
    assert before <= {p.name for p in parts.glob("*.parquet")}  # nothing finished was lost
