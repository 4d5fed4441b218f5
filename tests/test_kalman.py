import importlib.util
import pathlib

import numpy as np
import pytest

from hopper_rt.control.estimator import LegKinematics
from hopper_rt.control.kalman import KalmanHeightEstimator
from hopper_rt.core.model import HopperModel


def test_stance_tracks_kinematics(ghent):
    k = KalmanHeightEstimator(HopperModel(ghent.robot))
    k.reset(0.5, True)
    for i in range(200):
        y = 0.5 + 0.1 * np.sin(i * 1e-3 * 5)
        vy = 0.1 * 5 * np.cos(i * 1e-3 * 5)
        out = k.update(i * 1e-3, True, LegKinematics(height_m=y, vy_m_s=vy))
    assert out.y_m == pytest.approx(y, abs=1e-3)
    assert out.dy_m_s == pytest.approx(vy, abs=0.05)
    assert out.var_y < 1e-6 and not out.flight


def test_flight_prediction_includes_gravity_and_debounce(ghent):
    k = KalmanHeightEstimator(HopperModel(ghent.robot), beta0_1_s=0.0)
    k.reset(0.8, True)
    for i in range(50):  # stance moving up at 3 m/s
        k.update(i * 1e-3, True, LegKinematics(height_m=0.8 + 3 * i * 1e-3, vy_m_s=3.0))
    y0 = k.estimate.y_m
    out = k.update(0.050, False, LegKinematics())  # one open sample: still stance (debounce)
    assert not out.flight
    for i in range(51, 351):
        out = k.update(i * 1e-3, False, LegKinematics())
    assert out.flight
    t = 0.301
    assert out.y_m == pytest.approx(y0 + 3 * t - 0.5 * 9.81 * t * t, abs=0.02)
    assert out.var_y > 1e-7  # uncertainty grows without measurements


def test_filter_is_several_times_better_than_ballistic_with_friction():
    spec = importlib.util.spec_from_file_location(
        "estimator_accuracy", pathlib.Path(__file__).parents[1] / "tools" /
        "estimator_accuracy.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    r = mod.measure(2.28, seconds=10.0)
    assert r["jumps"] >= 5
    assert r["ratio"] > 10.0
    # it learns the rail friction it was not told (it starts from the nominal 0.5 N s/m)
    assert r["kalman_rail_friction_n_s_m"] == pytest.approx(2.28, rel=0.15)
