"""hopper diagnose against the noise floor: statistics, practical minimums, selection, verdict,
and validation on another engine (MuJoCo) with data no one here simulated."""

import dataclasses
import math

import numpy as np
import pytest

from hopper_rt.calib.data import noise_std, prepare
from hopper_rt.calib.diagnose import diagnose, fit_delay
from hopper_rt.calib.residual import build_equations
from hopper_rt.calib.stats import integrated_autocorrelation, make_blocks, paired_z
from hopper_rt.calib.synth import synthesize, write_synth
from hopper_rt.calib.validation import (
    CI_CASES,
    PROBE,
    PROBE_CI_CASES,
    PROBE_KNOWN_LIMITS,
    TUNING,
    VALIDATION,
    check,
    engine_robot,
    expected_effects,
    generate,
)
from hopper_rt.core.effects import EFFECTS, make_effect
from hopper_rt.core.model import HopperModel
from hopper_rt.logs.store import read_log
from hopper_rt.robots import load_robot


def _equations(paths, robot):
    model = HopperModel(robot)
    return build_equations([prepare(read_log(p), model) for p in paths], model), model


# --- statistics -------------------------------------------------------------------------------

def test_folds_are_contiguous_and_hold_every_log():
    t = np.concatenate([np.arange(0, 40, 0.005), np.arange(0, 20, 0.005)])
    seg = np.concatenate([np.zeros(8000, int), np.ones(4000, int)])
    b = make_blocks(t, seg, n_folds=5, blocks_per_fold=8)
    assert b.n_blocks == 80  # 40 blocks of 1 s and 40 of 0.5 s: the median is reported
    assert b.block_seconds == pytest.approx(0.75, rel=0.01)
    for k in range(5):
        for s in (0, 1):
            ts = t[(b.fold == k) & (seg == s)]
            # one contiguous stretch: the k-th fifth of that log
            dur = 40.0 if s == 0 else 20.0
            assert ts.min() >= k * dur / 5 - 0.01 and ts.max() <= (k + 1) * dur / 5 + 0.01
            assert len(ts) > 0
    assert np.all(np.diff(b.block[seg == 0]) >= 0)  # blocks follow time
    assert np.array_equal(b.block_fold[b.block], b.fold)


def test_integrated_autocorrelation_of_an_ar1_series():
    rng = np.random.default_rng(3)
    for phi in (0.0, 0.5, 0.9):
        x = np.zeros(200_000)
        e = rng.normal(size=x.size)
        for i in range(1, x.size):
            x[i] = phi * x[i - 1] + e[i]
        assert integrated_autocorrelation(x) == pytest.approx((1 + phi) / (1 - phi), rel=0.1)


def test_paired_block_statistic():
    rng = np.random.default_rng(4)
    assert paired_z(np.zeros(40)) == 0.0
    assert abs(paired_z(rng.normal(0.0, 1.0, 40))) < 3.0
    # every block better, by amounts that vary a lot: the rank test is sure of it
    assert paired_z(rng.lognormal(0.0, 2.0, 40)) > 5.0
    assert paired_z(-rng.lognormal(0.0, 2.0, 40)) < -5.0


def test_noise_std_from_the_signal_itself():
    rng = np.random.default_rng(5)
    t = np.arange(0, 20, 1e-3)
    smooth = 0.6 * np.sin(2 * np.pi * 0.3 * t) + 0.1 * np.sin(2 * np.pi * 2.1 * t)
    assert noise_std(smooth + rng.normal(0, 0.3, t.size)) == pytest.approx(0.3, rel=0.05)
    step = 2 * np.pi / 2 ** 17  # a 17-bit encoder: uniform quantization error
    assert noise_std(np.round(smooth / step) * step) == pytest.approx(step / math.sqrt(12),
                                                                      rel=0.1)
    # rare steps (impacts, controller switches) do not count
    steps = smooth + rng.normal(0, 0.3, t.size) + 20.0 * (t > 10)
    assert noise_std(steps) == pytest.approx(0.3, rel=0.05)


# --- the effect library's practical minimums ----------------------------------------------------

def test_every_effect_declares_its_practical_minimum_with_a_reason():
    for name, cls in EFFECTS.items():
        assert cls.practical_reason, name
        if name != "torque_saturation":  # a limit counts only inside the measured range
            assert cls.practical_min and set(cls.practical_min) <= {p.name for p in cls.params}
    assert EFFECTS["torque_scale"].practical_min["hip"] == 0.02  # 2 %
    assert EFFECTS["delay"].practical_min["seconds"] == 0.002  # 2 control periods


def test_constraint_coulomb_holds_at_rest_and_slides_with_the_sign():
    from hopper_rt.core.effects import Samples

    e = make_effect("joint_coulomb", {"hip": 3.0, "knee": 5.0, "variant": "constraint"})
    v = np.array([[0, 0.5, -0.01], [0, -0.3, 0.2]])
    s = Samples(np.zeros((2, 3)), v, np.zeros((2, 3)), np.zeros((2, 2)))
    f = np.einsum("nip,p->ni", e.sliding_regressor(s), e.theta)
    assert f[0, 1] == -3.0 and f[0, 2] == 0.0  # knee at rest: held, not pushed
    assert f[1, 1] == 3.0 and f[1, 2] == -5.0
    b = e.stick_bound(s)
    assert b[0, 2] == 5.0 and b[0, 1] == 0.0 and not b[1].any()
    smooth = make_effect("joint_coulomb", {"hip": 3.0, "knee": 5.0})
    assert not smooth.stick_bound(s).any()


# --- own simulator: floor, logging convention, minimums, verdict ---------------------------------

@pytest.fixture(scope="module")
def own_hanging(tmp_path_factory):
    rf = load_robot("ghent")
    folder = tmp_path_factory.mktemp("own")
    out = {}
    for name, hidden in (("clean", {}), ("scale1", {"torque_scale": {"hip": 1.01, "knee": 1.01}}),
                         ("coulomb", {"joint_coulomb": {"hip": 3.0, "knee": 4.0}})):
        cols = synthesize(rf.robot, rf.controller, "hanging", 20.0, 7, hidden,
                          limits=rf.safety.stage("ground"))
        out[name] = (str(write_synth(folder / f"{name}.csv", cols)), cols)
    return out


def test_the_floor_estimated_from_the_data_is_the_true_models_residual(own_hanging, tmp_path):
    """Our simulator with nothing hidden: the residual against the true model is noise only
    (the sensors', and the controller's response to it), and the floor estimated from the logs'
    own noise says how much, hanging and in the squat's stance."""
    rf = load_robot("ghent")
    squat = write_synth(tmp_path / "squat.csv",
                        synthesize(rf.robot, rf.controller, "squat", 20.0, 8, {},
                                      limits=rf.safety.stage("ground")))
    eq, model = _equations([own_hanging["clean"][0], str(squat)], rf.robot)
    rms, floor = eq.rms(), eq.floor()
    for nm in ("hip", "knee", "stance_power"):
        assert floor[nm] == pytest.approx(rms[nm], rel=0.05), (nm, floor, rms)
    hang, stance = eq.segments
    assert hang.noise.tau_source == "measured - commanded"
    assert hang.noise.tau_nm == pytest.approx([0.5, 0.5], rel=0.05)  # SensorNoise.realistic
    # the squat's stiff stance impedance turns velocity noise into real torque
    assert np.all(stance.noise.tau_applied_nm > 4 * hang.noise.tau_applied_nm)


def test_logging_convention_gives_zero_delay(own_hanging, tmp_path):
    """The interchange CSV's convention: row k's torque was held over [t_k-1, t_k], its command
    acts over [t_k, t_k+1). Written that way the fitted delay is 0; with the torque column one
    row early (the other convention) it is one period, which shows the check can fail."""
    robot = load_robot("ghent").robot
    eq, model = _equations([own_hanging["clean"][0]], robot)
    assert abs(fit_delay(eq, model)) < 0.25e-3
    cols = dict(own_hanging["clean"][1])
    for j in ("hip", "knee"):
        early = cols[f"tau_{j}"].copy()
        early[:-1] = cols[f"tau_cmd_{j}"][:-1]  # row k: the command of row k, not of row k-1
        cols[f"tau_{j}"] = early
    shifted = write_synth(tmp_path / "early.csv", cols)
    eq2, _ = _equations([str(shifted)], robot)
    assert fit_delay(eq2, model) == pytest.approx(1e-3, abs=0.25e-3)


def test_a_change_below_the_practical_minimum_is_not_reported(own_hanging):
    eq, model = _equations([own_hanging["scale1"][0]], load_robot("ghent").robot)
    d = diagnose(eq, model)
    assert d.missing == []
    ts = next(c for c in d.candidates if c.effect == "torque_scale")
    assert ts.params["hip"] == pytest.approx(1.01, abs=0.004)  # it is seen ...
    assert "practical minimum" in ts.reason and "2 %" in ts.reason  # ... and why not added
    assert d.verdict == "explained"


def test_verdicts(own_hanging):
    robot = load_robot("ghent").robot
    eq, model = _equations([own_hanging["clean"][0]], robot)
    d = diagnose(eq, model)
    assert d.verdict == "explained" and d.verdict_text.startswith("explained: the model explains")
    assert "noise floor" in d.verdict_text
    eq, model = _equations([own_hanging["coulomb"][0]], robot)
    d = diagnose(eq, model)
    assert d.verdict == "missing" and [c.effect for c in d.missing] == ["joint_coulomb"]
    assert "falls from" in d.verdict_text
    # the same data with Coulomb friction left out of the library: nothing accounts for it
    names = [n for n in EFFECTS if n != "joint_coulomb"]
    d = diagnose(eq, model, candidates=names)
    assert d.verdict == "unexplained", d.verdict_text
    assert d.where[0]["ratio"] > 3 and "direction of motion" in d.where[0]["follows"]
    assert "record" in d.verdict_text and "next" in d.verdict_text


# --- another engine: MuJoCo ----------------------------------------------------------------------

def test_case_sets_are_separate():
    """The validation set is not the tuning set: other seeds, other values."""
    tune_seeds = {c.seed for c in TUNING} | {c.seed + 500 for c in TUNING}
    val_seeds = {c.seed for c in VALIDATION} | {c.seed + 500 for c in VALIDATION}
    assert not tune_seeds & val_seeds
    tune = {c.name: c.hidden for c in TUNING}
    for c in VALIDATION:
        if c.hidden and c.name in tune:
            assert c.hidden != tune[c.name], c.name
    assert sum(1 for c in VALIDATION if not c.hidden) >= 2
    assert sum(1 for c in VALIDATION if len(c.hidden) >= 2) >= 3


def test_the_probe_set_is_a_third_set():
    """The reviewer's probe set shares no seed with the other two and holds what they lack."""
    seeds = {c.seed for c in TUNING + VALIDATION} | {c.seed + 500 for c in TUNING + VALIDATION}
    assert not seeds & ({c.seed for c in PROBE} | {c.seed + 500 for c in PROBE})
    others = {name for c in TUNING + VALIDATION for name in c.hidden}
    assert {"joint_viscous", "backlash"} <= {n for c in PROBE for n in c.hidden} - others
    assert sum(1 for c in PROBE if len(c.hidden) >= 3) >= 1
    assert {c.engine for c in PROBE} == {"mujoco", "pybullet"}
    robot = load_robot("ghent").robot
    # a 1-period delay is below the delay's practical minimum: the check expects nothing
    assert expected_effects(next(c for c in PROBE if c.name == "delay-1"), robot) == []
    assert expected_effects(next(c for c in PROBE if c.name == "delay-3"), robot) == ["delay"]


def _run_case(case, folder):
    rf = load_robot("ghent")
    paths = generate(case, rf.robot, rf.controller, folder, limits=rf.safety.stage("ground"))
    eq, model = _equations(paths, engine_robot(rf.robot, case.engine))
    d = diagnose(eq, model)
    return rf, paths, d, check(case, rf.robot, d)


@pytest.mark.parametrize(("set_name", "name"), [("validation", n) for n in CI_CASES]
                         + [("probe", n) for n in PROBE_CI_CASES])
def test_mujoco_representative_cases(set_name, name, tmp_path):
    """A clean case and a combination from the validation set, and the probe set's three-effect
    case (encoder offset + payload + torque scale), on 20 s logs (CI)."""
    cases = VALIDATION if set_name == "validation" else PROBE
    case = dataclasses.replace(next(c for c in cases if c.name == name), seconds=20.0)
    rf, paths, d, res = _run_case(case, tmp_path)
    assert res["exact"], (res["found"], d.verdict_text)
    assert res["values_ok"], res["values"]
    assert res["at_floor"], res["after_vs_floor"]
    assert d.verdict == ("explained" if not case.hidden else "missing")
    assert 0.005 < d.contact["rolling_radius_m"] < 0.015  # MuJoCo's 1 cm sphere rolls


@pytest.mark.slow
def test_mujoco_validation_set(tmp_path):
    """The whole validation set (40 s logs): the issue's 'done when'."""
    from hopper_rt.calib.compare import compare
    from hopper_rt.calib.modelfile import write_model

    results = []
    for case in VALIDATION:
        rf, paths, d, res = _run_case(case, tmp_path)
        fixed = write_model(rf, d.corrected_effects, tmp_path / f"{case.name}.toml",
                            contact=d.corrected_contact)
        m2 = HopperModel(load_robot(path=fixed).robot)
        after, _ = compare([prepare(read_log(p), m2) for p in paths], m2)
        res["compare"] = {k: after["residual_rms"][k] / d.floor[k] for k in d.floor}
        results.append(res)
    clean = [r for r in results if not r["hidden"]]
    effects = [r for r in results if r["hidden"]]
    assert all(not r["found"] for r in clean), clean
    good = [r for r in effects if r["exact"] and r["values_ok"]]
    assert len(good) >= math.ceil(0.9 * len(effects)), [(r["case"], r["found"], r["values"])
                                                         for r in effects if r not in good]
    assert all(max(r["compare"].values()) <= 1.5 for r in results), [
        (r["case"], r["compare"]) for r in results]


@pytest.mark.slow
def test_mujoco_and_pybullet_probe_set(tmp_path):
    """The reviewer's probe set (40 s logs): nothing invented anywhere; exactly the effects
    above their minimums, values within 25 % and compare at its floor except the known limits."""
    from hopper_rt.calib.compare import compare
    from hopper_rt.calib.modelfile import write_model

    for case in PROBE:
        rf, paths, d, res = _run_case(case, tmp_path)
        assert set(res["found"]) <= set(res["expected"]), (case.name, res["found"])
        if case.name in PROBE_KNOWN_LIMITS:
            continue
        assert res["exact"] and res["values_ok"], (case.name, res["found"], res["values"])
        nominal = engine_robot(rf.robot, case.engine).effects.to_table()
        base = write_model(rf, nominal, tmp_path / f"{case.name}_nominal.toml")
        fixed = write_model(load_robot(path=base), d.corrected_effects,
                            tmp_path / f"{case.name}.toml", contact=d.corrected_contact)
        m2 = HopperModel(load_robot(path=fixed).robot)
        after, _ = compare([prepare(read_log(p), m2) for p in paths], m2)
        assert max(after["residual_vs_floor"].values()) <= 1.5, (case.name, after)
