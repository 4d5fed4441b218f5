"""The controller on legs it was not tuned on: the README's robustness table and figure.

Runs the robot file's controller (tuned on our rigid ground) at 1.1 / 1.3 / 1.5 m targets and on
the trajectory 1.1/1.5/1.3 m on

(a) our rigid ground (the tuning plant);
(b) our compliant foot over a range of stiffness and damping (spring-damper and Hunt-Crossley);
(c) the MuJoCo rig over its contact settings (time constant 2-10 ms, foot radius 2 and 20 mm),
    with the rig's sensors (17-bit encoders, velocity and torque noise, three switches);
(d) bounce of the contact switches (4 ms) and sensor noise on each engine;

and, for comparison, the controller with the thesis's contact handling (the switches are the
phase, no touchdown brake; the rows labelled "before") on MuJoCo. Every run starts standing,
lasts ``--duration`` seconds (24 s for the trajectory) with the torque clipped at the clutch's
270 N m (``--actuator-limits torque`` on ours), and is judged on the true hip height: NRMSE of
the apexes after the first two jumps, slips (knee contact, foot vibration, foot slip) and
collapse.

Usage::

    python tools/robustness_table.py --out docs/figures/robustness.png --json runs/robustness.json

prints the Markdown table (progress on stderr) and writes the figure; two worker processes.
``--only TEXT`` reruns the plants whose label contains TEXT (``trajectory``: the trajectory
runs) and merges them into the ``--json`` file; ``--replot JSON`` redraws from it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from hopper_rt.app.common import parse_trajectory
from hopper_rt.control.contact import ContactGains
from hopper_rt.core.mjcf import MujocoContact
from hopper_rt.core.sensors import SensorNoise, SwitchSettings
from hopper_rt.core.sim import SimOptions
from hopper_rt.drivers.mujoco import DEFAULT_NOISE
from hopper_rt.robots import load_robot
from hopper_rt.studies.scenario import run_jumping

TARGETS = (1.1, 1.3, 1.5)
TRAJECTORY = "1.1/1.5/1.3"
BOUNCE = SwitchSettings.rig(20.0, 0.004)
MASS_KG = 13.2  # for the damping ratios of the compliant foot


def _foot(k: float, zeta: float, model: str = "spring_damper", hc_lambda: float = 0.0
          ) -> dict[str, Any]:
    """Return a compliant foot: stiffness k, damping ratio zeta on the whole mass, shear k/2.

    The shear spring-damper has the damping ratio ``zeta`` too (1 for a Hunt-Crossley foot,
    whose normal damping is ``hc_lambda``).
    """
    c = 2.0 * zeta * math.sqrt(k * MASS_KG)
    c_shear = c / 2.0 if model == "spring_damper" else math.sqrt(k * MASS_KG)
    return {"ground": "compliant", "foot_model": model, "foot_stiffness_n_m": k,
            "foot_damping_n_s_m": c, "foot_hc_damping_s_m": hc_lambda,
            "shear_stiffness_n_m": k / 2.0, "shear_damping_n_s_m": c_shear}


def cases() -> list[dict[str, Any]]:
    """Return every row of the table: a group, a label, the plant settings."""
    out: list[dict[str, Any]] = []
    out.append({"group": "a", "label": "rigid (tuning plant)", "engine": "ours"})
    for k in (3e4, 1e5, 3e5, 1e6):
        for zeta in (0.3, 1.0):
            out.append({"group": "b", "label": f"spring-damper k {k:.0e} N/m, zeta {zeta}",
                        "engine": "ours", "contact": _foot(k, zeta)})
    for lam in (0.2, 1.0):
        out.append({"group": "b", "label": f"Hunt-Crossley k 2e5 N/m, lambda {lam} s/m",
                    "engine": "ours", "contact": _foot(2e5, 0.0, "hunt_crossley", lam)})
    for tc in (0.002, 0.004, 0.007, 0.010):
        for r in (0.002, 0.02):
            out.append({"group": "c", "label": f"MuJoCo {1e3 * tc:.0f} ms, foot {1e3 * r:.0f} mm",
                        "engine": "mujoco", "mj": {"time_constant_s": tc, "foot_radius_m": r}})
    out.append({"group": "d", "label": "rigid + bounce 4 ms + noise", "engine": "ours",
                "bounce": True, "noise": True})
    out.append({"group": "d", "label": "spring-damper 3e5, zeta 0.3 + bounce + noise",
                "engine": "ours", "contact": _foot(3e5, 0.3), "bounce": True, "noise": True})
    for tc in (0.002, 0.010):
        out.append({"group": "d", "label": f"MuJoCo {1e3 * tc:.0f} ms + bounce 4 ms",
                    "engine": "mujoco", "mj": {"time_constant_s": tc, "foot_radius_m": 0.01},
                    "bounce": True, "noise": True})
    for tc in (0.002, 0.010):
        out.append({"group": "before", "label": f"MuJoCo {1e3 * tc:.0f} ms, controller before",
                    "engine": "mujoco", "mj": {"time_constant_s": tc, "foot_radius_m": 0.01},
                    "before": True, "targets": (1.3,)})
    return out


def run_case(case: dict[str, Any], target: Any, duration_s: float) -> dict[str, Any]:
    """Run one case; returns the figures of the table."""
    rf = load_robot("ghent")
    robot, ctl = rf.robot, rf.controller
    contact = robot.contact
    if case.get("contact"):
        contact = dataclasses.replace(contact, **case["contact"])
    if case.get("bounce") and case["engine"] == "ours":
        contact = dataclasses.replace(contact, switches=BOUNCE)
    robot = dataclasses.replace(robot, contact=contact)
    if case.get("before"):
        ctl = dataclasses.replace(ctl, contact=ContactGains(mode="raw"),
                                  touchdown=dataclasses.replace(ctl.touchdown, brake=False))
    noise = DEFAULT_NOISE if case.get("noise") else SensorNoise()
    opts = SimOptions(actuator_limits="torque", noise=noise)
    mujoco: dict[str, Any] = {}
    if case["engine"] == "mujoco":
        mujoco = {"contact": MujocoContact(**case["mj"]),
                  "start_angle_rad": ctl.touchdown.start_angle_rad}
        if case.get("bounce"):
            mujoco["switches"] = BOUNCE
    tgt = parse_trajectory(target, duration_s) if isinstance(target, str) else target
    t0 = time.perf_counter()
    res = run_jumping(robot, ctl, duration_s=duration_s, options=opts, target=tgt,
                      limits=rf.safety.stage("ground"), engine=case["engine"], mujoco=mujoco)
    s = res.summary()
    return {"label": case["label"], "group": case["group"], "target": target,
            "nrmse": s["nrmse"], "jumps": s["jumps"], "slips": len(s["slips"]),
            "slip_kinds": sorted({x["kind"] for x in s["slips"]}), "failed": s["failed"],
            "apex_heights": s["apex_heights"], "wall_s": round(time.perf_counter() - t0, 1),
            "t": res.t[::10].tolist() if isinstance(target, str) else None,
            "y": res.q[::10, 0].tolist() if isinstance(target, str) else None,
            "tgt": res.target[::10].tolist() if isinstance(target, str) else None}


def _cell(r: dict[str, Any] | None) -> str:
    if r is None:
        return ""
    if r["failed"]:
        return f"**collapsed** ({r['jumps']} jumps)"
    nr = "n/a" if r["nrmse"] is None else f"{r['nrmse']:.3f}"
    slips = f"{r['slips']} slips" + (f" ({', '.join(r['slip_kinds'])})" if r["slips"] else "")
    return f"{nr} / {slips}"


def table(rows: list[dict[str, Any]]) -> str:
    """Return the Markdown table: a line per plant, NRMSE / slips per target and trajectory."""
    heads = [*(f"{t} m" for t in TARGETS), TRAJECTORY]
    by: dict[str, dict[str, dict[str, Any]]] = {}
    groups: dict[str, str] = {}
    for r in rows:
        by.setdefault(r["label"], {})[str(r["target"])] = r
        groups[r["label"]] = r["group"]
    lines = ["| | plant | " + " | ".join(heads) + " |",
             "|---|---|" + "---|" * len(heads)]
    for label, cells in by.items():
        vals = [_cell(cells.get(str(t))) for t in TARGETS] + [_cell(cells.get(TRAJECTORY))]
        lines.append(f"| ({groups[label]}) | {label} | " + " | ".join(vals) + " |")
    return "\n".join(lines)


def figure(rows: list[dict[str, Any]], path: Path) -> None:
    """Plot the NRMSE at 1.3 m per plant, and the trajectory runs' hip heights."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(13, 5), gridspec_kw={"width_ratios": [1, 1.3]})
    at13 = [r for r in rows if r["target"] == 1.3]
    labels = [r["label"] for r in at13]
    vals = [r["nrmse"] if (r["nrmse"] is not None and not r["failed"]) else 1.0 for r in at13]
    colors = {"a": "k", "b": "tab:blue", "c": "tab:orange", "d": "tab:green", "before": "tab:red"}
    ax1.barh(range(len(at13)), vals, color=[colors[r["group"]] for r in at13])
    ax1.set_yticks(range(len(at13)), labels, fontsize=7)
    ax1.invert_yaxis()
    ax1.axvline(0.10, color="gray", ls="--", lw=1, label="'done when' limit (MuJoCo)")
    ax1.set_xlim(0.0, 0.45)
    ax1.set_xlabel("NRMSE of the apexes after 2 jumps, 1.3 m target")
    ax1.legend(fontsize=7, loc="lower right")
    ax1.grid(alpha=0.3, axis="x")
    for r in rows:
        if r["target"] == TRAJECTORY and r.get("t"):
            ax2.plot(r["t"], r["y"], lw=0.8, label=r["label"])
            tgt_t, tgt = r["t"], r["tgt"]
    ax2.plot(tgt_t, tgt, "k--", lw=1.2, label="target apex")
    ax2.set_xlabel("t [s]")
    ax2.set_ylabel("hip height [m] (true)")
    ax2.set_title(f"trajectory {TRAJECTORY} m")
    ax2.legend(fontsize=7, loc="lower right")
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> int:
    """Run every case (two processes), print the table, write the figure and the JSON."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--duration", type=float, default=12.0, metavar="S")
    p.add_argument("--trajectory-duration", type=float, default=24.0, metavar="S")
    p.add_argument("--out", default="docs/figures/robustness.png")
    p.add_argument("--json", default=None, help="write all results here")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--replot", default=None, metavar="JSON",
                   help="only redraw the table and the figure from a --json file")
    p.add_argument("--only", default=None, metavar="TEXT",
                   help="run only the plants whose label contains TEXT (or the trajectories: "
                        "'trajectory') and merge them into the --json file's other results")
    args = p.parse_args()
    if args.replot:
        rows = json.loads(Path(args.replot).read_text())
        print(table(rows))
        figure(rows, Path(args.out))
        return 0
    jobs = []
    for case in cases():
        for target in case.get("targets", TARGETS):
            jobs.append((case, target, args.duration))
        if case["group"] in ("a", "d") or case["label"] in (
                "spring-damper k 3e+05 N/m, zeta 0.3", "MuJoCo 2 ms, foot 2 mm",
                "MuJoCo 10 ms, foot 20 mm"):
            jobs.append((case, TRAJECTORY, args.trajectory_duration))
    kept: list[dict[str, Any]] = []
    if args.only:
        def wanted(job: tuple[dict[str, Any], Any, float]) -> bool:
            if args.only == "trajectory":
                return job[1] == TRAJECTORY
            return args.only in job[0]["label"]

        jobs = [j for j in jobs if wanted(j)]
        if args.json and Path(args.json).exists():
            done = {(j[0]["label"], str(j[1])) for j in jobs}
            kept = [r for r in json.loads(Path(args.json).read_text())
                    if (r["label"], str(r["target"])) not in done]
    rows: list[dict[str, Any]] = []
    with ProcessPoolExecutor(args.workers) as pool:
        futures = [pool.submit(run_case, *job) for job in jobs]
        for i, fut in enumerate(futures):
            rows.append(fut.result())
            r = rows[-1]
            print(f"[{i + 1}/{len(jobs)}] {r['label']} @ {r['target']}: {_cell(r)} "
                  f"({r['wall_s']} s)", file=sys.stderr)
    order = {(c["label"], str(t)): i for i, (c, t, _) in enumerate(
        (c, t, 0) for c in cases() for t in (*c.get("targets", TARGETS), TRAJECTORY))}
    rows = sorted(kept + rows, key=lambda r: order.get((r["label"], str(r["target"])), 0))
    print(table(rows))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(rows))
    figure(rows, Path(args.out))
    ok = [r for r in rows if r["group"] == "c" and r["target"] == 1.3]
    worst = max((r["nrmse"] or math.inf) if not r["failed"] else math.inf for r in ok)
    print(f"\nMuJoCo 2-10 ms at 1.3 m: worst NRMSE {worst:.3f}, slips "
          f"{sum(r['slips'] for r in ok)}, collapses {sum(bool(r['failed']) for r in ok)}")
    print(f"figure: {args.out}")
    return 0


if __name__ == "__main__":
    np.seterr(all="ignore")
    raise SystemExit(main())
