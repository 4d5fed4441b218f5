"""What a new user meets first: a fast ``hopper``, progress in logs, robot files that keep their
comments when a command writes them, and a rail-friction estimate that says when it is nonsense."""

import io
import subprocess
import sys

import numpy as np
import pytest
import tomlkit

from hopper_rt.app.progress import Progress
from hopper_rt.calib.compare import rail_friction
from hopper_rt.calib.data import Segment
from hopper_rt.calib.modelfile import copy_model, replace_table, write_model
from hopper_rt.core.effects import Samples
from hopper_rt.core.model import HopperModel
from hopper_rt.robots import load_robot


def test_building_the_parser_imports_nothing_heavy():
    # hopper --help / --version build every parser: no numpy, scipy, matplotlib, Pinocchio
    code = ("import sys; import hopper_rt.app.main as m; m.build_parser(); "
            "print(sorted(k for k in ('numpy', 'scipy', 'matplotlib', 'pinocchio', 'pyads', "
            "'can', 'tomlkit') if k in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"


class FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_progress_off_a_terminal_writes_rate_limited_lines():
    clock, out = FakeClock(), io.StringIO()
    with Progress("sim", stream=out, tty=False, line_every_s=10.0, clock=clock) as p:
        for i in range(1, 301):  # 30 s of work reported every 0.1 s
            clock.t = 0.1 * i
            p(i / 300)
    lines = out.getvalue().splitlines()
    assert 3 <= len(lines) <= 4  # at 10, 20, 30 s (and the end), not 300
    assert all(line.startswith("sim [") for line in lines)
    assert "\r" not in out.getvalue()
    assert lines[-1].split("]")[1].strip().startswith("100%")


def test_progress_of_a_quick_job_prints_nothing_off_a_terminal():
    clock, out = FakeClock(), io.StringIO()
    with Progress("export", stream=out, tty=False, clock=clock) as p:
        clock.t = 2.0
        p(0.5)
        p(1.0)
    assert out.getvalue() == ""


def test_progress_on_a_terminal_redraws_one_line():
    clock, out = FakeClock(), io.StringIO()
    with Progress("run", stream=out, tty=True, clock=clock) as p:
        for i in range(1, 11):
            clock.t = 0.5 * i
            p(i / 10)
    text = out.getvalue()
    assert text.count("\r") == 10 and text.endswith("\n") and text.count("\n") == 1


# --- robot files written by commands keep the user's text ----------------------------------
def _comments(text):
    return [line[line.index("#"):] for line in text.splitlines() if "#" in line]


def test_write_model_keeps_comments_and_layout(ghent, tmp_path):
    effects = ghent.robot.effects.to_table()
    effects["joint_viscous"]["hip"] = 5.25
    effects["joint_coulomb"] = {"hip": 2.985, "knee": 6.96}
    del effects["rail_viscous"]
    out = write_model(ghent, effects, tmp_path / "fixed.toml", note="by a test")
    text = out.read_text()
    old = _comments(ghent.text)
    # every comment of the shipped file survives (the rail_viscous one went with its table)
    assert [c for c in old if "N s/m" not in c] == [c for c in _comments(text)
                                                     if "by a test" not in c]
    rf = load_robot(path=out)
    table = rf.robot.effects.to_table()
    assert table["joint_viscous"]["hip"] == 5.25
    assert table["joint_coulomb"]["hip"] == 2.985 and table["joint_coulomb"]["knee"] == 6.96
    assert "rail_viscous" not in table
    assert rf.controller == ghent.controller and rf.safety == ghent.safety
    # only the effects part differs from the original text
    before, after = ghent.text.splitlines(), text.splitlines()
    assert before[:before.index("[effects.joint_viscous]")] == \
        after[:after.index("[effects.joint_viscous] # changed: by a test")]
    tail = before.index("[controller]")
    assert before[tail - 1:] == after[after.index("[controller]") - 1:]
    assert "hip = 5.25                  # N m s/rad" in after  # the unit stays in its column


def test_calibration_table_replaced_in_place(ghent, tmp_path):
    path = copy_model(ghent, tmp_path / "my.toml")
    with pytest.raises(FileExistsError, match="exists already"):
        copy_model(ghent, path)
    text = path.read_text().replace("[safety.hanging]", "# my own note\n[safety.hanging]")
    path.write_text(text)
    replace_table(path, "calibration", {"zero_hip_rad": 0.01, "zero_knee_rad": -0.02,
                                        "sign_hip": 1, "sign_knee": -1})
    doc = tomlkit.parse(path.read_text())
    doc["calibration"]["zero_hip_rad"].comment("measured on the bench")
    path.write_text(tomlkit.dumps(doc))
    replace_table(path, "calibration", {"zero_hip_rad": 0.03, "zero_knee_rad": -0.02,
                                        "sign_hip": 1, "sign_knee": -1})
    new = path.read_text()
    assert "# my own note" in new and "zero_hip_rad = 0.03" in new
    assert "# measured on the bench" in new  # a comment on a changed value stays
    assert new.count("[calibration]") == 1
    assert (tmp_path / "my.toml.bak").exists()
    cal = load_robot(path=path).robot.calibration
    assert (cal.zero_hip_rad, cal.sign_knee) == (0.03, -1)


# --- the thesis's rail-friction power balance -----------------------------------------------
def _balance_segment(model, b, v_rail, c_act=(5.0, 5.0), i_act=(0.43, 0.43), noise_w=0.0,
                     seed=0):
    """Stance samples whose power balance holds exactly for rail friction ``b`` (thesis 6.1.4:
    P_act = P_jf + P_ji + P_grav - b v^2), plus white noise on the actuator power [W]."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, 10.0, 1e-3)
    n = len(t)
    vr = v_rail(t)
    q = np.zeros((n, 3))
    q[:, 0] = 0.6 + np.cumsum(vr) * 1e-3
    v = np.zeros((n, 3))
    v[:, 0], v[:, 1], v[:, 2] = vr, 0.8 + 0.2 * np.sin(t), -1.5 + 0.3 * np.cos(t)
    a = np.zeros((n, 3))
    a[:, 1], a[:, 2] = 0.2 * np.cos(t), -0.3 * np.sin(t)
    p_jf = c_act[0] * v[:, 1] ** 2 + c_act[1] * v[:, 2] ** 2
    p_ji = i_act[0] * a[:, 1] * v[:, 1] + i_act[1] * a[:, 2] * v[:, 2]
    p_grav = np.gradient(model.total_mass_kg * model.gravity * q[:, 0], t)
    p_act = p_jf + p_ji + p_grav - b * vr ** 2 + noise_w * rng.standard_normal(n)
    tau = np.column_stack((p_act / v[:, 1], np.zeros(n)))  # all the power through the hip
    use = np.ones(n, dtype=bool)
    use[:500] = use[-500:] = False
    return Segment(name="balance", samples=Samples(q, v, a, tau, t),
                   phase=np.array(["stance"] * n, dtype=object), use=use, kind="stance",
                   has_rail=True)


def test_power_balance_recovers_the_friction_on_a_steady_stroke(ghent):
    model = HopperModel(ghent.robot)
    seg = _balance_segment(model, 2.28, lambda t: 0.4 + 0.1 * np.sin(t), noise_w=2.0)
    r = rail_friction(seg, model)
    assert r["thesis_power_balance"] == pytest.approx(2.28, abs=0.3)
    assert r["well_conditioned"] and r["standard_error"] < 0.5
    assert r["joint_viscous"] == {"hip": 5.0, "knee": 5.0}  # the robot file's, not a constant
    assert r["armature"] == {"hip": 0.43, "knee": 0.43}


def test_power_balance_through_reversals_is_flagged(ghent):
    model = HopperModel(ghent.robot)
    seg = _balance_segment(model, 2.28, lambda t: 0.4 * np.sin(2 * np.pi * t / 2.5),
                           noise_w=2.0)
    r = rail_friction(seg, model)
    assert not r["well_conditioned"]
    assert r["slow_fraction"] > 0.05


def test_power_balance_uses_the_robot_file_s_actuator_numbers(ghent):
    # a rig whose actuators have 8 N m s/rad of joint friction: the file says so, and the
    # balance built on it recovers the rail friction; with the thesis's 5 it would not
    robot = ghent.robot.with_effects({**ghent.robot.effects.to_table(),
                                      "joint_viscous": {"hip": 8.0, "knee": 8.0}})
    model = HopperModel(robot)
    seg = _balance_segment(model, 2.28, lambda t: 0.4 + 0.1 * np.sin(t), c_act=(8.0, 8.0))
    assert rail_friction(seg, model)["thesis_power_balance"] == pytest.approx(2.28, abs=0.05)
    thesis = rail_friction(seg, model, c_act={"hip": 5.0, "knee": 5.0})
    assert abs(thesis["thesis_power_balance"] - 2.28) > 5.0
