"""Driver round trip per tick (read + write), for each driver, on this machine.

Paced like the runtime: pinned to the runtime's CPU, one read + write per 1 ms deadline,
busy-waiting in between. The ADS driver talks to the emulated PLC (pyads test server, separate
process, 127.0.0.1; ``ads_in_process``: served from threads of this process, as ``hopper run
--sim-plc`` does); the CAN driver to simulated moteus servos on the python-can virtual bus
(a thread of this process). ``tcp_floor`` is the machine's own floor for any cross-process
exchange: two Python processes ping-ponging 64 bytes over TCP on 127.0.0.1, paced the same way.
Reports p50/p99 and the round trips longer than 1 ms and 2 ms per 10 000 (a PC tick that long
makes the PC miss PLC frames). Medians of one run.

    python tools/driver_bench.py [--ticks 5000] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import time

import numpy as np

from hopper_rt.core.types import Command
from hopper_rt.runtime.loop import MonotonicClock, next_slot, realtime_setup

PERIOD_NS = 1_000_000


def _stats(per_ns: np.ndarray) -> dict[str, float]:
    us = per_ns * 1e-3
    n = max(len(us), 1)
    return {"p50_us": round(float(np.median(us)), 1),
            "p99_us": round(float(np.percentile(us, 99)), 1),
            "max_us": round(float(us.max()), 1),
            "over_1ms_per_10k": round(1e4 * float((us > 1000).sum()) / n, 1),
            "over_2ms_per_10k": round(1e4 * float((us > 2000).sum()) / n, 1)}


def _paced(exchange, ticks: int) -> dict[str, float]:
    clock = MonotonicClock("spin")
    per = np.zeros(ticks)
    deadline = time.perf_counter_ns()
    for i in range(ticks):
        deadline, _ = next_slot(deadline, time.perf_counter_ns(), PERIOD_NS)
        clock.sleep_until(deadline)
        t0 = time.perf_counter_ns()
        exchange()
        per[i] = time.perf_counter_ns() - t0
    return _stats(per)


def _driver(drv, ticks: int) -> dict[str, float]:
    c = Command()

    def exchange() -> None:
        drv.read()
        drv.write(c)

    return _paced(exchange, ticks)


def _echo_server(port: int) -> None:
    """The peer of the TCP floor measurement (run as ``--echo PORT``)."""
    from hopper_rt.drivers.plc_emulator import keep_off_loop_cpu

    keep_off_loop_cpu()
    srv = socket.create_server(("127.0.0.1", port))
    print("ready", flush=True)
    conn, _ = srv.accept()
    conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    while data := conn.recv(4096):
        conn.sendall(data)


def _tcp_floor(ticks: int) -> dict[str, float]:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    peer = subprocess.Popen([sys.executable, __file__, "--echo", str(port)],
                            stdout=subprocess.PIPE, text=True)
    try:
        peer.stdout.readline()
        conn = socket.create_connection(("127.0.0.1", port))
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        payload = bytes(64)

        def exchange() -> None:
            conn.sendall(payload)
            conn.recv(4096)

        out = _paced(exchange, ticks)
        conn.close()
        return out
    finally:
        peer.kill()
        peer.wait()


def main() -> None:
    """Measure the round trips of each driver and print them (a table, or JSON with --json)."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ticks", type=int, default=5000)
    p.add_argument("--json", action="store_true")
    p.add_argument("--echo", type=int, default=None, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.echo is not None:
        _echo_server(args.echo)
        return
    realtime_setup()
    out = {"tcp_floor": _tcp_floor(args.ticks)}
    from hopper_rt.drivers.sim import SimDriver
    from hopper_rt.robots import load_robot

    rf = load_robot("ghent")
    with SimDriver(rf.robot) as d:
        out["sim"] = _driver(d, args.ticks)
    plc = subprocess.Popen([sys.executable, "-m", "hopper_rt.drivers.plc_emulator",
                            "--duration", "300"],
                           stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        plc.stdout.readline()
        from hopper_rt.drivers.ads import AdsDriver

        with AdsDriver() as d:
            d.arm()
            out["ads"] = _driver(d, args.ticks)
    finally:
        plc.kill()
        plc.wait()
    time.sleep(0.3)  # the ADS TCP port must be free again
    from hopper_rt.drivers.plc_emulator import EmulatedPlc

    emulated = EmulatedPlc("ghent").start()  # as hopper run --sim-plc: threads on this CPU
    try:
        with AdsDriver() as d:
            d.arm()
            out["ads_in_process"] = _driver(d, args.ticks)
    finally:
        emulated.stop()
    from hopper_rt.core.sim import SimOptions, Simulator
    from hopper_rt.drivers.can import CanDriver
    from hopper_rt.drivers.can_sim import SimServos

    drf = load_robot("dfki")
    sim = Simulator(drf.robot, SimOptions(clamped=True))
    sim.reset(np.array([0.5, 0.4, -0.8]))
    servos = SimServos({"interface": "virtual", "channel": "bench"}, sim).start()
    with CanDriver(interface="virtual", channel="bench", reply_timeout_s=0.005) as d:
        out["can"] = _driver(d, args.ticks)
    servos.stop()
    out["cpus"] = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        for k, v in out.items():
            if isinstance(v, dict):
                print(f"{k:>14}: round trip p50 {v['p50_us']} us, p99 {v['p99_us']} us, max "
                      f"{v['max_us']} us; > 1 ms {v['over_1ms_per_10k']} / 10k, > 2 ms "
                      f"{v['over_2ms_per_10k']} / 10k")


if __name__ == "__main__":
    main()
