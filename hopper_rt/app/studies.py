"""``hopper sim``, ``hopper experiment`` and ``hopper sweep``: studies on the simulated plant."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

from hopper_rt.app.common import (
    add_json_arg,
    add_output_args,
    add_robot_args,
    add_sim_args,
    emit,
    load_robot_args,
    out_folder,
    parse_trajectory,
    run_meta,
)
from hopper_rt.app.rig import add_mujoco_args
from hopper_rt.core.errors import UsageError

__all__ = ["add_commands"]

EXPERIMENTS = ("stiffness", "friction", "drop", "trampoline")


def _options(args: argparse.Namespace, **extra: Any) -> Any:
    """Build the SimOptions of --actuator-limits, --plant, --rail-friction and --added-mass."""
    from hopper_rt.core.sim import SimOptions

    return SimOptions(actuator_limits=args.actuator_limits, rail_friction_n_s_m=args.rail_friction,
                      extra_payload_kg=args.added_mass, plant=args.plant, **extra)


def _plant_note(args: argparse.Namespace, rf: Any) -> list[str]:
    """Return the summary line that says what ``--plant thesis`` changed (none for ours)."""
    if args.plant != "thesis":
        return []
    act = rf.robot.actuator
    return [f"  plant thesis     rotor inertia out of the dynamics; torque limit "
            f"{act.clutch_slip_torque_nm:g} N m - {act.inertia_kg_m2:g} kg m^2 qdd; no speed "
            "limit (the supervisor's velocity trip off)"]


def _strip(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _strip(v) for k, v in obj.items() if not k.startswith("_")}
    if isinstance(obj, list):
        return [_strip(v) for v in obj]
    return obj



def cmd_sim(args: argparse.Namespace) -> int:
    """Run ``hopper sim``: continuous jumping on the simulated plant, as fast as possible."""
    from hopper_rt.app.progress import Progress
    from hopper_rt.studies.scenario import run_jumping

    rf = load_robot_args(args)
    ctl = rf.controller
    if args.engine != "ours" and args.plant != "ours":
        raise UsageError(f"--plant {args.plant} is a plant of our simulator (--engine ours), "
                         f"not of --engine {args.engine}")
    if args.trajectory:
        target: Any = parse_trajectory(args.trajectory, args.duration)
    else:
        target = args.target if args.target is not None else ctl.target_height_m
    ground = "trampoline" if args.trampoline else args.ground
    from hopper_rt.core.sensors import SensorNoise, SwitchSettings
    from hopper_rt.drivers.mujoco import DEFAULT_NOISE as RIG_NOISE

    noise = {"rig": RIG_NOISE, "none": SensorNoise(), None: None}[args.noise]
    switches = (SwitchSettings.rig(args.switch_threshold, args.bounce)
                if args.bounce > 0.0 or args.switch_threshold > 0.0 else None)
    robot = rf.robot
    mujoco: dict[str, Any] = {}
    if args.engine == "mujoco":
        from hopper_rt.drivers.mujoco import contact_from_args

        mujoco = {"contact": contact_from_args(args), "timestep_s": args.mj_timestep,
                  "integrator": args.mj_integrator,
                  "start_angle_rad": ctl.touchdown.start_angle_rad}
        if noise is not None:
            mujoco["noise"] = noise
        if switches is not None:
            mujoco["switches"] = switches
    elif switches is not None:
        robot = dataclasses.replace(robot, contact=dataclasses.replace(robot.contact,
                                                                       switches=switches))
    opts = _options(args, seed=args.seed, ground=ground,
                    noise=noise if noise is not None else SensorNoise())
    with Progress("sim") as prog:
        res = run_jumping(robot, ctl, duration_s=args.duration, options=opts, target=target,
                          limits=rf.safety.stage("ground"), progress=prog, engine=args.engine,
                          mujoco=mujoco)
    folder = out_folder(args, "sim")
    meta = run_meta(rf, "sim", {"sim_options": dataclasses.asdict(opts), "command": sys.argv})
    res.save(folder, meta, title=f"hopper sim — {rf.robot.name}, limits {args.actuator_limits}"
             + (f", plant {args.plant}" if args.plant != "ours" else ""))
    summary = res.summary()
    summary.update({"target": args.trajectory or target, "actuator_limits": args.actuator_limits,
                    "engine": args.engine, "plant": args.plant,
                    "log": str(folder / "log.csv"), "plot": str(folder / "plot.png")})
    limits = (f"limits {args.actuator_limits}, plant {args.plant}" if args.engine == "ours"
              else f"torque clipped at {rf.robot.actuator.clutch_slip_torque_nm:g} N m")
    lines = [f"hopper sim: {rf.robot.name} on {args.engine}, target {summary['target']} m, "
             f"{limits}, {summary['duration_s']:.1f} s simulated",
             f"  jumps            {summary['jumps']}",
             "  apex heights [m] " + " ".join(f"{h:.3f}" for h in summary["apex_heights"]),
             f"  NRMSE            {summary['nrmse']} (after {summary['nrmse_skip_jumps']} jumps)",
             f"  slip events      {len(summary['slips'])}"
             + "".join(f"\n    t={s['t']:.3f} s {s['kind']}: {s['detail']}"
                       for s in summary["slips"][:5]),
             f"  peak GRF         {summary['peak_grf']:.0f} N",
             f"  clutch slips     {summary['clutch_slips']}",
             f"  simulator step   {summary['sim_core']}",
             f"  loop             {_loop_note(summary['loop'])}",
             *_plant_note(args, rf),
             f"  log              {summary['log']}",
             f"  plot             {summary['plot']}"]
    if res.failed:
        lines.append(f"  FAILED: {res.failed}")
    emit(args, summary, "\n".join(lines))
    return 0


def _loop_note(loop: str) -> str:
    """How ``hopper sim``'s run went: in blocks of ticks (one C++ call each) or tick by tick."""
    return ("blocks of ticks, each one C++ call (tick and simulator step)" if loop == "sim"
            else "tick by tick")


def _plot_xy(path: Path, xs: list[Any], series: dict[str, list[Any]], xlabel: str, ylabel: str,
             title: str, logx: bool = False) -> None:
    from hopper_rt.core.plots import plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for name, ys in series.items():
        pts = [(x, y) for x, y in zip(xs, ys, strict=False) if y is not None]
        if pts:
            ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-", label=name)
    if logx:
        ax.set_xscale("log")
    if not ax.lines:
        ax.text(0.5, 0.5, "no successful case", transform=ax.transAxes, ha="center")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    if ax.lines:
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def cmd_experiment(args: argparse.Namespace) -> int:
    """Run ``hopper experiment NAME``."""
    import numpy as np

    from hopper_rt.app.progress import Progress
    from hopper_rt.studies.experiments import (
        THESIS,
        drop_experiment,
        friction_experiment,
        stiffness_experiment,
        trampoline_experiment,
    )

    rf = load_robot_args(args)
    opts = _options(args)
    folder = out_folder(args, f"experiment-{args.name}")
    robot, ctl = rf.robot, rf.controller
    limits = rf.safety.stage("ground")  # every study runs through the supervisor
    lines: list[str] = _plant_note(args, rf)
    with Progress(f"experiment {args.name}") as prog:
        if args.name == "stiffness":
            res = stiffness_experiment(robot, ctl, opts, limits, progress=prog)
            th = THESIS["stiffness"]
            lines.append(f"impedance step 0.35 -> 0.8 m without damping "
                         f"(limits {args.actuator_limits}, plant {args.plant})")
            lines.append(f"  {'added kg':>8} {'stiffness':>10} {'k_bar':>7} {'NRMSE':>7}   thesis")
            thesis_rows = {r[0]: r for r in th["rows"]}
            for r in res["rows"]:
                t = thesis_rows.get(r["added_mass"])
                ts = f"{t[1]:>6} N/m  k_bar {t[2]}" if t else ""
                if r["success"]:
                    lines.append(f"  {r['added_mass']:>8.0f} {r['stiffness']:>10.0f} "
                                 f"{r['k_bar']:>7.2f} {r['nrmse']:>7.3f}   {ts}")
                else:
                    lines.append(f"  {r['added_mass']:>8.0f} {'fails':>10}")
            lines.append(f"  max added mass {res['max_added_mass']} kg, k_bar {res['k_bar']} "
                         f"(thesis: 50 kg, 2116 N/m, k_bar 14.25; k_bar = k l / (m g) with the "
                         f"leg's own mass m = {res['k_bar_mass_kg']:.2f} kg, as the thesis "
                         "computes it)")
            ok = [r for r in res["rows"] if r["success"]]
            _plot_xy(folder / "plot.png", [r["added_mass"] for r in ok],
                     {"ours": [r["k_bar"] for r in ok],
                      "thesis": [thesis_rows[r["added_mass"]][2] if r["added_mass"] in thesis_rows
                                 else None for r in ok]},
                     "added mass [kg]", "dimensionless stiffness k_bar", "Table 5.2")
            for r in ok:
                tr = r["_trace"]
                np.savetxt(folder / f"step_{int(r['added_mass'])}kg.csv",
                           np.column_stack((tr["t"], tr["y"], tr["y_des"])), delimiter=",",
                           header="t,y,y_des", comments="")
        elif args.name == "friction":
            res = friction_experiment(robot, ctl, opts, limits, progress=prog)
            lines.append(f"max continuous apex vs rail friction (target 3 m, limits "
                         f"{args.actuator_limits}, plant {args.plant})")
            lines.append(f"  {'b [N s/m]':>9} {'added kg':>8} {'apex [m]':>8} {'h_bar':>6} "
                         f"{'slips':>5}  thesis h_bar")
            for r in res["rows"]:
                lines.append(f"  {r['rail_friction']:>9.2f} {r['added_mass']:>8.0f} "
                             f"{r['max_apex']:>8.3f} {r['h_bar']:>6.2f} {r['slips']:>5}  "
                             f"{r['thesis_h_bar'] if r['thesis_h_bar'] is not None else ''}")
                r["_result"].save(folder / f"b{r['rail_friction']}_m{r['added_mass']:.0f}",
                                  {"experiment": "friction", "row": _strip(r)})
            fr = sorted({r["rail_friction"] for r in res["rows"]})
            _plot_xy(folder / "plot.png", fr,
                     {f"{m:.0f} kg added": [next(r["max_apex"] for r in res["rows"]
                                                 if r["rail_friction"] == b and
                                                 r["added_mass"] == m) for b in fr]
                      for m in sorted({r["added_mass"] for r in res["rows"]})},
                     "rail friction [N s/m]", "max continuous apex [m]", "Fig. 5.7")
        elif args.name == "drop":
            res = drop_experiment(robot, ctl, opts, limits, progress=prog)
            lines.append("maximum drop height with a controlled landing and jump (Table 5.3)")
            lines.append(f"  {'b [N s/m]':>9} {'added kg':>8} {'ours [m]':>9}  thesis [m]")
            for r in res["rows"]:
                th = "inf" if r["thesis_unbounded"] else r["thesis_max_drop_height"]
                ours = r["max_drop_height"]
                ours_s = (f">={ours}" if ours == r["tested_up_to"] else str(ours))
                lines.append(f"  {r['rail_friction']:>9.2f} {r['added_mass']:>8.0f} "
                             f"{ours_s:>9}  {th}")
        elif args.name == "trampoline":
            res = trampoline_experiment(robot, ctl, opts, limits, progress=prog)
            lines.append(f"max apex on a trampoline vs stiffness (rigid ground: "
                         f"{res['ground_max_apex']:.3f} m)")
            lines.append(f"  {'K [N/m]':>8} {'apex [m]':>8} {'improvement':>11}")
            for r in res["rows"]:
                lines.append(f"  {r['stiffness']:>8.0f} {r['max_apex']:>8.3f} "
                             f"{r['improvement_pct']:>10.1f}%")
            lines.append(f"  best: {res['best_stiffness']} N/m ({res['best_improvement_pct']}%)"
                         + (" - an optimum inside the range" if res["optimum_inside_range"]
                            else " - at the edge of the range"))
            _plot_xy(folder / "plot.png", [r["stiffness"] for r in res["rows"]],
                     {"improvement [%]": [r["improvement_pct"] for r in res["rows"]]},
                     "trampoline stiffness [N/m]", "improvement of max apex [%]", "Fig. 5.23",
                     logx=True)
        else:  # pragma: no cover - argparse choices
            raise UsageError(f"unknown experiment {args.name}")
    clean = _strip(res)
    clean["output"] = str(folder)
    clean["plant"] = args.plant
    clean["actuator_limits"] = args.actuator_limits
    (folder / "results.json").write_text(json.dumps(clean, indent=2, default=str))
    lines.append(f"  results in {folder}")
    emit(args, clean, "\n".join(lines))
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    """Run ``hopper sweep SPEC.toml`` or ``hopper sweep plot RESULTS.parquet``."""
    from hopper_rt.app.progress import Progress
    from hopper_rt.studies.sweep import load_spec, plot_results, run_sweep

    if args.spec == "plot":
        if not args.results or not args.x or not args.metric:
            raise UsageError("hopper sweep plot RESULTS.parquet --x PARAM [--y PARAM] "
                             "--metric METRIC")
        plot = plot_results(args.results, args.x, args.metric, args.y, args.output)
        emit(args, {"plot": str(plot), "results": args.results, "x": args.x, "y": args.y,
                    "metric": args.metric}, f"hopper sweep plot: wrote {plot}")
        return 0
    if args.results:
        raise UsageError(f"hopper sweep {args.spec}: unexpected argument {args.results!r} "
                         "(RESULTS.parquet is for 'hopper sweep plot'; --out sets where a "
                         "sweep writes)")
    load_spec(args.spec)  # a bad spec fails before anything is created
    out = args.out or str(Path("runs") / (Path(args.spec).stem + ".parquet"))
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    with Progress(f"sweep {Path(args.spec).name}") as prog:
        res = run_sweep(args.spec, out, scheduler=args.scheduler, workers=args.workers,
                        serial=args.serial, progress=prog)
    text = (f"hopper sweep {args.spec}: {res['points']} points ({res['resumed']} resumed, "
            f"{res['computed']} computed in {res['wall_s']} s, {res['points_per_minute']} "
            f"points/min)\n  results {res['results']}")
    emit(args, res, text)
    return 0


def add_commands(sub: Any) -> None:
    """Register ``hopper sim``, ``hopper experiment`` and ``hopper sweep``."""
    s = sub.add_parser("sim",
                       help="continuous jumping on the simulated plant (as fast as possible)")
    add_robot_args(s)
    add_sim_args(s)
    g = s.add_mutually_exclusive_group()
    g.add_argument("--target", type=float, default=None, metavar="M",
                   help="apex height [m] (default: the robot file's)")
    g.add_argument("--trajectory", default=None, metavar="H1/H2/...",
                   help="apex heights for equal thirds of the run, e.g. 1.1/1.5/1.3")
    s.add_argument("--duration", type=float, default=12.0, metavar="S",
                   help="simulated time [s] (default %(default)s)")
    s.add_argument("--trampoline", action="store_true", help="jump on the robot file's trampoline")
    s.add_argument("--ground", choices=("rigid", "compliant", "trampoline"), default=None,
                   help="our engine's ground model (default: the robot file's [contact])")
    s.add_argument("--engine", choices=("ours", "mujoco"), default="ours",
                   help="the plant: our simulator or the MuJoCo rig (the --mj-* options)")
    s.add_argument("--noise", choices=("rig", "none"), default=None,
                   help="sensor noise: rig = 17-bit encoders, 0.01 rad/s, 0.3 N m (default: "
                        "none on ours, rig on mujoco)")
    s.add_argument("--bounce", type=float, default=0.0, metavar="S",
                   help="contact switches bounce this long after each edge")
    s.add_argument("--switch-threshold", type=float, default=0.0, metavar="N",
                   help="the middle of the three switches closes at this force (0.75/1/1.25 x)")
    s.add_argument("--seed", type=int, default=0, help="seed of the sensor noise (default 0)")
    add_mujoco_args(s, sensors=False)
    add_output_args(s, "sim")
    s.set_defaults(func=cmd_sim)

    e = sub.add_parser("experiment", help="the thesis's simulation experiments (chapter 5)")
    e.add_argument("name", choices=EXPERIMENTS,
                   help="stiffness (Table 5.2), friction (Fig. 5.7), drop (Table 5.3), "
                        "trampoline (Fig. 5.23)")
    add_robot_args(e)
    add_sim_args(e)
    add_output_args(e, "experiment")
    e.set_defaults(func=cmd_experiment)

    sw = sub.add_parser("sweep", help="parameter studies on Dask (local cluster by default)")
    sw.add_argument("spec", help="SPEC.toml, or 'plot'")
    sw.add_argument("results", nargs="?", default=None, help="(plot) RESULTS.parquet")
    sw.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                    help="an existing Dask scheduler (default: a local cluster)")
    sw.add_argument("--workers", type=int, default=None,
                    help="local cluster size (default: one worker per core)")
    sw.add_argument("--serial", action="store_true", help="no Dask: one process")
    sw.add_argument("--out", default=None, metavar="RESULTS.parquet",
                    help="where the sweep writes (default runs/SPEC.parquet)")
    sw.add_argument("--x", default=None, metavar="PARAM", help="(plot) parameter on the x axis")
    sw.add_argument("--y", default=None, metavar="PARAM",
                    help="(plot) parameter on the y axis (a heat map; default a line plot)")
    sw.add_argument("--metric", default=None, help="(plot) the metric to show, e.g. nrmse")
    sw.add_argument("-o", "--output", default=None, metavar="FILE.png", help="(plot) PNG file")
    add_json_arg(sw)
    sw.set_defaults(func=cmd_sweep)
