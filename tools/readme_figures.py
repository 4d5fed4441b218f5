"""Regenerate the README's figure tables from the commands printed next to them.

Each generated block in README.md sits between ``<!-- figures: NAME -->`` and
``<!-- /figures -->``. This script runs the block's commands (``hopper ... --json`` in a
scratch folder), renders the table from their JSON, and checks the README against it or
rewrites it, so a figure cannot drift from what its command gives::

    python tools/readme_figures.py --list                 # the blocks, their commands and cost
    python tools/readme_figures.py --check                # exit 1 and a diff where one drifted
    python tools/readme_figures.py --write --only sim     # rewrite the sim table

Every command is the literal one shown in the README (shared defaults included): the block
prints its commands, so a reader runs the same. Timing tables (``hopper bench``,
``tools/driver_bench.py``) are measurements of one machine and are not regenerated here.
Progress goes to stderr; the slow blocks (the experiments) take minutes each.
"""

from __future__ import annotations

import argparse
import difflib
import json
import re
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
BLOCK = re.compile(r"(<!-- figures: (?P<name>[\w-]+) -->\n)(?P<body>.*?)(<!-- /figures -->)",
                   re.S)


@dataclass(frozen=True)
class Figure:
    """One generated README block.

    Attributes:
        name: the block's name in its ``<!-- figures: NAME -->`` marker.
        commands: the commands, as shown in the README (``hopper`` or ``python tools/...``);
            the generator adds ``--json``.
        render: JSON results (one per command, in order) -> the block's Markdown.
        minutes: rough cost on a 2-core machine.

    """

    name: str
    commands: tuple[str, ...]
    render: Callable[[list[Any]], str]
    minutes: float


def run_command(command: str, cwd: Path) -> Any:
    """Run one README command in ``cwd`` with ``--json``; its result."""
    argv = command.split()
    if argv[0] == "hopper":
        argv = [sys.executable, "-m", "hopper_rt.app.main", *argv[1:]]
    elif argv[0] == "python":
        argv = [sys.executable, str(ROOT / argv[1]), *argv[2:]]
    r = subprocess.run([*argv, "--json"], cwd=cwd, capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"{command}: exit {r.returncode}\n{r.stderr[-3000:]}")
    return json.loads(r.stdout)


# --- rendering ---------------------------------------------------------------------------------
def table(header: list[str], rows: list[list[Any]]) -> str:
    """Render a Markdown table (every row as many cells as the header)."""
    for row in rows:
        if len(row) != len(header):
            raise ValueError(f"row {row} has {len(row)} cells, the header {len(header)}")
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def commands_line(commands: tuple[str, ...]) -> str:
    """Say which commands a block comes from, as the README shows them."""
    return "From " + ", ".join(f"`{c}`" for c in commands) + ":\n\n"


def _apexes(h: list[float], n: int = 3) -> str:
    if not h:
        return "none"
    head = ", ".join(f"{x:.2f}" for x in h[:n])
    return head + (f" … {h[-1]:.2f} m" if len(h) > n else " m")


MODEL_COMMANDS = ("hopper model show --robot ghent", "hopper model show --robot dfki")


def render_model(res: list[Any]) -> str:
    """Render the built-in robots: mass, leg length, effects."""
    rows = [[f"`{r['robot']}`", f"{r['total_mass_kg']:.2f} kg", f"{r['leg_length_m']:.3f} m",
             ", ".join(r["effects"]) or "none"] for r in res]
    return commands_line(MODEL_COMMANDS) + table(
        ["robot", "total mass", "leg length", "effects"], rows)


SIM_COMMANDS = ("hopper sim --target 1.5",
                "hopper sim --trajectory 1.1/1.5/1.3 --duration 24",
                "hopper sim --target 1.3",
                "hopper sim --target 1.5 --actuator-limits all",
                "hopper sim --robot dfki --duration 8")


def render_sim(res: list[Any]) -> str:
    """Render continuous jumping on the nominal models."""
    rows = []
    for cmd, r in zip(SIM_COMMANDS, res, strict=True):
        rows.append([f"`{cmd.removeprefix('hopper sim ')}`", r["jumps"],
                     _apexes(r["apex_heights"]),
                     f"{r['nrmse']:.3f}" if r["nrmse"] is not None else "—",
                     len(r["slips"]), r["liftoff_slides"], r["actuator_limits"]])
    return commands_line(SIM_COMMANDS) + table(
        ["run", "jumps", "apex heights", "NRMSE (after 2 jumps)", "slips", "lift-off slides",
         "limits"], rows)


STIFFNESS_COMMANDS = ("hopper experiment stiffness --actuator-limits all",)


def render_stiffness(res: list[Any]) -> str:
    """Render Table 5.2: the softest stiffness that completes the impedance step."""
    r = res[0]
    thesis = {row[0]: row for row in r["thesis"]["rows"]}
    rows = []
    for row in r["rows"]:
        t = thesis.get(row["added_mass"])
        ours = (f"{row['stiffness']:.0f} / {row['k_bar']:.2f}" if row["success"] else "fails")
        rows.append([f"{row['added_mass']:g} kg", ours, f"{t[1]} / {t[2]}" if t else "—"])
    th = r["thesis"]
    best = (f"**{r['max_added_mass']:g} kg**, {r['stiffness']:.0f} / **{r['k_bar']:.1f}**"
            if r["max_added_mass"] is not None else "none")
    rows.append(["max", best, f"**{th['max_added_mass']:g} kg**, {th['stiffness']:.0f} / "
                              f"**{th['k_bar']}**"])
    return commands_line(STIFFNESS_COMMANDS) + table(
        ["added mass", "ours: stiffness [N/m] / k̄", "thesis: stiffness / k̄"], rows)


FRICTION_COMMANDS = ("hopper experiment friction",
                     "hopper experiment friction --actuator-limits all")
FRICTION_B = (0.0, 0.5, 1.5, 2.28)


def render_friction(res: list[Any]) -> str:
    """Render Fig. 5.7: the maximum repeated apex against rail friction."""
    rows = []
    thesis = {0.0: 2.8, 1.5: 1.5, 2.28: 1.28}
    for limits, r in zip(("torque", "all"), res, strict=True):
        for mass in sorted({x["added_mass"] for x in r["rows"]}):
            cells = {x["rail_friction"]: x for x in r["rows"] if x["added_mass"] == mass}
            rows.append([f"`{limits}`, +{mass:.0f} kg"]
                        + [f"{cells[b]['max_apex']:.2f} m (h̄ {cells[b]['h_bar']:.2f})"
                           if b in cells else "—" for b in FRICTION_B]
                        + [" / ".join(f"{thesis[b]}" for b in FRICTION_B if b in thesis)
                           if mass == 0 else "—"])
    return commands_line(FRICTION_COMMANDS) + table(
        ["limits, mass"] + [f"b = {b:g} N s/m" for b in FRICTION_B]
        + ["thesis h̄ (b = 0 / 1.5 / 2.28)"], rows)


DROP_COMMANDS = ("hopper experiment drop", "hopper experiment drop --actuator-limits all")


def render_drop(res: list[Any]) -> str:
    """Render Table 5.3: the highest drop with a controlled landing and a jump."""
    def ours(r: dict[str, Any]) -> str:
        h = r["max_drop_height"]
        return ("fails from 1 m" if h is None else f"≥ {h:g} m" if h == r["tested_up_to"]
                else f"{h:g} m")

    rows = []
    for r, r_all in zip(res[0]["rows"], res[1]["rows"], strict=True):
        th = "∞" if r["thesis_unbounded"] else f"{r['thesis_max_drop_height']:g} m"
        rows.append([f"{r['rail_friction']:g} N s/m", f"{r['added_mass']:.0f} kg", ours(r),
                     ours(r_all), th])
    return commands_line(DROP_COMMANDS) + table(
        ["rail friction", "added mass", "ours (`torque`)", "ours (`all`)", "thesis"], rows)


PLANT_COMMANDS = ("hopper experiment stiffness --actuator-limits all",
                  "hopper experiment stiffness --actuator-limits all --plant thesis",
                  "hopper experiment friction", "hopper experiment friction --plant thesis",
                  "hopper experiment drop", "hopper experiment drop --plant thesis")


def render_plant(res: list[Any]) -> str:
    """Render the thesis's figures next to our plant and the thesis's plant (``--plant``)."""
    stiff, stiff_th, fric, fric_th, drop, drop_th = res
    rows: list[list[Any]] = []

    def k(r: dict[str, Any] | None) -> str:
        return f"{r['stiffness']:.0f} N/m" if r and r["success"] else "fails"

    thesis = {row[0]: row for row in stiff["thesis"]["rows"]}
    by_mass = [{x["added_mass"]: x for x in r["rows"]} for r in (stiff, stiff_th)]
    for mass in sorted(thesis):
        rows.append(["Table 5.2 (`all`)", f"softest stiffness, +{mass:g} kg",
                     f"{thesis[mass][1]} N/m", k(by_mass[0].get(mass)), k(by_mass[1].get(mass))])
    rows.append(["Table 5.2 (`all`)", "heaviest added mass", "50 kg",
                 *(f"{r['max_added_mass']:g} kg" if r["max_added_mass"] is not None else "none"
                   for r in (stiff, stiff_th))])
    h_bar = {0.0: 2.8, 1.5: 1.5, 2.28: 1.28}
    cells = [{x["rail_friction"]: x for x in r["rows"] if x["added_mass"] == 0.0}
             for r in (fric, fric_th)]
    for b, th in h_bar.items():
        rows.append(["Fig. 5.7 (`torque`)", f"h̄ at b = {b:g} N s/m", f"{th}",
                     *(f"{c[b]['h_bar']:.2f} ({c[b]['max_apex']:.2f} m)" for c in cells)])

    def d(r: dict[str, Any]) -> str:
        h = r["max_drop_height"]
        return ("fails from 1 m" if h is None else f"≥ {h:g} m" if h == r["tested_up_to"]
                else f"{h:g} m")

    for r, r_th in zip(drop["rows"], drop_th["rows"], strict=True):
        th = "∞" if r["thesis_unbounded"] else f"{r['thesis_max_drop_height']:g} m"
        rows.append(["Table 5.3 (`torque`)", f"highest drop, b = {r['rail_friction']:g} N s/m, "
                     f"+{r['added_mass']:.0f} kg", th, d(r), d(r_th)])
    return commands_line(PLANT_COMMANDS) + table(
        ["thesis figure", "case", "thesis", "ours", "the thesis's plant (`--plant thesis`)"],
        rows)


TRAMPOLINE_COMMANDS = ("hopper experiment trampoline",)


def _failure(x: dict[str, Any]) -> str:
    """Why a point has no apex: its slips, else the run's end (a trip's code, the knee)."""
    if x["slips"]:
        return f"fails ({x['slips']} slip)"
    why = x.get("failed", "")
    if "tripped" in why:  # "safety supervisor tripped at t=1.897 s: VELOCITY, knee ..."
        return f"fails (trip: {why.partition(': ')[2].partition(',')[0].lower()})"
    return "fails (knee on the ground)" if why.startswith("knee") else "fails"


def render_trampoline(res: list[Any]) -> str:
    """Render Fig. 5.23: the maximum apex on a trampoline against its stiffness."""
    r = res[0]
    rows = [[f"{x['stiffness']:.0f}", f"{x['max_apex']:.2f} m" if x["max_apex"] else
             _failure(x), f"{x['improvement_pct']:+.0f} %" if x["max_apex"]
             else "—"] for x in r["rows"]]
    return (commands_line(TRAMPOLINE_COMMANDS)
            + f"Rigid ground: {r['ground_max_apex']:.2f} m; best {r['best_stiffness']} N/m "
              f"({r['best_improvement_pct']:+.0f} %)"
              + (", an optimum inside the range.\n\n" if r["optimum_inside_range"]
                 else ", at the edge of the range.\n\n")
            + table(["stiffness [N/m]", "max apex", "against rigid ground"], rows))


CALIB_COMMANDS = (
    "hopper synth --effect joint_coulomb:hip=3,knee=7 --experiment hanging --seconds 40 "
    "--seed 1 -o hang.csv --write-truth true.toml",
    "hopper synth --effect joint_coulomb:hip=3,knee=7 --experiment squat --seconds 40 "
    "--seed 1 -o squat.csv",
    "hopper compare hang.csv squat.csv",
    "hopper diagnose hang.csv squat.csv --write-model fixed.toml",
    "hopper compare hang.csv squat.csv --model fixed.toml --against ghent",
    "hopper compare hang.csv squat.csv --model true.toml",
)


def render_calib(res: list[Any]) -> str:
    """Render workflow 4: the residual before and after the fix, and the noise floor."""
    _, _, nominal, diag, fixed, true = res
    eqs = ("hip", "knee", "stance_power")
    rows = [["residual RMS, nominal model (`compare`)"]
            + [f"{nominal['residual_rms'][e]:.2f}" for e in eqs],
            ["residual RMS, `fixed.toml` (`compare --model fixed.toml`)"]
            + [f"{fixed['residual_rms'][e]:.2f}" for e in eqs],
            ["fall (`--against`)"] + [f"{fixed['fall']['residual_rms'][e]['fall_pct']:.0f} %"
                                      for e in eqs],
            ["noise floor, estimated from the logs' own noise (`compare`)"]
            + [f"{nominal['noise_floor'][e]:.2f}" for e in eqs],
            ["the true model on the same data (`compare --model true.toml`)"]
            + [f"{true['residual_rms'][e]:.2f}" for e in eqs]]
    first = diag["missing"][0] if diag["missing"] else None
    found = (f"`diagnose` (verdict `{diag['verdict']}`) adds `{first['effect']}` first ("
             + ", ".join(f"{k} {v:.2f}" for k, v in first["params"].items())
             + " N m; truth 3 and 7); "
             + ("nothing else is added." if len(diag["missing"]) == 1 else
                "then " + ", ".join(m["effect"] for m in diag["missing"][1:]) + ".")
             if first else f"`diagnose` adds nothing (verdict `{diag['verdict']}`).")
    return commands_line(CALIB_COMMANDS) + table(
        ["", "hip [N m]", "knee [N m]", "stance (null-space) [N m]"], rows) + "\n" + found + "\n"


ESTIMATOR_COMMANDS = ("python tools/estimator_accuracy.py",)


def render_estimator(res: list[Any]) -> str:
    """Render the Kalman height estimator against the ballistic baseline."""
    rows = [[f"{r['rail_friction']:g} N s/m", f"{1e3 * r['ballistic_apex_error_mean_m']:.1f} mm",
             f"{1e3 * r['kalman_apex_error_mean_m']:.1f} mm", f"{r['ratio']:.0f}×",
             f"{r['kalman_rail_friction_n_s_m']:.2f} N s/m"] for r in res[0]]
    return commands_line(ESTIMATOR_COMMANDS) + table(
        ["true rail friction", "ballistic apex error", "Kalman apex error", "ratio",
         "friction the filter learned"], rows)


FIGURES = {f.name: f for f in (
    Figure("model", MODEL_COMMANDS, render_model, 0.1),
    Figure("sim", SIM_COMMANDS, render_sim, 1.5),
    Figure("stiffness", STIFFNESS_COMMANDS, render_stiffness, 15.0),
    Figure("friction", FRICTION_COMMANDS, render_friction, 7.0),
    Figure("drop", DROP_COMMANDS, render_drop, 4.0),
    Figure("plant", PLANT_COMMANDS, render_plant, 50.0),
    Figure("trampoline", TRAMPOLINE_COMMANDS, render_trampoline, 1.5),
    Figure("calib", CALIB_COMMANDS, render_calib, 4.0),
    Figure("estimator", ESTIMATOR_COMMANDS, render_estimator, 1.0),
)}
"""Every generated README block, by name."""


def blocks(text: str) -> dict[str, str]:
    """Find the README's generated blocks: name -> body."""
    found: dict[str, str] = {}
    for m in BLOCK.finditer(text):
        if m["name"] in found:
            raise ValueError(f"README.md: block '{m['name']}' appears twice")
        found[m["name"]] = m["body"]
    return found


def replace_block(text: str, name: str, body: str) -> str:
    """``text`` with the body of block ``name`` replaced."""
    def sub(m: re.Match[str]) -> str:
        return m.group(1) + body + m.group(4) if m["name"] == name else m.group(0)

    return BLOCK.sub(sub, text)


def generate(fig: Figure, log: Any = None) -> str:
    """Run a figure's commands in a scratch folder and render its block."""
    with tempfile.TemporaryDirectory(prefix=f"readme-{fig.name}-") as tmp:
        results = []
        for i, command in enumerate(fig.commands):
            t0 = time.monotonic()
            results.append(run_command(command, Path(tmp)))
            if log:
                log(f"{fig.name} [{i + 1}/{len(fig.commands)}] {command} "
                    f"({time.monotonic() - t0:.0f} s)")
        return fig.render(results)


def main(argv: list[str] | None = None) -> int:
    """Check or rewrite the README's generated blocks."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    mode = p.add_mutually_exclusive_group(required=True)
    mode.add_argument("--check", action="store_true", help="compare; exit 1 on a difference")
    mode.add_argument("--write", action="store_true", help="rewrite the blocks in README.md")
    mode.add_argument("--list", action="store_true", help="list the blocks and their commands")
    p.add_argument("--only", default=None, metavar="NAME,...", help="these blocks only")
    p.add_argument("--readme", default=str(README), help="the README to check or write")
    args = p.parse_args(argv)
    names = args.only.split(",") if args.only else list(FIGURES)
    unknown = [n for n in names if n not in FIGURES]
    if unknown:
        p.error(f"unknown block(s) {unknown}; blocks are {list(FIGURES)}")
    if args.list:
        for n in names:
            f = FIGURES[n]
            print(f"{n} (~{f.minutes:g} min): " + "; ".join(f.commands))
        return 0
    path = Path(args.readme)
    text = path.read_text()
    present = blocks(text)
    missing = [n for n in names if n not in present]
    if missing:
        print(f"{path}: no block for {missing}", file=sys.stderr)
        return 1
    drift = 0
    for n in names:
        new = generate(FIGURES[n], log=lambda s: print(s, file=sys.stderr, flush=True))
        if new == present[n]:
            print(f"{n}: up to date", file=sys.stderr)
            continue
        drift += 1
        if args.write:  # block by block, re-reading the file: edits meanwhile are kept
            path.write_text(replace_block(path.read_text(), n, new))
            print(f"{n}: rewritten", file=sys.stderr)
        else:
            sys.stdout.writelines(difflib.unified_diff(
                present[n].splitlines(True), new.splitlines(True), f"README {n}",
                f"{n} from its commands"))
    return 0 if args.write or not drift else 1


if __name__ == "__main__":
    sys.exit(main())
