"""The ADS driver against a real ADS/TCP peer: pyads's test server in a separate process,
running the emulated PLC program (cycle counter, heartbeat watchdog, clamp, ring buffer) and the
simulated plant."""

import json
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hopper_rt.core.types import Command
from hopper_rt.drivers.ads import AdsDriver
from hopper_rt.drivers.ads_layout import CMD, SAMPLE, STATE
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


def _start_plc(clock="sync", watchdog_cycles=None, seconds=120):
    """The emulated PLC in a process of its own on an ephemeral port (it prints ``ready PORT``
    once it accepts connections: nothing to wait for beyond that line)."""
    cmd = [sys.executable, "-m", "hopper_rt.drivers.plc_emulator", "--duration", str(seconds),
           "--clock", clock, "--tcp-port", "0"]
    if watchdog_cycles is not None:
        cmd += ["--watchdog-cycles", str(watchdog_cycles)]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    word, port = p.stdout.readline().split()
    assert word == "ready"
    return p, int(port)


TIMEOUT_MS = 5000
"""The ADS timeout of these tests: their peer is a Python process on a shared machine (the
rig's 50 ms is a setting for a real PLC)."""


def _stop(p):
    p.kill()
    p.wait()


def _wait_for(condition, timeout_s=20.0, what="condition"):
    """Poll ``condition()`` until it is true (a deadline far beyond the expected time: a busy
    machine only makes it slower, never wrong)."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        value = condition()
        if value:
            return value
        time.sleep(0.001)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture(params=["sync", "free"])
def plc_clock(request):
    """The emulated PLC with each of its real-time task clocks; its watchdog set long (a
    minute) so that this machine's load cannot trip it: the watchdog has its own test."""
    p, port = _start_plc(clock=request.param, watchdog_cycles=60000)
    yield port
    _stop(p)


def test_round_trip_clamp_and_sequence(plc_clock):
    with AdsDriver(torque_limit_nm=50.0, tcp_port=plc_clock, timeout_ms=TIMEOUT_MS,
                   arm_timeout_s=30.0) as d:
        d.arm()
        c = Command()
        c.tau_nm[:] = (0.0, 400.0)
        seqs = []
        for _ in range(200):
            m = d.read()
            seqs.append(m.seq)
            d.write(c)
        m = _wait_for(lambda: (lambda r: r if r.tau_nm[1] != 0.0 else None)(d.read()),
                      what="the PLC to apply a command")
        assert m.fault == ""
        assert m.tau_nm[1] == pytest.approx(50.0)  # the PLC clamps, independently of the PC
        assert seqs[-1] > seqs[0] and np.all(np.diff(seqs) >= 0)
        ring = d.drain_ring()
        assert ring.shape[1] == len(SAMPLE.fields) and len(ring) > 50
        assert np.all(np.diff(ring[:, 0]) == 1)  # every PLC cycle, none lost


@pytest.mark.parametrize("clock", ["sync", "free"])
def test_watchdog_trips_when_the_runtime_stalls(clock):
    p, port = _start_plc(clock=clock)
    try:
        with AdsDriver(tcp_port=port, timeout_ms=TIMEOUT_MS,
                   arm_timeout_s=30.0) as d:
            d.arm()
            c = Command()
            c.tau_nm[:] = (0.0, 30.0)

            def applied():
                if "watchdog" in d.read().fault:
                    d.arm()  # host load held the heartbeat past the watchdog: arm again
                d.write(c)  # a live heartbeat while waiting
                return d.read().tau_nm[1] == pytest.approx(30.0)

            _wait_for(applied, what="30 N m applied")
            # the PC stalls: no heartbeat; the PLC keeps cycling and its watchdog trips
            _wait_for(lambda: "watchdog" in d.read().fault, what="the PLC watchdog")
            _wait_for(lambda: d.read().tau_nm[1] == 0.0, what="0 N m after the watchdog")
            for _ in range(50):  # a live heartbeat alone does not re-arm it (latched)
                d.write(c)
                assert d.read().tau_nm[1] == 0.0
            # an explicit re-enable: a falling edge the PLC has seen, then a rising one
            d.write(Command(enable=False))
            seq0 = int(d.read().seq)
            _wait_for(lambda: d.read().seq >= seq0 + 2, what="PLC cycles")

            def rearmed():
                d.write(c)  # with a live heartbeat
                return d.read().fault == ""

            _wait_for(rearmed, what="the watchdog re-armed")
    finally:
        _stop(p)


def test_full_pipeline_on_the_emulated_plc_then_connection_loss(ghent):
    # the PLC in lockstep with the PC (one cycle per command, none without) and the pipeline on
    # a fake clock: nothing here depends on this machine's timing, so the shipped limits hold
    from hopper_rt.core.clock import FakeClock
    from hopper_rt.runtime.pipeline import build_runtime

    p, port = _start_plc(clock="lockstep")
    try:
        with AdsDriver(tcp_port=port, timeout_ms=TIMEOUT_MS,
                   arm_timeout_s=30.0) as d:
            rt = build_runtime(ghent, d, clock=FakeClock(0), realtime=True)
            rt.start()
            stats = rt.run(duration_s=3.0)
            sup = rt.supervisor
            assert stats.ticks == 3000 and stats.overruns == 0
            assert not sup.latched, [f.as_dict() for f in sup.faults[:3]]
            assert d.missed_frames == 0 and d.out_of_order == 0
            _stop(p)  # the PLC goes away mid-run
            rt.run(duration_s=0.5)
            assert sup.latched and sup.first_fault.code.name == "DRIVER"
            assert "connection lost" in sup.first_fault.detail
    finally:
        _stop(p)


def test_hopper_run_rehearses_on_the_in_process_plc(tmp_path, hopper):
    # hopper run --driver ads --sim-plc: pyads's ADS server, the PLC program and the plant in
    # threads of the run's process, on an ephemeral port; real ADS/TCP on 127.0.0.1. In
    # lockstep and as fast as possible (this machine's timing is the benchmark's business)
    out = tmp_path / "ads"
    res = hopper("run", "--driver", "ads", "--sim-plc", "--plc-clock", "lockstep", "--fast",
                 "--ads-timeout-ms", TIMEOUT_MS, "--duration", "1.5", "--out", out, "--json",
                 timeout=120)
    assert res["ticks"] == 1500 and res["driver"] == "ads"
    assert not res["safety"]["latched"], res["safety"]
    log = read_log(out)
    assert len(log) == 1500
    seq = log.columns["seq"]
    assert np.all(np.diff(seq) == 1)  # one PLC cycle per tick
    assert np.isfinite(log.q[:, 0]).all()  # the emulated plant's rail height, logged as truth


def test_a_plc_that_is_not_there_ends_hopper_run_at_once(tmp_path):
    # before: the error was printed, then the log-writer process kept the command alive
    import socket

    with socket.socket() as s:  # a port nobody serves
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "noplc"
    r = subprocess.run([sys.executable, "-m", "hopper_rt.app.main", "run", "--driver", "ads",
                        "--ads-tcp-port", str(port), "--out", str(out)], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 2 and "hopper: error: ADS error" in r.stderr
    assert "Traceback" not in r.stderr and "leaked shared_memory" not in r.stderr
    assert not out.exists()  # no empty run folder either


def test_the_preflight_says_whether_this_machine_holds_1_khz(tmp_path):
    r = subprocess.run([sys.executable, "-m", "hopper_rt.app.main", "run", "--driver", "ads",
                        "--sim-plc", "--duration", "0.3", "--out", str(tmp_path / "pre"),
                        "--json"], capture_output=True, text=True, timeout=180)
    assert r.returncode in (0, 1), r.stderr  # 1: it tripped on this machine's load
    assert "hopper run: preflight: a 1 kHz loop" in r.stderr
    res = json.loads(r.stdout)
    assert isinstance(res["preflight"]["holds_1khz"], bool)
    assert ("CANNOT HOLD" in res["preflight"]["text"]) != res["preflight"]["holds_1khz"]
    assert (r.returncode == 1) == res["safety"]["latched"]
