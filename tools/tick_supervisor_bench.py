"""The supervisor's tick: the Python reference against its C++ twin, on one run's inputs.

Records a run of the simulated rig (``--seconds``, jumping, the Ghent leg's ground limits),
then per round:

- ``python_us``: :meth:`Supervisor.check` inside :meth:`Runtime.run`, replaying the log
  (``tools/tick_parts.py``'s timed parts; its timing wrapper's own cost subtracted). It is the
  supervisor's compiled form when built, else Python: ``supervisor_path`` says which;
- ``core_us``: ``SupervisorCore.check`` on the same log's rows (measurement and command), the
  rows looped in C++ (``SupervisorCore.bench``: what the fused tick pays, no Python).

CPU time of the thread per tick, medians of ``--rounds``; the ratio against the Python
reference of the same round. The machine may be shared: compare within a run only.

    python tools/tick_supervisor_bench.py [--seconds 10] [--rounds 5] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from tick_parts import parts_once

from hopper_rt.core import compiled
from hopper_rt.logs.store import read_log
from hopper_rt.robots import load_robot
from hopper_rt.runtime.bench import bench_loop
from hopper_rt.safety.supervisor import Supervisor


def rows(log) -> dict[str, np.ndarray]:
    """The supervisor's inputs of every tick of ``log``, as columns."""
    c = log.columns
    return {"t": np.ascontiguousarray(c["t_meas"], dtype=float),
            "q": np.column_stack((c["q_hip"], c["q_knee"])),
            "dq": np.column_stack((c["dq_hip"], c["dq_knee"])),
            "tau": np.column_stack((c["tau_hip"], c["tau_knee"])),
            "command": np.column_stack((c["tau_cmd_hip"], c["tau_cmd_knee"]))}


def round_once(rf, log, cols) -> dict[str, float]:
    """One round of both: us of CPU per tick."""
    parts = parts_once(log, rf)
    core = compiled.terms_core()[0].SupervisorCore(Supervisor(rf.safety.stage("ground")))
    t0 = time.thread_time()
    core.bench(cols["t"], cols["q"], cols["dq"], cols["tau"], cols["command"])
    alone = (time.thread_time() - t0) / len(cols["t"]) * 1e6
    return {"python_us": parts["supervisor"] - parts["wrapper"], "core_us": alone}


def main() -> int:
    """Record a run, time both, print the medians and the ratio."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="length of the run")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    mod, why = compiled.terms_core()
    if mod is None or not hasattr(mod, "SupervisorCore"):
        print(f"the compiled supervisor is not built: {why}", file=sys.stderr)
        return 1
    rf = load_robot("ghent")
    with tempfile.TemporaryDirectory() as tmp:
        bench_loop(rf, int(args.seconds * 1000), "spin", Path(tmp) / "in", realtime=False)
        log = read_log(Path(tmp) / "in")
    cols = rows(log)
    rounds = [round_once(rf, log, cols) for _ in range(args.rounds)]
    med = {k: round(statistics.median(r[k] for r in rounds), 3) for k in rounds[0]}
    ratio = {f"{k}_ratio": round(statistics.median(r[k] / r["python_us"] for r in rounds), 4)
             for k in ("core_us",)}
    compiled_now = "hopper_rt.safety.supervisor" in compiled.status()["compiled"]
    out = {"ticks": len(log), "rounds": args.rounds,
           "supervisor_path": "compiled" if compiled_now else "python",
           **med, **ratio, "shared_machine": True}
    print(json.dumps(out, indent=1) if args.json else
          "\n".join(f"{k}: {v}" for k, v in out.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
