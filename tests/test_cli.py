"""The command line as a user meets it: every command explains itself, takes --json, and meets
bad input with one ``hopper: error:`` line and exit code 2, no traceback, no empty folder."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from hopper_rt.app.main import build_parser, leaf_parsers

ROOT = Path(__file__).resolve().parents[1]
SCOPE_SAMPLE = ROOT / "tests" / "data" / "twincat_scope_hanging.csv"


def run_hopper(*args, cwd, timeout=300):
    """``hopper ARGS`` in a child process (no check of the exit code)."""
    return subprocess.run([sys.executable, "-m", "hopper_rt.app.main", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout, cwd=cwd)


def _commands():
    return [prog.split()[1:] for prog, _ in leaf_parsers(build_parser())]


COMMANDS = _commands()


def test_the_readme_table_lists_every_command():
    readme = (ROOT / "README.md").read_text()
    table = readme[readme.index("| command | what it does |"):]
    table = table[:table.index("\n\n")]
    for cmd in COMMANDS:
        top = cmd[0]
        assert f"`hopper {top}" in table, f"hopper {' '.join(cmd)} is not in the README table"


def test_every_option_of_every_command_has_help():
    missing = []
    for prog, parser in leaf_parsers(build_parser()):
        for action in parser._actions:
            if action.dest in ("help", "version") or action.help == "==SUPPRESS==":
                continue
            if not (action.help or "").strip():
                missing.append(f"{prog} {'/'.join(action.option_strings) or action.dest}")
    assert not missing, missing


def test_every_command_has_json():
    no_json = [prog for prog, p in leaf_parsers(build_parser())
               if not any("--json" in a.option_strings for a in p._actions)]
    assert not no_json, no_json


def test_top_level_help_is_plain_text(tmp_path):
    r = run_hopper("--help", cwd=tmp_path)
    assert r.returncode == 0
    assert "``" not in r.stdout and ":class:" not in r.stdout  # no RST markup
    for cmd in {c[0] for c in COMMANDS}:
        assert cmd in r.stdout


@pytest.mark.parametrize("cmd", COMMANDS, ids=" ".join)
def test_help_and_an_unknown_option(cmd, tmp_path):
    r = run_hopper(*cmd, "--help", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith(f"usage: hopper {' '.join(cmd)}"), r.stdout[:200]
    r = run_hopper(*cmd, "--no-such-option", cwd=tmp_path)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    # the usage of the command that was mistyped, and one error line naming it (commands with
    # required arguments report those first)
    assert f"usage: hopper {' '.join(cmd)}" in r.stderr, r.stderr
    assert f"hopper: error: {' '.join(cmd)}: " in r.stderr, r.stderr
    assert not (tmp_path / "runs").exists()


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """Small inputs: an interchange CSV of a squat, a run log, a hanging log, a text file."""
    d = tmp_path_factory.mktemp("cli")
    r = run_hopper("synth", "--experiment", "squat", "--seconds", "3", "-o", "squat.csv",
                   "--json", cwd=d)
    assert r.returncode == 0, r.stderr
    r = run_hopper("synth", "--experiment", "hanging", "--seconds", "3", "-o", "hang.csv",
                   "--with-rail", cwd=d)
    assert r.returncode == 0, r.stderr
    r = run_hopper("run", "--duration", "0.3", "--fast", "--out", "run", cwd=d)
    assert r.returncode == 0, r.stderr
    (d / "notes.txt").write_text("not a log\n")
    (d / "robot.toml").write_text('name = "x"\n[geometry]\nupper_length_m = -1\n')
    (d / "nobase.toml").write_text('experiment = "sim"\nduration_s = 0.2\n')
    return d


BAD_INPUTS = [
    (["run", "--trajectory", "1"], "run: unrecognized arguments: --trajectory 1"),
    (["replay", "run", "--bogus"], "replay: unrecognized arguments: --bogus"),
    (["log", "export", "run", "--to", "csv", "--bogus"], "log export: unrecognized arguments"),
    (["run", "--driver", "replay"], "needs --log"),
    (["run", "--driver", "replay", "--log", "missing.csv", "--fast"], "missing.csv"),
    (["run", "--model", "robot.toml"], "robot.toml"),
    (["run", "--duration", "abc"], "invalid float"),
    (["sim", "--trajectory", "1.1/x"], "--trajectory"),
    (["sim", "--model", "missing.toml"], "missing.toml"),
    (["sim", "--actuator-limits", "speed"], "invalid choice"),
    (["sim", "--plant", "pybullet"], "invalid choice"),
    (["sim", "--plant", "thesis", "--engine", "mujoco"], "is a plant of our simulator"),
    (["experiment", "jumps"], "invalid choice"),
    (["replay", "missing"], "missing"),
    (["replay", "notes.txt"], "notes.txt"),
    (["log", "export", "notes.txt", "--to", "csv"], "notes.txt"),
    (["log", "export", "missing", "--to", "parquet"], "missing"),
    (["log", "import-scope", "squat.csv", "-o", "x.csv"], "not a TwinCAT Scope CSV export"),
    (["log", "import-scope", "missing.csv", "-o", "x.csv"], "missing.csv"),
    (["log", "import-scope", str(SCOPE_SAMPLE), "--scale", "q_hip=abc", "-o", "x.csv"],
     "--scale"),
    (["log", "import-scope", str(SCOPE_SAMPLE), "--map", "q_hip", "-o", "x.csv"], "--map"),
    (["compare", "missing.csv"], "missing.csv"),
    (["compare", "notes.txt"], "notes.txt"),
    (["diagnose", "squat.csv", "--model", "robot.toml"], "robot.toml"),
    (["rail-friction", "hang.csv"], "needs a stance log"),
    (["synth", "--effect", "magic:x=1", "-o", "x.csv"], "unknown effect 'magic'"),
    (["synth", "--effect", "delay:seconds=abc", "-o", "x.csv"], "not a number"),
    (["synth", "--seconds", "-1", "-o", "x.csv"], "--seconds"),
    (["synth", "--effect", "joint_viscous:zz=1", "-o", "x.csv"], "'effects.joint_viscous.zz'"),
    (["synth", "--experiment", "jumping", "--engine", "mujoco", "-o", "x.csv"],
     "runs on our simulator only"),
    (["synth", "--experiment", "squat", "--engine", "pybullet", "-o", "x.csv"],
     "hanging experiment only"),
    (["synth", "--engine", "pybullet", "-o", "x.csv"], "cannot express the effects ['armature']"),
    (["calib", "zero", "--sim-effect", "bogus:x=1"], "--sim-effect 'bogus:x=1'"),
    (["calib", "zero", "--write"], "needs --model"),
    (["stage", "flying"], "invalid choice"),
    (["sweep", "missing.toml"], "missing.toml"),
    (["sweep", "nobase.toml"], "nobase.toml: key 'robot'"),
    (["sweep", "plot", "missing.parquet"], "--metric"),
    (["model", "show", "--robot", "nope"], "nope"),
    (["model", "copy", "nope", "x.toml"], "neither a built-in robot"),
    (["compare", "squat.csv", "--against", "nope.toml"], "--against nope.toml"),
    (["model", "copy", "ghent", "notes.txt"], "exists already"),
    (["model", "export-urdf", "--json"], "needs -o"),
    (["bench", "--ticks", "many"], "invalid int"),
    (["faults", "--model", "missing.toml"], "missing.toml"),
    (["plc-sim", "--clock", "late"], "invalid choice"),
]


@pytest.mark.parametrize("argv,says", BAD_INPUTS, ids=lambda v: " ".join(v) if isinstance(
    v, list) else None)
def test_bad_input_is_one_error_line_and_exit_2(data, argv, says):
    before = set(data.rglob("*"))
    r = run_hopper(*argv, cwd=data, timeout=120)
    assert r.returncode == 2, (r.returncode, r.stdout[-500:], r.stderr[-2000:])
    assert "Traceback" not in r.stderr, r.stderr
    errors = [line for line in r.stderr.splitlines() if line.startswith("hopper: error:")]
    assert len(errors) == 1, r.stderr
    assert says in errors[0], errors[0]
    assert r.stdout == ""
    assert set(data.rglob("*")) == before  # no output folder (empty or not) was left behind


# --json on the commands where it is cheap: the keys users and scripts rely on
JSON_CASES = [
    (["model", "show"], {"robot", "file", "total_mass_kg", "leg_length_m", "effects"}),
    (["model", "copy", "ghent", "{tmp}/copy.toml"], {"output", "robot", "source"}),
    (["model", "export-urdf", "-o", "{tmp}/leg.urdf"], {"output", "robot", "bytes"}),
    (["synth", "--experiment", "hanging", "--seconds", "1", "-o", "{tmp}/s.csv"],
     {"output", "experiment", "seconds", "seed", "hidden_effects", "rows", "columns"}),
    (["log", "export", "run", "--to", "csv", "-o", "{tmp}/e.csv"],
     {"output", "source", "format", "rows", "columns"}),
    (["log", "import-scope", str(SCOPE_SAMPLE), "--hanging", "1.2", "-o", "{tmp}/scope.csv"],
     {"output", "source", "rows", "duration_s", "columns", "channels", "scales"}),
    (["sim", "--duration", "2", "--out", "{tmp}/sim"],
     {"jumps", "apex_heights", "nrmse", "slips", "peak_grf", "actuator_limits", "log", "plot",
      "liftoff_slides", "plant"}),
    (["run", "--duration", "0.2", "--fast", "--out", "{tmp}/run"],
     {"ticks", "apex_heights", "nrmse", "log", "plot", "driver"}),
    (["replay", "run", "--out", "{tmp}/replay"],
     {"ticks", "max_command_difference", "trips", "output_log"}),
    (["rail-friction", "squat.csv"],
     {"thesis_power_balance_n_s_m", "thesis_power_balance_median_n_s_m", "identified_n_s_m",
      "model_n_s_m", "well_conditioned", "joint_viscous_n_m_s_rad", "armature_kg_m2"}),
    (["calib", "zero"], {"zero_hip_rad", "zero_knee_rad", "sign_hip", "sign_knee"}),
    (["plc-sim", "--duration", "0.3", "--tcp-port", "0"],  # an ephemeral port: no collision
     {"served_s", "cycles", "watchdog_tripped", "clock"}),
]


@pytest.mark.parametrize("argv,keys", JSON_CASES, ids=lambda v: " ".join(v[:2]) if isinstance(
    v, list) else None)
def test_json_output_has_its_keys(data, tmp_path, argv, keys):
    r = run_hopper(*(a.format(tmp=tmp_path) for a in argv), "--json", cwd=data)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "Traceback" not in r.stderr
    out = json.loads(r.stdout)  # stdout is the JSON and nothing else
    assert keys <= set(out), keys - set(out)
