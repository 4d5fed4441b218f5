"""How long ``hopper diagnose`` takes on two 40 s logs, on one core.

    python tools/diagnose_bench.py                       # MuJoCo logs (Coulomb + payload hidden)
    python tools/diagnose_bench.py HANG.csv SQUAT.csv    # your logs
    python tools/diagnose_bench.py --repeat 5 --json

The process pins itself to one CPU. Each round times the analysis in phases (read the CSVs,
prepare, residual equations, the subset search) and the report's figures, and a fixed *peer*
workload (20 000 Pinocchio inverse-dynamics calls and a 400 x 400 matrix product, repeated) in
the same process, so a figure can be read as a ratio to the peer when the machine is shared:
a busy machine slows both. Medians over the rounds are reported; the target is 10 s for the
whole diagnosis (everything ``hopper diagnose`` does without writing the report).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

TARGET_S = 10.0


def _peer() -> float:
    import numpy as np

    from hopper_rt.core.model import HopperModel
    from hopper_rt.robots import load_robot

    model = HopperModel(load_robot("ghent").robot)
    rng = np.random.default_rng(0)
    q, v, a = rng.normal(size=(3, 3))
    m = rng.normal(size=(400, 400))
    t0 = time.perf_counter()
    for _ in range(20_000):
        model.inverse_dynamics(q, v, a)
    for _ in range(20):
        m = m @ m
        m /= np.linalg.norm(m)
    return time.perf_counter() - t0


def _logs(args: argparse.Namespace, folder: Path) -> list[str]:
    if args.logs:
        return list(args.logs)
    from hopper_rt.calib.validation import VALIDATION, generate
    from hopper_rt.robots import load_robot

    case = next(c for c in VALIDATION if c.name == "coulomb+payload")
    rf = load_robot("ghent")
    print(f"generating the MuJoCo case '{case.name}' (2 x {case.seconds:g} s) ...",
          file=sys.stderr)
    return [str(p) for p in generate(case, rf.robot, rf.controller, folder,
                                     limits=rf.safety.stage("ground"))]


def _round(paths: list[str]) -> dict[str, float]:
    from hopper_rt.calib.data import prepare
    from hopper_rt.calib.diagnose import diagnose
    from hopper_rt.calib.report import before_after_figure, floor_figure, residual_figures
    from hopper_rt.calib.residual import build_equations
    from hopper_rt.core.model import HopperModel
    from hopper_rt.logs.store import read_log
    from hopper_rt.robots import load_robot

    out: dict[str, float] = {}
    t0 = time.perf_counter()
    model = HopperModel(load_robot("ghent").robot)
    logs = [read_log(p) for p in paths]
    t1 = time.perf_counter()
    segs = [prepare(lg, model) for lg in logs]
    t2 = time.perf_counter()
    eq = build_equations(segs, model)
    t3 = time.perf_counter()
    d = diagnose(eq, model)
    t4 = time.perf_counter()
    residual_figures(eq, eq.r, model)
    residual_figures(eq, d.final_residual, model, only=("time", "velocity"))
    before_after_figure(eq, eq.r, d.final_residual, d.floor)
    floor_figure(d.steps, d.floor, 1.5)
    t5 = time.perf_counter()
    out.update(read_s=t1 - t0, prepare_s=t2 - t1, equations_s=t3 - t2, search_s=t4 - t3,
               diagnosis_s=t4 - t0, report_figures_s=t5 - t4)
    out["sets_searched"] = float(d.statistics["sets_searched"])
    return out


def main(argv: list[str] | None = None) -> int:
    """Command line."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("logs", nargs="*", metavar="LOG", help="two logs (default: MuJoCo ones)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--cpu", type=int, default=None, help="CPU to pin to (default: the last)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    cpu = args.cpu if args.cpu is not None else max(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpu})
    with tempfile.TemporaryDirectory() as tmp:
        paths = _logs(args, Path(tmp))
        _round(paths)  # warm-up: imports, first Pinocchio calls, matplotlib
        rounds, peers = [], []
        for i in range(args.repeat):
            peers.append(_peer())
            rounds.append(_round(paths))
            print(f"round {i + 1}/{args.repeat}: diagnosis {rounds[-1]['diagnosis_s']:.2f} s, "
                  f"peer {peers[-1]:.2f} s", file=sys.stderr)
    med: dict[str, Any] = {k: statistics.median(r[k] for r in rounds) for k in rounds[0]}
    med["peer_s"] = statistics.median(peers)
    med["diagnosis_per_peer"] = med["diagnosis_s"] / med["peer_s"]
    med["target_s"] = TARGET_S
    med["met"] = med["diagnosis_s"] <= TARGET_S
    med["cpu"] = cpu
    med["logs"] = paths if args.logs else ["MuJoCo coulomb+payload (generated)"]
    if args.json:
        print(json.dumps(med, indent=2))
    else:
        print(f"diagnosis of {len(paths)} logs on CPU {cpu}, median of {args.repeat}: "
              f"{med['diagnosis_s']:.2f} s (target {TARGET_S:g} s: "
              f"{'met' if med['met'] else 'NOT met'}) = {med['diagnosis_per_peer']:.2f} x the "
              f"peer ({med['peer_s']:.2f} s)")
        print(f"  read {med['read_s']:.2f} s, prepare {med['prepare_s']:.2f} s, equations "
              f"{med['equations_s']:.2f} s, search {med['search_s']:.2f} s "
              f"({med['sets_searched']:.0f} sets); report figures {med['report_figures_s']:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
