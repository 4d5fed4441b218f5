import pytest

from hopper_rt.core.errors import ModelFileError
from hopper_rt.robots import builtin_robots, load_robot


def test_builtin_robots_load():
    assert {"ghent", "dfki"} <= set(builtin_robots())
    g = load_robot("ghent").robot
    assert g.geometry.upper_length_m == 0.45 and g.geometry.lower_length_m == 0.45
    assert (g.base.mass_kg, g.upper_leg.mass_kg, g.lower_leg.mass_kg) == (6.66, 5.57, 0.97)
    assert g.upper_leg.com_from_joint_m == pytest.approx(-0.04036)
    assert g.lower_leg.com_from_joint_m == pytest.approx(0.17863)
    assert g.actuator.clutch_slip_torque_nm == 270 and g.actuator.gear_ratio == 19
    assert g.actuator.speed_limit_rpm == 57 and g.actuator.inertia_kg_m2 == 0.43
    # nominal effects: exactly these, nothing else
    assert g.effects == {"joint_viscous": {"hip": 5.0, "knee": 5.0}, "rail_viscous": {"b": 0.5},
                         "armature": {"hip": 0.43, "knee": 0.43}}
    d = load_robot("dfki").robot
    assert d.geometry.upper_length_m == 0.15 and d.total_mass_kg == pytest.approx(2.323)


def _write(tmp_path, text):
    p = tmp_path / "robot.toml"
    p.write_text(text)
    return p


@pytest.fixture
def ghent_text():
    from importlib import resources
    return (resources.files("hopper_rt") / "robots" / "ghent.toml").read_text()


def test_unknown_key_names_key_and_file(tmp_path, ghent_text):
    p = _write(tmp_path, ghent_text.replace("[base]", "[base]\ncolour = 3"))
    with pytest.raises(ModelFileError) as e:
        load_robot(path=p)
    assert "base.colour" in str(e.value) and str(p) in str(e.value)
    assert "unknown key" in str(e.value)


def test_negative_mass_rejected(tmp_path, ghent_text):
    p = _write(tmp_path, ghent_text.replace("mass_kg = 5.57", "mass_kg = -5.57"))
    with pytest.raises(ModelFileError, match=r"upper_leg\.mass_kg"):
        load_robot(path=p)


def test_missing_length_rejected(tmp_path, ghent_text):
    p = _write(tmp_path, ghent_text.replace("lower_length_m = 0.45\n", ""))
    with pytest.raises(ModelFileError, match=r"geometry\.lower_length_m.*missing"):
        load_robot(path=p)


def test_unknown_effect_and_parameter(tmp_path, ghent_text):
    p = _write(tmp_path, ghent_text + "\n[effects.magic]\nx = 1\n")
    with pytest.raises(ModelFileError, match=r"effects\.magic.*unknown effect"):
        load_robot(path=p)
    p = _write(tmp_path, ghent_text.replace("b = 0.5", "b = 0.5\nc = 1.0"))
    with pytest.raises(ModelFileError, match=r"effects\.rail_viscous\.c"):
        load_robot(path=p)


def test_controller_value_out_of_range(tmp_path, ghent_text):
    assert "omega_rad_s = 16.0\nzeta = 0.8" in ghent_text
    p = _write(tmp_path, ghent_text.replace("omega_rad_s = 16.0\nzeta = 0.8",
                                            "omega_rad_s = 16.0\nzeta = -1.0"))
    with pytest.raises(ModelFileError, match=r"controller\.touchdown\.zeta"):
        load_robot(path=p)


def test_syntax_error_names_file(tmp_path):
    p = _write(tmp_path, "name = \n")
    with pytest.raises(ModelFileError, match="robot.toml"):
        load_robot(path=p)


# --- limits: required, and within what the robot is rated for ------------------------------
def _without_safety(text):
    return text[: text.index("# Safety limits per bring-up stage")]


def test_a_file_without_its_safety_tables_does_not_load(tmp_path):
    # before: a dfki file without [safety] loaded with Ghent's 20/40/120/270 N m limits
    from importlib import resources

    dfki = (resources.files("hopper_rt") / "robots" / "dfki.toml").read_text()
    p = _write(tmp_path, _without_safety(dfki))
    with pytest.raises(ModelFileError, match=r"key 'safety': missing required tables"):
        load_robot(path=p)
    p = _write(tmp_path, dfki.replace("[safety.hanging]", "[safety.hanging_]"))
    with pytest.raises(ModelFileError, match=r"safety\.(hanging_.*unknown|hanging.*missing)"):
        load_robot(path=p)
    i = dfki.index("[safety.ground]")
    p = _write(tmp_path, dfki[:i] + dfki[i:].replace("stall_limit_s = 0.05", "", 1))
    with pytest.raises(ModelFileError, match=r"safety\.ground\.stall_limit_s.*missing"):
        load_robot(path=p)


@pytest.mark.parametrize("stage,old,new,key,words", [
    ("ground", "torque_limit_nm = 265.0", "torque_limit_nm = 1e9", "torque_limit_nm",
     "above the actuator's rated 270.0 N m"),
    ("hanging", "trip_torque_nm = 150.0", "trip_torque_nm = 300.0", "trip_torque_nm",
     "above the actuator's rated"),
    ("hanging", "velocity_limit_rad_s = 3.0", "velocity_limit_rad_s = 10.0",
     "velocity_limit_rad_s", "above the actuator's rated 5.969 rad/s"),
    ("ground", "velocity_limit_rad_s = 23.0", "velocity_limit_rad_s = 30.0",
     "velocity_limit_rad_s", "above 4 x the actuator's rated"),
    ("dummy", "hip_rad = [-0.6, 1.6]", "hip_rad = [-0.6, 2.0]", "hip_rad",
     "outside the joint limits"),
])
def test_limits_outside_the_ratings_are_refused(tmp_path, ghent_text, stage, old, new, key,
                                                 words):
    # before: a ground torque limit of 1e9 N m (actuator rated 270) was accepted
    i = ghent_text.index(f"[safety.{stage}]")
    j = ghent_text.index(old, i)
    p = _write(tmp_path, ghent_text[:j] + new + ghent_text[j + len(old):])
    with pytest.raises(ModelFileError) as e:
        load_robot(path=p)
    assert f"safety.{stage}.{key}" in str(e.value) and words in str(e.value)


@pytest.mark.parametrize("old,new,key", [
    ("mass_kg = 6.66", "mass_kg = 6.66e6", "base.mass_kg"),
    ("upper_length_m = 0.45", "upper_length_m = 45.0", "geometry.upper_length_m"),
    ("com_from_joint_m = 0.17863", "com_from_joint_m = 0.9", "lower_leg.com_from_joint_m"),
])
def test_absurd_masses_and_lengths_are_refused_with_the_key(tmp_path, ghent_text, old, new, key):
    p = _write(tmp_path, ghent_text.replace(old, new))
    with pytest.raises(ModelFileError, match=key.replace(".", r"\.")):
        load_robot(path=p)


def test_an_encoder_jump_below_what_the_velocity_limit_allows_is_refused(tmp_path, ghent_text):
    i = ghent_text.index("[safety.ground]")
    j = ghent_text.index("encoder_jump_rad = 0.05", i)
    p = _write(tmp_path, ghent_text[:j] + "encoder_jump_rad = 0.01" + ghent_text[j + 23:])
    with pytest.raises(ModelFileError, match=r"safety\.ground\.encoder_jump_rad.*less than the "
                                             r"velocity limit allows"):
        load_robot(path=p)
