"""Driver round trip per tick (read + write), for each driver, on this machine.

The ADS driver talks to the emulated PLC (pyads test server, separate process, 127.0.0.1); the
CAN driver to simulated moteus servos on the python-can virtual bus (a thread). Medians and
p99 of one run.

    python tools/driver_bench.py [--ticks 2000] [--json]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

import numpy as np

from hopper_rt.types import Command


def _measure(drv, ticks: int) -> dict[str, float]:
    c = Command()
    per = np.zeros(ticks)
    for i in range(ticks):
        t0 = time.perf_counter_ns()
        drv.read()
        drv.write(c)
        per[i] = time.perf_counter_ns() - t0
        time.sleep(0.0005)
    return {"p50_us": round(float(np.median(per)) * 1e-3, 1),
            "p99_us": round(float(np.percentile(per, 99)) * 1e-3, 1)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ticks", type=int, default=2000)
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    out = {}
    from drivers.sim import SimDriver
    from hopper_rt.robot import load_robot

    rf = load_robot("ghent")
    with SimDriver(rf.robot) as d:
        out["sim"] = _measure(d, args.ticks)
    plc = subprocess.Popen([sys.executable, "-m", "drivers.plc_emulator", "--duration", "120"],
                           stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        plc.stdout.readline()
        from drivers.ads import AdsDriver

        with AdsDriver() as d:
            d.arm()
            out["ads"] = _measure(d, args.ticks)
    finally:
        plc.kill()
        plc.wait()
    from drivers.can import CanDriver
    from drivers.can_sim import SimServos
    from hopper_rt.sim import SimOptions, Simulator

    drf = load_robot("dfki")
    sim = Simulator(drf.robot, SimOptions(clamped=True))
    sim.reset(np.array([0.5, 0.4, -0.8]))
    servos = SimServos({"interface": "virtual", "channel": "bench"}, sim).start()
    with CanDriver(interface="virtual", channel="bench", reply_timeout_s=0.005) as d:
        out["can"] = _measure(d, args.ticks)
    servos.stop()
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        for k, v in out.items():
            print(f"{k:>4}: round trip p50 {v['p50_us']} us, p99 {v['p99_us']} us")


if __name__ == "__main__":
    main()
