"""``hopper sweep``: parameter studies on Dask, locally by default, on a cluster when asked.

A spec (TOML) names the experiment, the base robot, a grid and/or a random sample over any
parameter by its path in the robot/controller file (``controller.touchdown.omega_rad_s``,
``effects.rail_viscous.b``, ``contact.trampoline_stiffness_n_m``) or a run option
(``added_mass``, ``rail_friction``, ``target``, ``actuator_limits``, ``plant``), seeds, and the
metrics.
Every point is an independent, deterministic task; workers need only the installed package.

Results are one Parquet table (a row per point: parameters, seed, metrics, runtime, software
version). Each finished point is written at once to ``RESULTS.parquet.parts/`` (atomic rename),
so a crash or Ctrl-C loses no finished point; re-running the same spec resumes (points are keyed
by a hash of the experiment, parameters, seed and the software version). The consolidated table
is rewritten at the end.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hopper_rt import __version__
from hopper_rt.core.errors import ModelFileError
from hopper_rt.core.names import ACTUATOR_LIMITS

__all__ = ["SweepSpec", "load_spec", "points", "run_point", "run_sweep", "plot_results"]

EXPERIMENTS = ("sim", "max_apex", "stiffness_step", "drop")
RUN_OPTIONS = ("added_mass", "rail_friction", "target", "actuator_limits", "start_height",
               "plant")
METRICS = ("nrmse", "max_apex", "mean_apex", "slips", "peak_grf", "jumps", "k_bar", "success")


@dataclass(frozen=True)
class SweepSpec:
    """A parsed sweep spec."""

    path: str
    experiment: str
    robot: str | None
    model: str | None
    duration_s: float
    metrics: tuple[str, ...]
    seeds: tuple[int, ...]
    base: dict[str, Any]
    grid: dict[str, list[Any]]
    random: dict[str, tuple[float, float]] = field(default_factory=dict)
    random_n: int = 0
    random_seed: int = 0


def load_spec(path: str | Path) -> SweepSpec:
    """Read and validate a spec (errors name the file and key)."""
    where = str(path)
    try:
        d = tomllib.loads(Path(path).read_text())
    except tomllib.TOMLDecodeError as err:
        raise ModelFileError(where, "<syntax>", str(err)) from err
    known = {"experiment", "robot", "model", "duration_s", "metrics", "seeds", "base", "grid",
             "random"}
    for k in d:
        if k not in known:
            raise ModelFileError(where, k, f"unknown key; valid keys are {sorted(known)}")
    exp = d.get("experiment")
    if exp not in EXPERIMENTS:
        raise ModelFileError(where, "experiment", f"{exp!r} is not one of {list(EXPERIMENTS)}")
    metrics = tuple(d.get("metrics", ["nrmse", "max_apex", "slips", "peak_grf"]))
    for m in metrics:
        if m not in METRICS:
            raise ModelFileError(where, "metrics", f"unknown metric {m!r}; known: {list(METRICS)}")
    if ("robot" in d) == ("model" in d):
        raise ModelFileError(where, "robot", "name the base robot: robot = NAME (a built-in "
                             "robot file) or model = FILE, one of the two")
    for table in ("base", "grid"):  # the run options the robot file does not check
        given = d.get(table, {}).get("actuator_limits", [])
        for value in given if isinstance(given, list) else [given]:
            if value not in ACTUATOR_LIMITS:
                raise ModelFileError(where, f"{table}.actuator_limits",
                                     f"{value!r} is not one of {list(ACTUATOR_LIMITS)}")
    grid = {k: list(v) if isinstance(v, list) else [v] for k, v in d.get("grid", {}).items()}
    rnd = dict(d.get("random", {}))
    n = int(rnd.pop("n", 0))
    rseed = int(rnd.pop("seed", 0))
    ranges = {}
    for k, v in rnd.items():
        if not (isinstance(v, list) and len(v) == 2):
            raise ModelFileError(where, f"random.{k}", "expected [low, high]")
        ranges[k] = (float(v[0]), float(v[1]))
    return SweepSpec(path=where, experiment=exp, robot=d.get("robot"), model=d.get("model"),
                     duration_s=float(d.get("duration_s", 6.0)), metrics=metrics,
                     seeds=tuple(int(s) for s in d.get("seeds", [0])), base=dict(d.get("base",
                                                                                        {})),
                     grid=grid, random=ranges, random_n=n, random_seed=rseed)


def points(spec: SweepSpec) -> list[dict[str, Any]]:
    """All points: the grid's product (times the random sample), times the seeds."""
    keys = list(spec.grid)
    combos = [dict(zip(keys, vals, strict=True)) for vals in itertools.product(
        *[spec.grid[k] for k in keys])] or [{}]
    if spec.random_n:
        rng = np.random.default_rng(spec.random_seed)
        sampled = [{k: float(rng.uniform(lo, hi)) for k, (lo, hi) in spec.random.items()}
                   for _ in range(spec.random_n)]
        combos = [{**c, **s} for c in combos for s in sampled]
    out = []
    for c in combos:
        for seed in spec.seeds:
            out.append({"params": {**spec.base, **c}, "seed": seed})
    return out


def point_key(spec: SweepSpec, point: dict[str, Any]) -> str:
    """Cache key: experiment, duration, robot, parameters, seed, software version."""
    blob = json.dumps({"e": spec.experiment, "d": spec.duration_s, "r": spec.robot,
                       "m": spec.model, "p": point["params"], "s": point["seed"],
                       "v": __version__}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def _apply(robot_file: Any, params: dict[str, Any]) -> tuple[Any, Any, dict[str, Any]]:
    """Robot and controller with ``params`` set (validated), and the run options."""
    from hopper_rt.control.config import ControllerConfig
    from hopper_rt.core.config import from_table, to_table
    from hopper_rt.core.robot import RobotConfig

    rt = to_table(robot_file.robot)
    ct = to_table(robot_file.controller)
    opts: dict[str, Any] = {}
    for path, value in params.items():
        if path in RUN_OPTIONS:
            opts[path] = value
            continue
        parts = path.split(".")
        if parts[0] == "controller":
            table, parts = ct, parts[1:]
        else:
            table = rt
            if parts[0] == "robot":
                parts = parts[1:]
        node = table
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = value
    tr = ct.get("trampoline", {})
    if tr.get("enabled") and "controller.trampoline.stiffness_n_m" not in params:
        # the trampoline controller knows the ground it jumps on
        tr["stiffness_n_m"] = rt["contact"]["trampoline_stiffness_n_m"]
        tr["height_m"] = rt["contact"]["trampoline_height_m"]
    robot = from_table(RobotConfig, rt, f"<sweep point {params}>")  # validates the effects
    ctl = from_table(ControllerConfig, ct, f"<sweep point {params}>", "controller")
    return robot, ctl, opts


def run_point(spec_path: str, point: dict[str, Any]) -> dict[str, Any]:
    """One point (runs on a worker): the metrics, the runtime and the software version."""
    from hopper_rt.core.names import DEFAULT_ACTUATOR_LIMITS, DEFAULT_PLANT
    from hopper_rt.core.sim import SimOptions
    from hopper_rt.robots import load_robot
    from hopper_rt.studies.experiments import impedance_step
    from hopper_rt.studies.scenario import run_jumping

    spec = load_spec(spec_path)
    rf = load_robot(name=spec.robot) if spec.model is None else load_robot(path=spec.model)
    robot, ctl, o = _apply(rf, point["params"])
    t0 = time.perf_counter()
    opts = SimOptions(actuator_limits=o.get("actuator_limits", DEFAULT_ACTUATOR_LIMITS),
                      seed=point["seed"],
                      extra_payload_kg=float(o.get("added_mass", 0.0)),
                      rail_friction_n_s_m=o.get("rail_friction"),
                      plant=o.get("plant", DEFAULT_PLANT))
    metrics: dict[str, Any] = {}
    if spec.experiment in ("sim", "max_apex", "drop"):
        res = run_jumping(robot, ctl, duration_s=spec.duration_s, options=opts,
                          limits=rf.safety.stage("ground"),
                          target=float(o.get("target", 3.0 if spec.experiment == "max_apex"
                                               else ctl.target_height_m)),
                          start_height_m=o.get("start_height"))
        ap = res.apex_heights
        metrics = {"nrmse": res.nrmse(), "max_apex": float(np.median(ap[2:]) if len(ap) > 3
                                                            else (ap.max() if len(ap) else 0)),
                   "mean_apex": float(ap.mean()) if len(ap) else 0.0,
                   "slips": len(res.slips), "peak_grf": res.peak_grf, "jumps": len(ap),
                   "success": bool(not res.slips and not res.failed and len(ap) > 0)}
    elif spec.experiment == "stiffness_step":
        r = impedance_step(robot, ctl, added_mass_kg=float(o.get("added_mass", 0.0)),
                           stiffness=float(point["params"].get("stiffness", 1000.0)),
                           options=SimOptions(actuator_limits=opts.actuator_limits,
                                              plant=opts.plant),
                           limits=rf.safety.stage("ground"))
        k = float(point["params"].get("stiffness", 1000.0))
        metrics = {"nrmse": r["nrmse"], "success": r["success"], "slips": r["slips"],
                   "k_bar": k * robot.leg_length_m / (robot.total_mass_kg * robot.gravity_m_s2)}
    out = {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
           for k, v in metrics.items() if k in spec.metrics}
    out["runtime_s"] = time.perf_counter() - t0
    out["software"] = __version__
    return out


def _row(spec: SweepSpec, point: dict[str, Any], metrics: dict[str, Any]) -> dict[str, Any]:
    row: dict[str, Any] = {"key": point_key(spec, point), "seed": point["seed"]}
    for k, v in point["params"].items():
        row[f"param.{k}"] = v
    for k, v in metrics.items():
        row[k] = v
    return row


def _write_part(parts: Path, row: dict[str, Any]) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    parts.mkdir(parents=True, exist_ok=True)
    tmp = parts / f".{row['key']}.tmp"
    pq.write_table(pa.Table.from_pylist([row]), tmp)
    os.replace(tmp, parts / f"{row['key']}.parquet")


def _done_keys(parts: Path) -> set[str]:
    if not parts.exists():
        return set()
    return {p.stem for p in parts.glob("*.parquet")}


def _consolidate(parts: Path, out: Path) -> int:
    import pyarrow as pa
    import pyarrow.parquet as pq

    rows = []
    for p in sorted(parts.glob("*.parquet")):
        rows.extend(pq.read_table(p).to_pylist())
    if rows:
        tmp = out.with_suffix(".tmp")
        pq.write_table(pa.Table.from_pylist(rows), tmp)
        os.replace(tmp, out)
    return len(rows)


def run_sweep(spec_path: str | Path, out: str | Path, *, scheduler: str | None = None,
              workers: int | None = None, serial: bool = False, progress: Any = None
              ) -> dict[str, Any]:
    """Run (or resume) a sweep; returns counts and timing."""
    spec = load_spec(spec_path)
    out = Path(out)
    parts = out.with_name(out.name + ".parts")
    todo = [p for p in points(spec) if point_key(spec, p) not in _done_keys(parts)]
    total = len(points(spec))
    done0 = total - len(todo)
    t0 = time.perf_counter()
    finished = 0
    if serial:
        for p in todo:
            _write_part(parts, _row(spec, p, run_point(str(spec_path), p)))
            finished += 1
            if progress:
                progress((done0 + finished) / total)
    elif todo:
        from dask.distributed import Client, LocalCluster, as_completed

        cluster = None
        if scheduler:
            client = Client(scheduler, timeout=30)
        else:
            n = workers or os.cpu_count() or 1
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                   dashboard_address=":0", silence_logs=40)
            client = Client(cluster)
        try:
            futures = {client.submit(run_point, str(spec_path), p, pure=False, retries=3): p
                       for p in todo}
            for fut in as_completed(futures):
                p = futures[fut]
                _write_part(parts, _row(spec, p, fut.result()))
                finished += 1
                if progress:
                    progress((done0 + finished) / total)
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    wall = time.perf_counter() - t0
    n_rows = _consolidate(parts, out)
    return {"points": total, "resumed": done0, "computed": finished, "rows": n_rows,
            "wall_s": round(wall, 2),
            "points_per_minute": round(60.0 * finished / wall, 2) if finished else None,
            "results": str(out)}


def plot_results(results: str | Path, x: str, metric: str, y: str | None = None,
                 out: str | Path | None = None) -> Path:
    """A line plot of ``metric`` over ``x`` or a heat map over ``x`` and ``y`` (PNG)."""
    import pyarrow.parquet as pq

    from hopper_rt.core.plots import plt

    rows = pq.read_table(results).to_pylist()

    def col(key: str) -> str:
        return key if key in rows[0] else f"param.{key}"

    xs, ms = col(x), metric
    fig, ax = plt.subplots(figsize=(7, 4.5))
    if y is None:
        groups: dict[Any, list[float]] = {}
        for r in rows:
            if r.get(ms) is not None:
                groups.setdefault(r[xs], []).append(float(r[ms]))
        keys = sorted(groups)
        ax.plot(keys, [np.mean(groups[k]) for k in keys], "o-")
        ax.set_xlabel(x)
        ax.set_ylabel(metric)
    else:
        ys = col(y)
        xv = sorted({r[xs] for r in rows})
        yv = sorted({r[ys] for r in rows})
        H = np.full((len(yv), len(xv)), np.nan)
        for r in rows:
            if r.get(ms) is not None:
                H[yv.index(r[ys]), xv.index(r[xs])] = float(r[ms])
        im = ax.imshow(H, origin="lower", aspect="auto", cmap="viridis")
        ax.set_xticks(range(len(xv)), [f"{v:g}" if isinstance(v, float) else v for v in xv])
        ax.set_yticks(range(len(yv)), [f"{v:g}" if isinstance(v, float) else v for v in yv])
        for i in range(len(yv)):
            for j in range(len(xv)):
                if np.isfinite(H[i, j]):
                    ax.text(j, i, f"{H[i, j]:.3g}", ha="center", va="center", color="w",
                            fontsize=8)
        fig.colorbar(im, ax=ax, label=metric)
        ax.set_xlabel(x)
        ax.set_ylabel(y)
    ax.set_title(f"{metric} ({Path(results).name})")
    fig.tight_layout()
    target = Path(out) if out else Path(results).with_suffix(f".{metric}.png")
    fig.savefig(target, dpi=110)
    plt.close(fig)
    return target
