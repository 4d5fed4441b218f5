import json
import subprocess
import sys

import numpy as np
import pytest

from hopper_rt.robots import load_robot


@pytest.fixture(scope="session")
def ghent():
    return load_robot("ghent")


@pytest.fixture(scope="session")
def dfki():
    return load_robot("dfki")


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def hopper():
    """``hopper(*args)`` runs the ``hopper`` command line in a child process and checks that it
    succeeded (showing its stderr if not); returns the parsed result with ``--json``."""

    def run(*args, timeout=300):
        r = subprocess.run([sys.executable, "-m", "hopper_rt.app.main", *map(str, args)],
                           capture_output=True, text=True, timeout=timeout)
        assert r.returncode == 0, r.stderr
        return json.loads(r.stdout) if "--json" in args else r

    return run
