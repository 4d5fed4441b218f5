import numpy as np
import pytest

from hopper_rt.robot import load_robot


@pytest.fixture(scope="session")
def ghent():
    return load_robot("ghent")


@pytest.fixture(scope="session")
def dfki():
    return load_robot("dfki")


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
