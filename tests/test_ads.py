"""The ADS driver against a real ADS/TCP peer: pyads's test server in a separate process,
running the emulated PLC program (cycle counter, heartbeat watchdog, clamp, ring buffer) and the
simulated plant."""

import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hopper_rt.drivers.ads import AdsDriver
from hopper_rt.drivers.ads_layout import CMD, SAMPLE, STATE

from hopper_rt.core.types import Command
from hopper_rt.logs.store import read_log

PLC_DIR = Path(__file__).parents[1] / "drivers" / "plc"


@pytest.mark.parametrize("layout,file", [(CMD, "ST_HopperCmd.st"), (STATE, "ST_HopperState.st"),
                                         (SAMPLE, "ST_HopperSample.st")])
def test_python_layout_agrees_with_the_st_declaration(layout, file):
    text = (PLC_DIR / file).read_text()
    assert "pack_mode' := '1'" in text
    fields = re.findall(r"^\s+(\w+)\s*:\s*(\w+);", text, flags=re.M)
    assert fields == [(f.name, f.st_type) for f in layout.fields]
    sizes = {"UDINT": 4, "UINT": 2, "USINT": 1, "BOOL": 1, "LREAL": 8, "DINT": 4}
    assert layout.size == sum(sizes[t] for _, t in fields)  # packed: no padding


def _start_plc(seconds=120, clock="sync"):
    p = subprocess.Popen([sys.executable, "-m", "hopper_rt.drivers.plc_emulator", "--duration",
                          str(seconds), "--clock", clock], stdout=subprocess.PIPE,
                         stderr=subprocess.DEVNULL, text=True)
    assert p.stdout.readline().strip() == "ready"
    time.sleep(0.2)
    return p


@pytest.fixture(params=["sync", "free"])
def plc_clock(request):
    """The emulated PLC with each of its task clocks."""
    p = _start_plc(clock=request.param)
    yield p
    p.kill()
    p.wait()
    time.sleep(0.3)  # the fixed ADS TCP port 48898 must be free for the next test


@pytest.fixture
def plc():
    p = _start_plc()
    yield p
    p.kill()
    p.wait()
    time.sleep(0.3)  # the fixed ADS TCP port 48898 must be free for the next test


@pytest.mark.slow  # real-time over cross-process ADS on the fixed port 48898: host load breaks
# it (issue 14 moves it to an ephemeral port and condition waits; until then run with -m slow)
def test_round_trip_clamp_and_sequence(plc_clock):
    with AdsDriver(torque_limit_nm=50.0) as d:
        d.arm()
        c = Command()
        c.tau_nm[:] = (0.0, 400.0)
        seqs = []
        for _ in range(200):
            m = d.read()
            seqs.append(m.seq)
            d.write(c)
            time.sleep(0.001)
        assert m.fault == ""
        assert m.tau_nm[1] == pytest.approx(50.0)  # the PLC clamps, independently of the PC
        assert seqs[-1] > seqs[0] and np.all(np.diff(seqs) >= 0)
        ring = d.drain_ring()
        assert ring.shape[1] == len(SAMPLE.fields) and len(ring) > 50
        assert np.all(np.diff(ring[:, 0]) == 1)  # every PLC cycle, none lost


@pytest.mark.slow  # real-time over cross-process ADS on the fixed port 48898: host load breaks
# it (issue 14 moves it to an ephemeral port and condition waits; until then run with -m slow)
def test_watchdog_trips_when_the_runtime_stalls(plc_clock):
    with AdsDriver() as d:
        d.arm()
        c = Command()
        c.tau_nm[:] = (0.0, 30.0)
        for _ in range(50):
            d.read()
            d.write(c)
            time.sleep(0.001)
        assert d.read().tau_nm[1] == pytest.approx(30.0)
        time.sleep(0.1)  # the PC stalls: no heartbeat for 100 PLC cycles
        m = d.read()
        assert "watchdog" in m.fault
        assert m.tau_nm[1] == 0.0
        d.write(c)  # a live heartbeat alone does not re-arm it (latched)
        time.sleep(0.005)
        assert d.read().tau_nm[1] == 0.0
        off = Command(enable=False)
        d.write(off)
        time.sleep(0.003)
        for _ in range(20):  # an explicit re-enable (rising edge) with a live heartbeat
            d.write(c)
            time.sleep(0.001)
        assert d.read().fault == ""


def _runtime(ghent, driver):
    from hopper_rt.safety import Supervisor

    from hopper_rt.control.controller import Controller, Phase
    from hopper_rt.control.estimator import BallisticEstimator
    from hopper_rt.core.model import HopperModel
    from hopper_rt.runtime.loop import Runtime

    model = HopperModel(ghent.robot)
    ctl = Controller(model, ghent.controller)
    est = BallisticEstimator()
    # The emulated PLC is a Python thread next to the ADS server: its cycles jitter by a few
    # milliseconds, which a real PLC task does not, and both processes share 2 cores. The test
    # tolerates 25 missed frames and 100 overruns in a row; what it saw is printed below.
    import dataclasses

    sup = Supervisor(dataclasses.replace(ghent.safety.stage("ground"), max_missed_frames=25,
                                         overrun_trip_ticks=100))
    m = driver.read()
    est.reset(model.hip_height_from_foot(np.array([0.0, m.q[0], m.q[1]])), m.contact)
    ctl.reset(Phase.LIFTOFF)
    driver.reset_sequence()
    return Runtime(driver, ctl, est, sup, None, realtime=True), sup


@pytest.mark.slow  # real-time over cross-process ADS on the fixed port 48898: host load breaks
# it (issue 14 moves it to an ephemeral port and condition waits; until then run with -m slow)
def test_full_pipeline_on_the_emulated_plc_then_connection_loss(plc, ghent):
    with AdsDriver() as d:
        rt, sup = _runtime(ghent, d)
        stats = rt.run(duration_s=3.0)
        assert stats.ticks == 3000
        assert not sup.latched, [f.as_dict() for f in sup.faults[:3]]
        print(f"PLC frames missed {d.missed_frames}, repeated reads {d.out_of_order}, "
              f"PC overruns {stats.overruns}")
        plc.kill()  # the PLC goes away mid-run
        plc.wait()
        stats = rt.run(duration_s=0.5)
        assert sup.latched and sup.first_fault.code.name == "DRIVER"
        assert "connection lost" in sup.first_fault.detail


@pytest.mark.slow  # real-time over cross-process ADS on the fixed port 48898: host load breaks
# it (issue 14 moves it to an ephemeral port and condition waits; until then run with -m slow)
def test_hopper_run_rehearses_on_the_in_process_plc(tmp_path, hopper):
    # hopper run --driver ads --sim-plc: pyads's ADS server, the PLC program and the plant in
    # threads of the run's process; real ADS/TCP on 127.0.0.1, and the process exits cleanly
    out = tmp_path / "ads"
    res = hopper("run", "--driver", "ads", "--sim-plc", "--duration", "1.5", "--out", out,
                 "--json", timeout=120)
    assert res["ticks"] == 1500 and res["driver"] == "ads"
    log = read_log(out)
    assert len(log) == 1500
    seq = log.columns["seq"]
    assert seq[-1] - seq[0] > 1000  # the PLC cycled along with the PC
    assert np.isfinite(log.q[:, 0]).all()  # the emulated plant's rail height, logged as truth
    time.sleep(0.3)  # the fixed ADS TCP port 48898 must be free for the next test
