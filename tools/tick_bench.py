"""The compiled core against the Python path: replay speed and tick compute, one run.

Each round runs the same replay (a 20 s log of the simulated rig, recorded as fast as possible)
in three child processes, in a rotating order so all see the same moments of a shared machine:
``fused`` (the compiled core with the fused C++ tick), ``compiled`` (the compiled core with the
Python tick, ``HOPPER_RT_TICK_PYTHON=1``) and ``python`` (``HOPPER_RT_PURE_PYTHON=1``).
Reported per path: the median over rounds of the replay's speed (ticks of 1 ms per second of
the runtime's wall time and of its CPU time) and of the CPU time per tick, and the ratios of
the paths to the Python one.

    python tools/tick_bench.py [--rounds 5] [--seconds 20] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CHILD = r"""
import json, sys, time
from pathlib import Path
from hopper_rt.core.compiled import status
from hopper_rt.robots import load_robot
from hopper_rt.runtime import loop
from hopper_rt.runtime.bench import bench_loop
from hopper_rt.runtime.replay import replay_log
folder, seconds = Path(sys.argv[1]), float(sys.argv[2])
rf = load_robot("ghent")
if not (folder / "in" / "meta.json").exists():
    bench_loop(rf, int(seconds * 1000), "spin", folder / "in", realtime=False)
timing = {}
run = loop.Runtime.run
def timed(self, *a, **k):
    w0, c0 = time.perf_counter(), time.thread_time()
    s = run(self, *a, **k)
    timing.update(wall=time.perf_counter() - w0, cpu=time.thread_time() - c0, ticks=s.ticks,
                  tick=s.tick)
    return s
loop.Runtime.run = timed
out = folder / ("out-" + sys.argv[3])
replay_log(folder / "in", rf, out=out, plot=False)
print(json.dumps({"path": status()["path"], "tick": timing.get("tick", ""), **timing}))
"""


PATHS = {"fused": {}, "compiled": {"HOPPER_RT_TICK_PYTHON": "1"},
         "python": {"HOPPER_RT_PURE_PYTHON": "1"}}
"""Each path's environment."""


def child(folder: Path, seconds: float, path: str) -> dict:
    """One replay in a fresh process on the chosen path."""
    env = {k: v for k, v in os.environ.items() if k not in ("HOPPER_RT_PURE_PYTHON",
                                                             "HOPPER_RT_TICK_PYTHON")}
    env.update(PATHS[path])
    out = subprocess.run([sys.executable, "-c", CHILD, str(folder), str(seconds), path],
                         env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> int:
    """Run the rounds and print the medians."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=20.0, help="length of the replayed log")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        child(folder, args.seconds, "python")  # records the input log
        names = list(PATHS)
        runs: dict[str, list[dict]] = {p: [] for p in names}
        for r in range(args.rounds):
            for path in names[r % 3:] + names[:r % 3]:
                res = child(folder, args.seconds, path)
                runs[path].append(res)
                print(f"round {r + 1}: {path} ({res['path']}, tick {res['tick']}): replay "
                      f"{res['ticks'] / 1e3 / res['wall']:.1f} x real time", file=sys.stderr)
    out: dict = {"rounds": args.rounds, "log_s": args.seconds, "shared_machine": True}
    for path, rs in runs.items():
        out[path] = {
            "core": rs[-1]["path"], "tick": rs[-1]["tick"],
            "replay_speedup_wall": round(statistics.median(r["ticks"] / 1e3 / r["wall"]
                                                           for r in rs), 1),
            "replay_speedup_cpu": round(statistics.median(r["ticks"] / 1e3 / r["cpu"]
                                                          for r in rs), 1),
            "us_per_tick_cpu": round(statistics.median(r["cpu"] / r["ticks"] * 1e6
                                                       for r in rs), 2)}
    for path in ("fused", "compiled"):
        out[f"ratio_cpu_{path}"] = round(out["python"]["us_per_tick_cpu"]
                                         / out[path]["us_per_tick_cpu"], 2)
    print(json.dumps(out, indent=1) if args.json else
          "\n".join(f"{k}: {v}" for k, v in out.items()))
    return 0


if __name__ == "__main__":
    t0 = time.perf_counter()
    rc = main()
    print(f"({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
    sys.exit(rc)
