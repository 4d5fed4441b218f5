"""``hopper compare | diagnose | rail-friction | synth``."""

from __future__ import annotations

import argparse
import json
from typing import Any

from hopper_rt.calib.compare import compare, rail_friction, resimulate
from hopper_rt.calib.data import prepare
from hopper_rt.calib.residual import build_equations
from hopper_rt.core.model import HopperModel
from hopper_rt.logs.store import read_log

__all__ = ["add_commands"]


def _load(args: argparse.Namespace) -> tuple[Any, HopperModel, list[Any]]:
    from hopper_rt.app.common import load_robot_args

    rf = load_robot_args(args)
    model = HopperModel(rf.robot)
    segments = [prepare(read_log(p), model) for p in args.logs]
    return rf, model, segments


def _resim_figure(resims: list[dict[str, Any]]) -> str:
    from hopper_rt.calib.report import _png
    from hopper_rt.core.plots import plt

    fig, axes = plt.subplots(2, 1, figsize=(11, 4.5), sharex=True)
    for r in resims:
        for j, nm in enumerate(("hip", "knee")):
            axes[j].plot(r["_t"], r["_meas"][:, j], color="k", lw=1, label="measured")
            axes[j].plot(r["_t"], r["_sim"][:, j], color="tab:orange", lw=1, ls="--",
                         label="re-simulated (logged torques, 0.5 s windows)")
            axes[j].set_ylabel(f"{nm} [rad]")
    axes[0].legend(fontsize=7)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle("forward re-simulation vs measurement (thesis Fig. 6.9)")
    fig.tight_layout()
    return _png(fig)


def cmd_compare(args: argparse.Namespace) -> int:
    """Hopper compare LOG..."""
    from hopper_rt.app.common import emit, out_folder
    from hopper_rt.calib.report import residual_figures, write_report

    rf, model, segments = _load(args)
    res, eq = compare(segments, model)
    resims = [r for r in (resimulate(p, rf.robot) for p in args.logs) if r is not None]
    if resims:
        res["resimulation"] = [{"log": p, "window_s": r["window_s"], "rms_rad": r["rms_rad"]}
                               for p, r in zip(args.logs, resims, strict=False)]
    folder = out_folder(args, "compare")
    figs = residual_figures(eq, eq.r, model)
    if resims:
        figs["resimulation"] = _resim_figure(resims)
    report = write_report(folder / "report.html", f"hopper compare — {rf.robot.name}",
                          res, figs, notes=[f"logs: {', '.join(args.logs)}",
                                            f"model: {rf.path}"])
    res["report"] = str(report)
    (folder / "compare.json").write_text(json.dumps(res, indent=2))
    lines = [f"hopper compare: {len(args.logs)} log(s) against {rf.robot.name} ({rf.path})",
             f"  {'equation':<13} {'RMS [N m]':>10} {'NRMSE':>8} {'floor':>8} {'x floor':>8}"]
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
    """Hopper diagnose LOG... [--write-model OUT.toml]."""
    from hopper_rt.app.common import emit, out_folder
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

    rf, model, segments = _load(args)
    eq = build_equations(segments, model)
    d = diagnose(eq, model)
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
        eq, d.final_residual, model, only=("time", "velocity")).items()
                 if k in ("time", "velocity", "heatmap")})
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
    """Hopper rail-friction LOG."""
    from hopper_rt.app.common import emit
    from hopper_rt.calib.diagnose import diagnose

    rf, model, segments = _load(args)
    seg = segments[0]
    if seg.kind != "stance" or not seg.has_rail:
        raise SystemExit(f"{args.logs[0]}: the power balance needs a stance log (foot on the "
                         "ground the whole time)")
    base = rail_friction(seg, model)
    eq = build_equations(segments, model)
    d = diagnose(eq, model, candidates=["rail_viscous"], min_improvement=-1.0, min_t=0.0,
                 max_effects=1)
    ident = d.missing[0].params["b"] if d.missing else None
    res = {"thesis_power_balance_n_s_m": round(base["thesis_power_balance"], 4),
           "thesis_power_balance_median_n_s_m": round(base["thesis_power_balance_median"], 4),
           "identified_n_s_m": None if ident is None else round(ident, 4),
           "model_n_s_m": rf.robot.effects.viscous_damping()[0]}
    text = "\n".join([
        f"hopper rail-friction: {args.logs[0]}",
        f"  thesis power balance (6.1.4) mean   {res['thesis_power_balance_n_s_m']} N s/m"
        f" (median {res['thesis_power_balance_median_n_s_m']})",
        f"  identification (null-space residual) {res['identified_n_s_m']} N s/m "
        f"(the model file has {res['model_n_s_m']})"])
    emit(args, res, text)
    return 0


def cmd_synth(args: argparse.Namespace) -> int:
    """Hopper synth --effect NAME:k=v,... --experiment E --seconds S --seed N -o FILE."""
    from hopper_rt.app.common import load_robot_args
    from hopper_rt.app.progress import Progress
    from hopper_rt.calib.synth import parse_effect_spec, synthesize, write_synth

    rf = load_robot_args(args)
    hidden: dict[str, dict[str, float]] = {}
    for spec in args.effect or []:
        try:
            name, params = parse_effect_spec(spec)
        except ValueError as err:
            raise SystemExit(str(err)) from None
        hidden[name] = params
    with Progress("synth") as prog:
        try:
            cols = synthesize(rf.robot, rf.controller, args.experiment, args.seconds, args.seed,
                              hidden, with_rail=args.with_rail, progress=prog,
                              engine=args.engine)
        except ValueError as err:
            raise SystemExit(str(err)) from None
    out = write_synth(args.output, cols)
    print(f"wrote {out}: {args.experiment} on {args.engine}, {args.seconds} s, hidden effects "
          f"{hidden or 'none'}, seed {args.seed}")
    return 0


def add_commands(sub: Any) -> None:
    """Register the calibration commands."""
    from hopper_rt.app.common import add_output_args, add_robot_args

    c = sub.add_parser("compare", help="residual of the model against measured logs")
    c.add_argument("logs", nargs="+", metavar="LOG")
    add_robot_args(c)
    add_output_args(c, "compare")
    c.set_defaults(func=cmd_compare)

    d = sub.add_parser("diagnose", help="rank the physical effects the model is missing")
    d.add_argument("logs", nargs="+", metavar="LOG")
    add_robot_args(d)
    d.add_argument("--write-model", default=None, metavar="OUT.toml",
                   help="write the corrected robot file")
    add_output_args(d, "diagnose")
    d.set_defaults(func=cmd_diagnose)

    r = sub.add_parser("rail-friction", help="rail friction: thesis power balance vs identification")
    r.add_argument("logs", nargs=1, metavar="LOG")
    add_robot_args(r)
    r.add_argument("--json", action="store_true")
    r.set_defaults(func=cmd_rail_friction)

    s = sub.add_parser("synth", help="simulate a data set with hidden effects")
    add_robot_args(s)
    s.add_argument("--effect", action="append", metavar="NAME:k=v,...",
                   help="hidden effect, e.g. joint_coulomb:hip=3,knee=7 (repeatable)")
    s.add_argument("--experiment", choices=("hanging", "squat", "jumping"), default="hanging")
    s.add_argument("--seconds", type=float, default=40.0)
    s.add_argument("--seed", type=int, default=1)
    s.add_argument("--with-rail", action="store_true", help="also log the rail height")
    s.add_argument("--engine", choices=("sim", "mujoco"), default="sim",
                   help="sim: our simulator; mujoco: another engine (its own integrator, soft "
                        "contact, friction loss; 17-bit encoders), hanging and squat only")
    s.add_argument("-o", "--output", required=True, metavar="FILE.csv")
    s.set_defaults(func=cmd_synth)
