import os
import shutil
import subprocess

import numpy as np
import pytest

from hopper_rt.calib.data import prepare
from hopper_rt.calib.diagnose import diagnose
from hopper_rt.calib.residual import build_equations
from hopper_rt.calib.synth import parse_effect_spec, synthesize, truth_robot, write_synth
from hopper_rt.core.model import HopperModel
from hopper_rt.logs.store import read_log
from hopper_rt.robots import load_robot

SECONDS = 20.0


def _make_logs(tmp_path_factory, hidden, seed, experiments=("hanging", "squat")):
    rf = load_robot("ghent")
    folder = tmp_path_factory.mktemp("synth")
    paths = []
    for exp in experiments:
        cols = synthesize(rf.robot, rf.controller, exp, SECONDS, seed, hidden,
                          limits=rf.safety.stage("ground"))
        paths.append(str(write_synth(folder / f"{exp}.csv", cols)))
    return paths


def _analyse(paths, robot):
    model = HopperModel(robot)
    segs = [prepare(read_log(p), model) for p in paths]
    return build_equations(segs, model), model


@pytest.fixture(scope="module")
def coulomb_logs(tmp_path_factory):
    return _make_logs(tmp_path_factory, {"joint_coulomb": {"hip": 3.0, "knee": 7.0}}, seed=1)


@pytest.fixture(scope="module")
def clean_logs(tmp_path_factory):
    return _make_logs(tmp_path_factory, {}, seed=2)


def test_hidden_coulomb_is_named_first_with_its_parameters(coulomb_logs, ghent):
    eq, model = _analyse(coulomb_logs, ghent.robot)
    d = diagnose(eq, model)
    assert d.candidates[0].effect == "joint_coulomb"
    assert [c.effect for c in d.missing][:1] == ["joint_coulomb"]
    p = d.missing[0].params
    assert p["hip"] == pytest.approx(3.0, rel=0.2) and p["knee"] == pytest.approx(7.0, rel=0.2)
    # the residual with the corrected model is at the noise floor: that of the true model
    truth = truth_robot(ghent.robot, {"joint_coulomb": {"hip": 3.0, "knee": 7.0}})
    eq_true, _ = _analyse(coulomb_logs, truth)
    floor = eq_true.rms()
    for nm, v in d.residual_after.items():
        assert v < 1.25 * floor[nm], (nm, v, floor[nm])
        assert d.residual_before[nm] > 4 * floor[nm]


def test_no_hidden_effect_reports_nothing(clean_logs, ghent):
    eq, model = _analyse(clean_logs, ghent.robot)
    d = diagnose(eq, model)
    assert d.missing == []
    assert all(not c.significant for c in d.candidates)


def test_write_model_then_compare_shows_the_error_fall(coulomb_logs, tmp_path, hopper):
    out = tmp_path / "fixed.toml"
    res = hopper("diagnose", *coulomb_logs, "--write-model", out, "--out", tmp_path / "d",
                 "--json", timeout=600)
    for key in ("residual_before", "candidates", "missing", "residual_after", "indistinguishable",
                "verdict", "verdict_text", "noise_floor", "after_vs_floor", "partial", "steps",
                "where", "contact", "noise", "statistics", "method", "written_model", "report"):
        assert key in res, key
    assert res["verdict"] == "missing" and res["verdict_text"].startswith("missing:")
    assert all(c["reason"] for c in res["candidates"])  # why each was or was not added
    assert res["missing"][0]["effect"] == "joint_coulomb"
    assert set(res["candidates"][0]["params"]) == {"hip", "knee"}
    b = hopper("compare", *coulomb_logs, "--out", tmp_path / "c0", "--json", timeout=600)
    a = hopper("compare", *coulomb_logs, "--model", out, "--against", "ghent", "--out",
               tmp_path / "c1", "--json", timeout=600)
    for key in ("residual_rms", "nrmse", "by_phase"):
        assert key in a
    for nm in ("hip", "knee", "stance_power"):
        assert a["residual_rms"][nm] < 0.2 * b["residual_rms"][nm]
        assert a["residual_vs_floor"][nm] < 1.5  # the corrected model is at the noise floor
        # --against: the old model's figures next to the new, and the fall in %
        assert a["against"]["residual_rms"][nm] == b["residual_rms"][nm]
        fall = a["fall"]["residual_rms"][nm]
        assert fall["before"] == b["residual_rms"][nm] and fall["after"] == a["residual_rms"][nm]
        assert fall["fall_pct"] == pytest.approx(100 * (1 - fall["after"] / fall["before"]),
                                                 abs=0.01)
    assert set(a["fall"]["by_phase"]) == set(b["by_phase"])
    assert (tmp_path / "c1" / "report.html").read_text().count("one colour") >= 1
    png = (tmp_path / "c1" / "before-and-after.png").read_bytes()  # each figure as a PNG too
    assert png.startswith(b"\x89PNG") and len(png) > 10000
    assert (tmp_path / "d" / "report.html").exists()


@pytest.mark.parametrize("name,params", [
    ("joint_viscous", {"hip": 3.0, "knee": 4.0}),
    ("torque_scale", {"hip": 1.15, "knee": 0.9}),
])
def test_other_hidden_effects(tmp_path_factory, ghent, name, params):
    logs = _make_logs(tmp_path_factory, {name: params}, seed=3)
    eq, model = _analyse(logs, ghent.robot)
    d = diagnose(eq, model)
    assert d.missing and d.missing[0].effect == name
    truth = truth_robot(ghent.robot, {name: params}).effects.to_table()[name]
    for k, v in truth.items():
        assert d.missing[0].params[k] == pytest.approx(v, rel=0.2)


@pytest.mark.slow
@pytest.mark.parametrize("name,params", [
    ("armature", {"hip": 0.2, "knee": 0.15}),
    ("delay", {"seconds": 0.006}),
    ("joint_spring", {"hip": 15.0, "knee": 10.0, "rest_hip": 0.3, "rest_knee": -1.0}),
    ("payload", {"mass": 5.0}),
    ("rail_viscous", {"b": 20.0}),
    ("rail_coulomb", {"f": 8.0}),
])
def test_more_hidden_effects(tmp_path_factory, ghent, name, params):
    test_other_hidden_effects(tmp_path_factory, ghent, name, params)


@pytest.mark.slow
def test_two_hidden_effects_together(tmp_path_factory, ghent):
    hidden = {"joint_coulomb": {"hip": 3.0, "knee": 7.0}, "delay": {"seconds": 0.005}}
    logs = _make_logs(tmp_path_factory, hidden, seed=4)
    eq, model = _analyse(logs, ghent.robot)
    d = diagnose(eq, model)
    assert {c.effect for c in d.missing[:2]} == {"joint_coulomb", "delay"}


def test_parse_effect_spec():
    assert parse_effect_spec("joint_coulomb:hip=3,knee=7") == ("joint_coulomb",
                                                               {"hip": 3.0, "knee": 7.0})
    with pytest.raises(ValueError, match="unknown effect"):
        parse_effect_spec("magic:x=1")
    with pytest.raises(ValueError, match="not a number"):
        parse_effect_spec("delay:seconds=abc")


BROWSERS = ("chromium", "chromium-browser", "google-chrome")


def find_chromium():
    """The headless browser: $HOPPER_CHROMIUM if set (empty: hide it), else the first on PATH.

    Without one the report test skips, except under CI (which installs Chromium and sets
    CI=true): there a missing browser fails, so the test cannot silently stop running."""
    names = [os.environ["HOPPER_CHROMIUM"]] if "HOPPER_CHROMIUM" in os.environ else BROWSERS
    for name in filter(None, names):
        path = shutil.which(name)
        if path:
            return path
    if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
        pytest.fail("CI=true but no headless Chromium on PATH (.ci/run installs the Debian "
                    "package 'chromium')")
    pytest.skip("no headless Chromium found (Debian package 'chromium', or set "
                "HOPPER_CHROMIUM=/path/to/chrome); .ci/run installs it")


@pytest.fixture(scope="session")  # session scope: looked up before the logs are synthesized
def chromium():
    return find_chromium()


@pytest.mark.parametrize("ci", ["", "true"])
def test_a_missing_browser_skips_here_and_fails_on_ci(monkeypatch, tmp_path, ci):
    monkeypatch.delenv("HOPPER_CHROMIUM", raising=False)
    monkeypatch.setenv("PATH", str(tmp_path))  # no browser on it
    monkeypatch.setenv("CI", ci)
    expected = pytest.fail.Exception if ci else pytest.skip.Exception
    with pytest.raises(expected, match="Chromium"):
        find_chromium()
    fake = tmp_path / "chromium"  # and one on PATH is found
    fake.write_text("#!/bin/sh\n")
    fake.chmod(0o755)
    assert find_chromium() == str(fake)
    monkeypatch.setenv("HOPPER_CHROMIUM", "")  # hidden although one is on PATH
    with pytest.raises(expected, match="Chromium"):
        find_chromium()


def test_report_renders_in_headless_chromium(chromium, coulomb_logs, tmp_path):
    from hopper_rt.calib.report import residual_figures, staircase_figure, write_report

    rf = load_robot("ghent")
    eq, model = _analyse(coulomb_logs, rf.robot)
    d = diagnose(eq, model)
    figs = residual_figures(eq, eq.r, model)
    figs["staircase"] = staircase_figure(d.steps)
    page = write_report(tmp_path / "report.html", "test", {"missing": [c.effect for c in
                                                                       d.missing]}, figs)
    browser = chromium
    r = subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu",
                        "--disable-background-networking", "--disable-component-update",
                        "--no-first-run", f"--user-data-dir={tmp_path / 'profile'}",
                        "--virtual-time-budget=10000", "--dump-dom", page.as_uri()],
                       capture_output=True, text=True, timeout=120)
    dom = r.stdout
    n = len(figs)
    assert n >= 8
    assert f'data-images="{n}"' in dom, dom[:500]
    assert f'data-images-loaded="{n}"' in dom  # every plot decoded and rendered
    shot = tmp_path / "shot.png"
    subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu",
                    "--disable-background-networking", "--no-first-run",
                    f"--user-data-dir={tmp_path / 'profile2'}", f"--screenshot={shot}",
                    "--window-size=1200,3000", page.as_uri()], capture_output=True,
                   timeout=120)
    assert shot.exists() and shot.stat().st_size > 20000


def test_rail_friction_baseline_and_identification(tmp_path_factory, ghent):
    from hopper_rt.calib.compare import rail_friction

    logs = _make_logs(tmp_path_factory, {"rail_viscous": {"b": 1.78}}, seed=5,
                      experiments=("squat",))
    model = HopperModel(ghent.robot)
    seg = prepare(read_log(logs[0]), model)
    base = rail_friction(seg, model)
    assert np.isfinite(base["thesis_power_balance"])
    eq = build_equations([seg], model)
    d = diagnose(eq, model, candidates=["rail_viscous"], min_improvement=-1.0, min_t=0.0,
                 max_effects=1)
    assert d.missing[0].params["b"] == pytest.approx(2.28, rel=0.2)


@pytest.mark.slow
def test_hidden_rail_friction_in_jumping_data(tmp_path_factory, ghent):
    logs = _make_logs(tmp_path_factory, {"rail_viscous": {"b": 5.0}}, seed=3,
                      experiments=("jumping",))
    eq, model = _analyse(logs, ghent.robot)
    d = diagnose(eq, model)
    assert d.missing and d.missing[0].effect == "rail_viscous"
    assert d.missing[0].params["b"] == pytest.approx(5.5, rel=0.2)  # 0.5 nominal + 5 hidden


@pytest.mark.slow
def test_no_hidden_effect_in_jumping_data_reports_nothing(tmp_path_factory, ghent):
    logs = _make_logs(tmp_path_factory, {}, seed=4, experiments=("jumping",))
    eq, model = _analyse(logs, ghent.robot)
    assert diagnose(eq, model).missing == []
