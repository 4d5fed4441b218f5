"""Sweep throughput: points per minute, serial vs a local Dask cluster, in one run.

python tools/sweep_bench.py [--points 256] [--duration 3] [--json]

The local cluster's start-up (~5 s here) is in its figure. A point of 3 s costs ~0.09 s since the
simulated runs go in blocks of ticks: 256 points amortize the start-up, 64 did not (the cluster
came out at 0.92 of one process; at ~0.25 s a point, 64 had, and 16 had not).
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from hopper_rt.studies.sweep import run_sweep

SPEC = """
experiment = "sim"
robot = "ghent"
duration_s = {duration}
metrics = ["nrmse", "max_apex"]

[base]
actuator_limits = "torque"

[grid]
"controller.touchdown.zeta" = {zetas}
"""


def main() -> None:
    """Run the same sweep serially and on a local Dask cluster; print points per minute."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--points", type=int, default=256)
    p.add_argument("--duration", type=float, default=3.0)
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    zetas = [round(0.4 + 0.6 * i / max(args.points - 1, 1), 4) for i in range(args.points)]
    with tempfile.TemporaryDirectory() as d:
        spec = Path(d) / "spec.toml"
        spec.write_text(SPEC.format(duration=args.duration, zetas=zetas))
        serial = run_sweep(spec, Path(d) / "serial.parquet", serial=True)
        local = run_sweep(spec, Path(d) / "local.parquet")
    out = {"points": args.points, "sim_seconds_per_point": args.duration,
           "serial_points_per_minute": serial["points_per_minute"],
           "local_cluster_points_per_minute": local["points_per_minute"],
           "local_cluster_wall_s_incl_startup": local["wall_s"],
           "speedup": round(local["points_per_minute"] / serial["points_per_minute"], 2)}
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        print(f"{args.points} points x {args.duration} s simulated: serial "
              f"{out['serial_points_per_minute']} points/min, local cluster "
              f"{out['local_cluster_points_per_minute']} points/min (x{out['speedup']}, "
              f"cluster start-up included)")


if __name__ == "__main__":
    main()
