"""Diagnosis on another engine: generate the MuJoCo (and PyBullet) case sets and evaluate them.

    python tools/mujoco_validation.py generate --set validation --out data/mj-validation
    python tools/mujoco_validation.py evaluate --set validation --data data/mj-validation

``generate`` drives the MuJoCo leg (``hopper_rt.drivers.mujoco``) with the thesis's hanging and
squat excitations for every case of the set (:mod:`hopper_rt.calib.validation`) and writes
interchange CSVs. ``evaluate`` diagnoses each case against the nominal ``ghent`` model, writes
the corrected model, compares again with it, and prints the table the README shows (case ->
effects found -> values -> residual before and after against the noise floor, the last column
against the floor ``hopper compare`` reports with the written model; ``--json`` for the raw
figures). ``TUNING`` is what the thresholds were chosen on; ``VALIDATION`` (other seeds
and values) is what is reported; ``PROBE`` (``--set probe``) is a reviewer's third set, made after
the tuning: effects near their practical minimums and large ones, other noise and log lengths.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

SETS = ("tuning", "validation", "probe")


def _cases(name: str) -> Any:
    from hopper_rt.calib.validation import SETS as CASE_SETS

    return CASE_SETS[name]


def _generate_one(args: tuple[str, str, str]) -> str:
    from hopper_rt.calib.validation import generate
    from hopper_rt.robots import load_robot

    set_name, case_name, out = args
    case = next(c for c in _cases(set_name) if c.name == case_name)
    rf = load_robot("ghent")
    t0 = time.perf_counter()
    generate(case, rf.robot, rf.controller, out, limits=rf.safety.stage("ground"))
    return f"{case.name}: {time.perf_counter() - t0:.1f} s"


def _evaluate_one(args: tuple[str, str, str]) -> dict[str, Any]:
    from hopper_rt.calib.compare import compare
    from hopper_rt.calib.data import prepare
    from hopper_rt.calib.diagnose import diagnose
    from hopper_rt.calib.modelfile import write_model
    from hopper_rt.calib.residual import build_equations
    from hopper_rt.calib.validation import ENGINE_CANNOT_EXPRESS, check, engine_robot
    from hopper_rt.core.model import HopperModel
    from hopper_rt.logs.store import read_log
    from hopper_rt.robots import load_robot

    set_name, case_name, data = args
    case = next(c for c in _cases(set_name) if c.name == case_name)
    rf = load_robot("ghent")
    if case.engine in ENGINE_CANNOT_EXPRESS:  # the user's copy of ghent, less what it lacks
        nominal = Path(data) / f"{case.name}_nominal.toml"
        write_model(rf, engine_robot(rf.robot, case.engine).effects.to_table(), nominal,
                    note=f"{case.engine} cannot express {ENGINE_CANNOT_EXPRESS[case.engine]}")
        rf = load_robot(path=nominal)
    paths = [str(Path(data) / f"{case.name}_{exp}.csv") for exp in case.experiments]
    model = HopperModel(rf.robot)
    t0 = time.perf_counter()
    logs = [read_log(p) for p in paths]
    eq = build_equations([prepare(lg, model) for lg in logs], model)
    d = diagnose(eq, model)
    elapsed = time.perf_counter() - t0
    res = check(case, rf.robot, d)
    res["engine"] = case.engine
    fixed = Path(data) / f"{case.name}_fixed.toml"
    write_model(rf, d.corrected_effects, fixed, note=f"corrected by diagnose ({case.name})",
                contact=d.corrected_contact)
    rf2 = load_robot(path=fixed)
    m2 = HopperModel(rf2.robot)
    after, eq2 = compare([prepare(lg, m2) for lg in logs], m2)
    res["compare_after"] = after["residual_rms"]
    # against the floor hopper compare itself reports: the written model's (its mass matrix
    # carries the noise to the rows; a large payload raises it)
    res["compare_floor"] = after["noise_floor"]
    res["compare_after_vs_floor"] = dict(after["residual_vs_floor"])
    res["compare_after_vs_diagnose_floor"] = {k: after["residual_rms"][k] / d.floor[k]
                                              for k in d.floor}
    res["compare_at_floor"] = all(v <= 1.5 for v in res["compare_after_vs_floor"].values())
    res["before"] = d.residual_before
    res["after"] = d.residual_after
    res["floor"] = d.floor
    res["missing"] = [{"effect": c.effect, "variant": c.variant, "params": c.params}
                      for c in d.missing]
    res["indistinguishable"] = d.indistinguishable
    res["verdict_text"] = d.verdict_text
    res["seconds"] = elapsed
    res["candidates"] = [c.as_dict() for c in d.candidates]
    return res


def _fmt(d: dict[str, float]) -> str:
    return " / ".join(f"{v:.2f}" for v in d.values())


def _table(results: list[dict[str, Any]]) -> str:
    lines = ["| case | hidden | found | values (found / true) | residual before [N m] | "
             "after | floor | after / floor (compare) |", "|---|---|---|---|---|---|---|---|"]
    for r in results:
        vals = ", ".join(f"{k} {v['found']:.3g}/{v['true']:.3g}" for k, v in r["values"].items())
        found = ", ".join(m["effect"] + (" (constraint)" if m["variant"] == "constraint" else "")
                          for m in r["missing"]) or "none"
        ok = "" if r["exact"] and r["values_ok"] else " **x**"
        hidden = ", ".join(h if h in r["expected"] else f"{h} (below its minimum: not to be "
                           "reported)" for h in r["hidden"]) or "none"
        lines.append(f"| {r['case']} | {hidden} | {found}{ok} | "
                     f"{vals or '-'} | {_fmt(r['before'])} | {_fmt(r['after'])} | "
                     f"{_fmt(r['floor'])} | {_fmt(r['compare_after_vs_floor'])} |")
    n = len(results)
    effect_cases = [r for r in results if r["expected"]]
    good = sum(r["exact"] and r["values_ok"] for r in effect_cases)
    clean = [r for r in results if not r["hidden"]]
    below = [r for r in results if r["hidden"] and not r["expected"]]
    lines.append("")
    lines.append(f"{n} cases (equations: hip / knee / stance_power; hanging-only cases: hip / "
                 f"knee). Clean: "
                 f"{sum(not r['found'] for r in clean)} of {len(clean)} report nothing"
                 + (f"; hidden below the practical minimum: {sum(not r['found'] for r in below)}"
                    f" of {len(below)} report nothing" if below else "") + ". "
                 f"With hidden effects: exactly the hidden effects, values within 25 %: {good} of "
                 f"{len(effect_cases)}. Residual after --write-model within 1.5x the floor "
                 f"(compare): {sum(r['compare_at_floor'] for r in results)} of {n}. "
                 f"Diagnosis time (read + prepare + equations + search) median "
                 f"{sorted(r['seconds'] for r in results)[n // 2]:.1f} s.")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Command line."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    g = sub.add_parser("generate", help="write the set's MuJoCo logs")
    g.add_argument("--set", choices=SETS, default="validation")
    g.add_argument("--out", required=True)
    g.add_argument("--jobs", type=int, default=1)
    g.add_argument("--case", action="append", help="only these cases (repeatable)")
    e = sub.add_parser("evaluate", help="diagnose the set's logs and print the table")
    e.add_argument("--set", choices=SETS, default="validation")
    e.add_argument("--data", required=True)
    e.add_argument("--jobs", type=int, default=1)
    e.add_argument("--case", action="append", help="only these cases (repeatable)")
    e.add_argument("--json", default=None, metavar="FILE", help="also write the raw results")
    args = ap.parse_args(argv)
    cases = [c.name for c in _cases(args.set) if not args.case or c.name in args.case]
    folder = args.out if args.cmd == "generate" else args.data
    work = [(args.set, c, folder) for c in cases]
    fn = _generate_one if args.cmd == "generate" else _evaluate_one
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        results = []
        for i, res in enumerate(pool.map(fn, work)):
            print(f"[{i + 1}/{len(work)}] {res if isinstance(res, str) else res['case']}",
                  file=sys.stderr)
            results.append(res)
    if args.cmd == "evaluate":
        print(_table(results))
        if args.json:
            Path(args.json).write_text(json.dumps(results, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
