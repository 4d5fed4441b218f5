"""``hopper compare | diagnose | rail-friction | synth``: the model against measurements."""

from __future__ import annotations

import argparse
import json
from typing import Any

from hopper_rt.app.common import add_json_arg, add_output_args, add_robot_args
from hopper_rt.core.errors import CalibrationError, UsageError

__all__ = ["add_commands"]


def _prepare(rf: Any, logs: list[str], prog: Any = None, span: tuple[float, float] = (0, 1)
             ) -> tuple[Any, list[Any]]:
    """Build the model of ``rf`` and prepare the logs for it (filtered derivatives, phases)."""
    from hopper_rt.calib.data import prepare
    from hopper_rt.core.model import HopperModel
    from hopper_rt.logs.store import read_log

    model = HopperModel(rf.robot)
    segments = []
    for i, path in enumerate(logs):
        segments.append(prepare(read_log(path), model))
        if prog is not None:
            prog(span[0] + (span[1] - span[0]) * (i + 1) / len(logs), f"read {path}")
    return model, segments


def _load(args: argparse.Namespace) -> tuple[Any, Any, list[Any]]:
    from hopper_rt.app.common import load_robot_args

    rf = load_robot_args(args)
    model, segments = _prepare(rf, args.logs)
    return rf, model, segments


def _resim_figure(resims: list[dict[str, Any]]) -> str:
    from hopper_rt.calib.report import png
    from hopper_rt.core.plots import plt

    fig, axes = plt.subplots(2, 1, figsize=(11, 4.5), sharex=True)
    for r in resims:
        for j, nm in enumerate(("hip", "knee")):
            axes[j].plot(r["_t"], r["_meas"][:, j], color="k", lw=1, label="measured")
            axes[j].plot(r["_t"], r["_sim"][:, j], color="tab:orange", lw=1, ls="--",
                         label="re-simulated (logged torques, 0.5 s windows)")
            axes[j].set_ylabel(f"{nm} angle [rad]")
    axes[0].legend(fontsize=7)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle("forward re-simulation vs measurement (thesis Fig. 6.9)")
    fig.tight_layout()
    return png(fig)


def _fall(before: dict[str, float], after: dict[str, float]) -> dict[str, dict[str, float]]:
    """Per equation: the RMS before and after and the fall [%] (positive: the error fell)."""
    out = {}
    for nm, b in before.items():
        if nm in after:
            a = after[nm]
            out[nm] = {"before": b, "after": a,
                       "fall_pct": round(100.0 * (1.0 - a / b), 2) if b > 0 else 0.0}
    return out


def cmd_compare(args: argparse.Namespace) -> int:
    """Run ``hopper compare LOG... [--against OLD.toml]``."""
    from hopper_rt.app.common import emit, load_robot_args, load_robot_named, out_folder
    from hopper_rt.app.progress import Progress
    from hopper_rt.calib.compare import compare, resimulate
    from hopper_rt.calib.report import comparison_heatmap, residual_figures, write_report

    rf = load_robot_args(args)
    old = load_robot_named(args.against, "--against") if args.against else None
    with Progress("compare") as prog:
        model, segments = _prepare(rf, args.logs, prog, (0.0, 0.3))
        res, eq = compare(segments, model)
        prog(0.4, "residual")
        before = None
        if old is not None:
            old_model, old_segments = _prepare(old, args.logs, prog, (0.4, 0.6))
            before, eq_before = compare(old_segments, old_model)
            res["against"] = {"model": old.path, **before}
            res["fall"] = {"residual_rms": _fall(before["residual_rms"], res["residual_rms"]),
                           "by_phase": {ph: _fall(d, res["by_phase"].get(ph, {}))
                                        for ph, d in before["by_phase"].items()}}
        prog(0.65, "re-simulation")
        resims = [r for r in (resimulate(p, rf.robot) for p in args.logs) if r is not None]
        if resims:
            res["resimulation"] = [{"log": p, "window_s": r["window_s"], "rms_rad": r["rms_rad"]}
                                   for p, r in zip(args.logs, resims, strict=False)]
        prog(0.8, "report")
        folder = out_folder(args, "compare")
        figs: dict[str, str] = {}
        if old is not None:
            figs["before and after"] = comparison_heatmap(
                eq_before, eq_before.r, eq, eq.r,
                labels=(f"before: {old.path}", f"after: {rf.path}"))
        figs.update(residual_figures(eq, eq.r, model))
        if resims:
            figs["resimulation"] = _resim_figure(resims)
        report = write_report(folder / "report.html", f"hopper compare — {rf.robot.name}",
                              res, figs, notes=[f"logs: {', '.join(args.logs)}",
                                                f"model: {rf.path}"]
                              + ([f"against: {old.path}"] if old is not None else []))
        prog(1.0)
    res["report"] = str(report)
    (folder / "compare.json").write_text(json.dumps(res, indent=2))
    lines = [f"hopper compare: {len(args.logs)} log(s) against {rf.robot.name} ({rf.path})"]
    if old is not None:
        lines.append(f"  {'equation':<13} {'before':>9} {'after':>9} {'fall':>7}   RMS [N m]; "
                     f"before = {old.path}")
        for nm, f in res["fall"]["residual_rms"].items():
            lines.append(f"  {nm:<13} {f['before']:>9.4f} {f['after']:>9.4f} "
                         f"{f['fall_pct']:>6.1f}%")
        lines.append("  by phase (before -> after): " + "; ".join(
            f"{ph}: " + ", ".join(f"{k} {v['before']:.3f} -> {v['after']:.3f}"
                                  for k, v in d.items())
            for ph, d in res["fall"]["by_phase"].items()))
    else:
        lines.append(f"  {'equation':<13} {'RMS [N m]':>10} {'NRMSE':>8} {'floor':>8} "
                     f"{'x floor':>8}")
        for nm, v in res["residual_rms"].items():
            lines.append(f"  {nm:<13} {v:>10.4f} {res['nrmse'][nm]:>8.4f} "
                         f"{res['noise_floor'][nm]:>8.4f} {res['residual_vs_floor'][nm]:>8.2f}")
        lines.append("  by phase: " + "; ".join(f"{p}: " + ", ".join(f"{k} {v:.3f}"
                                                                      for k, v in d.items())
                                                 for p, d in res["by_phase"].items()))
    for r in res.get("resimulation", []):
        lines.append(f"  re-simulation {r['log']}: RMS hip {r['rms_rad']['hip']:.4f} rad, "
                     f"knee {r['rms_rad']['knee']:.4f} rad")
    lines.append(f"  report: {report}")
    emit(args, res, "\n".join(lines))
    return 0


def cmd_diagnose(args: argparse.Namespace) -> int:
    """Run ``hopper diagnose LOG... [--write-model OUT.toml]``."""
    from hopper_rt.app.common import emit, load_robot_args, out_folder
    from hopper_rt.app.progress import Progress
    from hopper_rt.calib.diagnose import diagnose
    from hopper_rt.calib.modelfile import write_model
    from hopper_rt.calib.report import (
        before_after_figure,
        floor_figure,
        residual_figures,
        staircase_figure,
        write_figures,
        write_report,
    )
    from hopper_rt.calib.residual import build_equations

    rf = load_robot_args(args)
    with Progress("diagnose") as prog:
        model, segments = _prepare(rf, args.logs, prog, (0.0, 0.25))
        eq = build_equations(segments, model)
        prog(0.3, "fitting the candidate effects")
        d = diagnose(eq, model)
        prog(0.8, "report")
        res = d.as_json()
        if args.write_model:
            out = write_model(rf, d.corrected_effects, args.write_model,
                              note=f"corrected by hopper diagnose from {', '.join(args.logs)}",
                              contact=d.corrected_contact)
            res["written_model"] = str(out)
        folder = out_folder(args, "diagnose")
        figs = {"before and after (one colour scale)": before_after_figure(eq, eq.r,
                                                                           d.final_residual,
                                                                           d.floor),
                "residual against the noise floor": floor_figure(
                    d.steps, d.floor, d.statistics["floor_tolerance"]),
                "staircase": staircase_figure(d.steps)}
        figs.update({f"before: {k}": v for k, v in residual_figures(eq, eq.r, model).items()})
        figs.update({f"after: {k}": v for k, v in residual_figures(
            eq, d.final_residual, model, only=("time", "velocity", "heatmap")).items()})
        report = write_report(folder / "report.html", f"hopper diagnose — {rf.robot.name}", {
            "verdict": d.verdict_text,
            "missing (in order added)": [c.effect for c in d.missing],
            "residual before": res["residual_before"], "residual after": res["residual_after"],
            "noise floor": res["noise_floor"], "sensor noise (from each log)": res["noise"],
            "contact (fitted with every set)": res["contact"],
            "candidates": [{k: v for k, v in c.items() if k in (
                "effect", "variant", "params", "improvement", "t_stat", "floor_fraction",
                "added", "reason")} for c in res["candidates"]],
            "indistinguishable": res["indistinguishable"], "where the residual sits": res["where"],
            "method": d.method}, figs)
        prog(1.0)
    res["report"] = str(report)
    res["figures"] = write_figures(folder / "figures", figs)
    (folder / "diagnose.json").write_text(json.dumps(res, indent=2))
    lines = d.summary()
    lines.insert(1, f"  hopper diagnose: {len(args.logs)} log(s), model {rf.robot.name} "
                    f"({rf.path})")
    if args.write_model:
        lines.append(f"  corrected model: {res['written_model']}")
    lines.append(f"  report: {report}")
    emit(args, res, "\n".join(lines))
    return 0


def cmd_rail_friction(args: argparse.Namespace) -> int:
    """Run ``hopper rail-friction LOG``: the thesis's power balance next to the identification."""
    from hopper_rt.app.common import emit
    from hopper_rt.calib.compare import RAIL_SPEED_MIN_M_S, rail_friction
    from hopper_rt.calib.diagnose import diagnose
    from hopper_rt.calib.residual import build_equations

    rf, model, segments = _load(args)
    seg = segments[0]
    if seg.kind != "stance" or not seg.has_rail:
        raise CalibrationError(
            f"{args.logs[0]}: the power balance needs a stance log (foot on the ground the whole "
            f"time, the hip moving up and down); this is a {seg.kind} log. Record slow squats "
            "on the ground (thesis 6.1.4), or rehearse with hopper synth --experiment squat")
    base = rail_friction(seg, model)
    eq = build_equations(segments, model)
    d = diagnose(eq, model, candidates=["rail_viscous"], min_improvement=-1.0, min_t=0.0,
                 max_effects=1)
    ident = d.missing[0].params["b"] if d.missing else None
    res: dict[str, Any] = {
        "thesis_power_balance_n_s_m": round(base["thesis_power_balance"], 4),
        "thesis_power_balance_median_n_s_m": round(base["thesis_power_balance_median"], 4),
        "identified_n_s_m": None if ident is None else round(ident, 4),
        "model_n_s_m": rf.robot.effects.viscous_damping()[0],
        "thesis_standard_error_n_s_m": round(base["standard_error"], 4),
        "rail_speed_rms_m_s": round(base["rail_speed_rms"], 4),
        "slow_fraction": round(base["slow_fraction"], 4),
        "well_conditioned": base["well_conditioned"],
        "joint_viscous_n_m_s_rad": base["joint_viscous"],
        "armature_kg_m2": base["armature"],
    }
    lines = [
        f"hopper rail-friction: {args.logs[0]}",
        f"  thesis power balance (6.1.4) mean   {res['thesis_power_balance_n_s_m']} N s/m"
        f" (median {res['thesis_power_balance_median_n_s_m']}, standard error "
        f"{res['thesis_standard_error_n_s_m']}; joint friction "
        f"{', '.join(f'{k} {v:g}' for k, v in base['joint_viscous'].items())} N m s/rad and "
        f"actuator inertia {', '.join(f'{k} {v:g}' for k, v in base['armature'].items())} "
        f"kg m^2 from {rf.path})",
        f"  identification (null-space residual) {res['identified_n_s_m']} N s/m "
        f"(the model file has {res['model_n_s_m']})"]
    if not base["well_conditioned"]:
        res["warning"] = (
            f"the power balance is ill-conditioned on this log: it divides by the hip speed "
            f"squared, and {100 * base['slow_fraction']:.0f} % of the samples move slower than "
            f"{RAIL_SPEED_MIN_M_S:g} m/s (RMS {base['rail_speed_rms']:.3f} m/s), so its mean "
            f"changes by {base['standard_error']:.3g} N s/m (standard error over 10 parts of "
            "the log) and is not an estimate. It needs a stance log with long, steady vertical "
            "strokes of the hip (well above that speed, few reversals), as in the thesis's "
            "extension-squat test; the identification line does not divide by the speed and "
            "is the figure to use")
        lines.append(f"  WARNING: {res['warning']}")
    emit(args, res, "\n".join(lines))
    return 0


def cmd_synth(args: argparse.Namespace) -> int:
    """Run ``hopper synth --effect NAME:k=v,... --experiment E --seconds S --seed N -o FILE``."""
    from hopper_rt.app.common import emit, load_robot_args
    from hopper_rt.app.progress import Progress
    from hopper_rt.calib.synth import parse_effect_spec, synthesize, write_synth

    rf = load_robot_args(args)
    hidden: dict[str, dict[str, float]] = {}
    for spec in args.effect or []:
        name, params = parse_effect_spec(spec)
        hidden[name] = params
    if args.seconds <= 0:
        raise UsageError(f"--seconds {args.seconds:g}: must be positive")
    with Progress("synth") as prog:
        cols = synthesize(rf.robot, rf.controller, args.experiment, args.seconds, args.seed,
                          hidden, limits=rf.safety.stage("ground"),
                          with_rail=args.with_rail, progress=prog, engine=args.engine)
    out = write_synth(args.output, cols)
    res = {"output": str(out), "experiment": args.experiment, "seconds": args.seconds,
           "seed": args.seed, "hidden_effects": hidden, "rows": int(len(cols["t"])),
           "columns": list(cols)}
    if args.write_truth:
        from hopper_rt.calib.modelfile import write_model
        from hopper_rt.calib.synth import truth_robot

        truth = truth_robot(rf.robot, hidden)
        res["truth_model"] = str(write_model(rf, truth.effects.to_table(), args.write_truth,
                                             note=f"the truth of hopper synth ({args.output})"))
    res["engine"] = args.engine
    emit(args, res, f"hopper synth: wrote {out}: {args.experiment} on {args.engine}, "
                    f"{args.seconds:g} s, hidden "
                    f"effects {hidden or 'none'}, seed {args.seed}"
                    + (f"; the truth model in {res['truth_model']}" if args.write_truth else ""))
    return 0


def add_commands(sub: Any) -> None:
    """Register the calibration commands."""
    c = sub.add_parser("compare", help="residual of the model against measured logs")
    c.add_argument("logs", nargs="+", metavar="LOG",
                   help="logs: folders, log.csv or interchange CSVs")
    add_robot_args(c)
    c.add_argument("--against", default=None, metavar="OLD.toml",
                   help="also the residual of this robot file (or built-in robot, e.g. ghent): "
                        "before (OLD) and after (the --model/--robot one) side by side, the "
                        "fall in %%, one colour scale")
    add_output_args(c, "compare")
    c.set_defaults(func=cmd_compare)

    d = sub.add_parser("diagnose", help="rank the physical effects the model is missing")
    d.add_argument("logs", nargs="+", metavar="LOG",
                   help="logs: folders, log.csv or interchange CSVs")
    add_robot_args(d)
    d.add_argument("--write-model", default=None, metavar="OUT.toml",
                   help="write the corrected robot file (comments and layout of the input kept)")
    add_output_args(d, "diagnose")
    d.set_defaults(func=cmd_diagnose)

    r = sub.add_parser("rail-friction",
                       help="rail friction: thesis power balance vs identification")
    r.add_argument("logs", nargs=1, metavar="LOG", help="a stance log (squats on the ground)")
    add_robot_args(r)
    add_json_arg(r)
    r.set_defaults(func=cmd_rail_friction)

    s = sub.add_parser("synth", help="simulate a data set with hidden effects")
    add_robot_args(s)
    s.add_argument("--effect", action="append", metavar="NAME:k=v,...",
                   help="hidden effect, e.g. joint_coulomb:hip=3,knee=7 (repeatable)")
    s.add_argument("--experiment", choices=("hanging", "squat", "jumping"), default="hanging",
                   help="hanging: base clamped, PD swings; squat: foot on the ground; jumping: "
                        "the controller hopping (default %(default)s)")
    s.add_argument("--seconds", type=float, default=40.0, metavar="S",
                   help="length of the data set [s] (default %(default)s)")
    s.add_argument("--seed", type=int, default=1, help="seed of the sensor noise (default 1)")
    s.add_argument("--with-rail", action="store_true", help="also log the rail height")
    s.add_argument("--engine", choices=("sim", "mujoco", "pybullet"), default="sim",
                   help="sim: our simulator; mujoco: another engine (its own integrator, soft "
                        "contact, friction loss; 17-bit encoders), hanging and squat only; "
                        "pybullet: a third (Bullet), hanging only, a robot file without "
                        "armature (a URDF has none)")
    s.add_argument("-o", "--output", required=True, metavar="FILE.csv",
                   help="the interchange CSV to write")
    s.add_argument("--write-truth", default=None, metavar="TRUE.toml",
                   help="also write the truth: the robot file plus the hidden effects (compare "
                        "with it for the noise floor)")
    add_json_arg(s)
    s.set_defaults(func=cmd_synth)
