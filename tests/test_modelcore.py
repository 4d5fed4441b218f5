"""HopperModel's compiled terms (C++, ``hopper_rt.core._modelcore``) against the Python path.

The Python/Pinocchio implementation in ``hopper_rt/core/model.py`` is the reference. Both paths
must give the same numbers to 1e-9 on every method of :class:`HopperModel`, at seeded random
states, over both robot files (Ghent, DFKI), the thesis's plant (no rotor inertia in the
dynamics), an added payload and the model without its inertial effects; and whole closed-loop
jumping runs must command the same torques, tick by tick, whichever path computes the
controller's terms.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from hopper_rt.core import compiled
from hopper_rt.core.model import HopperModel
from hopper_rt.core.sim import SimOptions, plant_robot
from hopper_rt.robots import load_robot
from hopper_rt.studies.scenario import run_jumping

TOLERANCE = 1e-9


# CI builds it (a missing build there must fail, not skip)
pytestmark = pytest.mark.skipif(
    importlib.util.find_spec(compiled.TERMS_CORE) is None and os.environ.get("CI") != "true",
    reason="the C++ terms are not built here (no C++ compiler at install time)")


def _child(script: str) -> list:
    """Run ``script`` in a fresh interpreter (the compiled path allowed); its JSON output."""
    env = {k: v for k, v in os.environ.items() if k != compiled.PURE_ENV}
    r = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True,
                       check=True)
    return json.loads(r.stdout)


def _robot(name: str):
    if name == "thesis":  # the thesis's plant: the actuator inertia kept out of the dynamics
        return plant_robot(load_robot("ghent").robot, SimOptions(plant="thesis"))
    return load_robot(name).robot


CASES = {
    "ghent": ("ghent", {}),
    "dfki": ("dfki", {}),
    "thesis": ("thesis", {}),
    "ghent_payload": ("ghent", {"extra_payload_kg": 4.5}),
    "dfki_no_inertial_effects": ("dfki", {"inertial_effects": False}),
}


@pytest.fixture(params=list(CASES), scope="module")
def pair(request):
    """The Python-path model and the compiled one, of the same robot."""
    name, kw = CASES[request.param]
    robot = _robot(name)
    py = HopperModel(robot, compiled_terms=False, **kw)
    cc = HopperModel(robot, **kw)
    if compiled.pure_requested():
        pytest.skip(f"{compiled.PURE_ENV} is set: the compiled terms are off")
    assert py.terms_core == "Python (asked for)"
    assert cc.terms_core == "compiled (C++)", cc.terms_core
    return py, cc


def _states(model: HopperModel, n: int, seed: int):
    """Seeded random (q, v, a, tau) over the joint limits (and a little beyond)."""
    rng = np.random.default_rng(seed)
    lo = model.model.lowerPositionLimit.copy()
    hi = model.model.upperPositionLimit.copy()
    lo[0], hi[0] = 0.0, 2.0 * (model.upper_length_m + model.lower_length_m)
    span = hi - lo
    for _ in range(n):
        q = lo - 0.1 * span + 1.2 * span * rng.random(3)
        v = rng.normal(0.0, [1.5, 6.0, 8.0])
        a = rng.normal(0.0, [20.0, 80.0, 120.0])
        tau = rng.normal(0.0, [50.0, 100.0, 100.0])
        yield q, v, a, tau


def _same(a, b, what):
    """Equal structure (arrays, lists, tuples, floats) and values within TOLERANCE."""
    if isinstance(a, (tuple, list)):
        assert type(a) is type(b) and len(a) == len(b), what
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{what}[{i}]")
        return
    if isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.shape == b.shape, what
    else:
        assert isinstance(a, float) and isinstance(b, float), (what, type(a), type(b))
    np.testing.assert_allclose(b, a, rtol=0, atol=TOLERANCE, err_msg=what)


METHODS = {  # every method of HopperModel that computes a term, and its arguments
    "mass_matrix": lambda q, v, a, tau: (q,),
    "mass_matrix_inverse": lambda q, v, a, tau: (q,),
    "bias": lambda q, v, a, tau: (q, v),
    "gravity_force": lambda q, v, a, tau: (q,),
    "inverse_dynamics": lambda q, v, a, tau: (q, v, a),
    "inverse_dynamics_dq": lambda q, v, a, tau: (q, v, a),
    "inverse_dynamics_terms": lambda q, v, a, tau: (q, v, a),
    "forward_dynamics": lambda q, v, a, tau: (q, v, tau),
    "com_height_rate": lambda q, v, a, tau: (q, v),
    "energy": lambda q, v, a, tau: (q, v),
    "foot_position_world": lambda q, v, a, tau: (q,),
    "knee_position_world": lambda q, v, a, tau: (q,),
    "foot_position_in_hip": lambda q, v, a, tau: (q,),
    "jacobian_foot_world": lambda q, v, a, tau: (q,),
    "foot_in_hip_and_jacobian": lambda q, v, a, tau: (q,),
    "jacobian_hip_world": lambda q, v, a, tau: (q,),
    "foot_drift_world": lambda q, v, a, tau: (q, v),
    "leg_terms": lambda q, v, a, tau: (q, v),
    "pinned_foot_terms": lambda q, v, a, tau: (q, v),
    "hip_height_from_foot": lambda q, v, a, tau: (q,),
    "neutral": lambda q, v, a, tau: (float(q[1]),),
}


def test_every_term_method_is_compared():
    public = {n for n, f in vars(HopperModel).items() if callable(f) and not n.startswith("_")}
    assert public - set(METHODS) == {"with_rotors", "tree_description"}


@pytest.mark.parametrize("method", list(METHODS))
def test_both_paths_agree_at_random_states(pair, method):
    py, cc = pair
    for k, (q, v, a, tau) in enumerate(_states(py, 200, seed=17)):
        args = METHODS[method](q, v, a, tau)
        _same(getattr(py, method)(*args), getattr(cc, method)(*args), f"{method} state {k}")


def test_results_are_the_callers_own(pair):
    # the compiled path writes into one buffer; what a method returns must not change after
    _, cc = pair
    q0, q1 = np.array([0.8, 0.4, -0.8]), np.array([0.5, 1.0, -2.0])
    J = cc.jacobian_foot_world(q0)
    M = cc.mass_matrix(q0)
    Mi, h, Jx, Jy, gx, gy = cc.pinned_foot_terms(q0, np.ones(3))
    before = (J.copy(), M.copy(), [list(r) for r in Mi], list(Jx))
    cc.jacobian_foot_world(q1)
    cc.mass_matrix(q1)
    cc.pinned_foot_terms(q1, -np.ones(3))
    np.testing.assert_array_equal(J, before[0])
    np.testing.assert_array_equal(M, before[1])
    assert [list(r) for r in Mi] == before[2] and list(Jx) == before[3]


def test_inputs_of_other_layouts_are_read_the_same(pair):
    # a strided view, a float32 copy, and an int array: what Pinocchio's bindings also take
    py, cc = pair
    big = np.array([[0.9, 0.0], [0.3, 0.0], [-0.7, 0.0]])
    strided = big[:, 0]
    _same(py.mass_matrix(strided), cc.mass_matrix(strided), "strided")
    v = np.array([1, -2, 3])
    _same(py.bias(strided, v), cc.bias(strided, v), "int v")


def test_the_output_buffer_is_allocated_once():
    core = HopperModel(load_robot("ghent").robot)._core
    if core is None:
        pytest.skip("the compiled terms are off here")
    out = core.out
    address = out.__array_interface__["data"][0]
    q, v = np.array([0.8, 0.4, -0.8]), np.array([0.1, 0.2, 0.3])
    core.pinned_foot_terms(q, v, 1)
    assert core.out.__array_interface__["data"][0] == address
    assert np.isfinite(out[:20]).all() and np.count_nonzero(out[:20]) > 10


def test_a_bad_tree_or_frame_is_refused():
    from hopper_rt.core import _modelcore

    model = HopperModel(load_robot("ghent").robot)
    tree = model.tree_description()
    bad = {**tree, "joints": [{**tree["joints"][0], "kind": "PX"}, *tree["joints"][1:]]}
    with pytest.raises(ValueError, match="joint kind PX"):
        _modelcore.ModelCore(bad)
    with pytest.raises(ValueError, match="armature must have 3 entries"):
        _modelcore.ModelCore({**tree, "armature": np.zeros(2)})
    core = _modelcore.ModelCore(tree)
    with pytest.raises(IndexError, match="no such frame"):
        core.placement(np.zeros(3), 99)


def test_which_path_runs_is_reported(monkeypatch):
    info = compiled.status(import_all=False)
    if compiled.pure_requested():
        assert info["terms"] == {"compiled": False, "reason": f"{compiled.PURE_ENV} is set"}
        return
    assert info["terms"] == {"compiled": True, "reason": ""}
    assert "; Pinocchio terms: C++" in compiled.describe(info)
    monkeypatch.setenv(compiled.TERMS_PYTHON_ENV, "1")
    model = HopperModel(load_robot("dfki").robot)
    assert model.terms_core == f"Python ({compiled.TERMS_PYTHON_ENV} is set)"
    info = compiled.status(import_all=False)
    assert not info["terms"]["compiled"]
    assert (f"; Pinocchio terms: Python ({compiled.TERMS_PYTHON_ENV} is set)"
            in compiled.describe(info))


def test_an_edited_source_runs_as_python():
    # the build records the SHA-256 of _modelcore.cpp and _pinmodel.hpp: an edit after it
    # (an editable install) must not run the stale extension
    script = (
        "import json\n"
        "import hopper_rt.core.compiled as c\n"
        "c._CHOOSER._manifest = {**c._CHOOSER.manifest(), c.TERMS_CORE: 'edited'}\n"
        "from hopper_rt.core.model import HopperModel\n"
        "from hopper_rt.robots import load_robot\n"
        "print(json.dumps([HopperModel(load_robot('ghent').robot).terms_core,"
        " c.status(import_all=False)['terms']]))\n")
    core, terms = _child(script)
    assert "source changed after the build" in core and core.startswith("Python (")
    assert not terms["compiled"] and "source changed" in terms["reason"]


def test_without_the_extension_the_python_path_runs():
    # an install without a C++ compiler has no _modelcore: the model still works, and says so
    script = (
        "import json, sys\n"
        "sys.modules['hopper_rt.core._modelcore'] = None  # import fails: not built\n"
        "import numpy as np\n"
        "import hopper_rt.core.compiled as c\n"
        "from hopper_rt.core.model import HopperModel\n"
        "from hopper_rt.robots import load_robot\n"
        "m = HopperModel(load_robot('ghent').robot)\n"
        "J = m.jacobian_foot_world(np.array([0.8, 0.4, -0.8])).tolist()\n"
        "print(json.dumps([m.terms_core, c.describe(c.status(import_all=False)), J]))\n")
    core, line, J = _child(script)
    assert core == "Python (the C++ terms are not built)"
    assert "; Pinocchio terms: Python (the C++ terms are not built)" in line
    reference = HopperModel(load_robot("ghent").robot, compiled_terms=False)
    np.testing.assert_allclose(J, reference.jacobian_foot_world(np.array([0.8, 0.4, -0.8])),
                               rtol=0, atol=TOLERANCE)


JUMPS = {  # robot, seconds, simulator settings
    "ghent": ("ghent", 2.5, {}),
    "dfki": ("dfki", 2.0, {}),
    "thesis": ("ghent", 2.5, {"plant": "thesis"}),
}


@pytest.mark.parametrize("case", list(JUMPS))
def test_whole_jumping_runs_command_the_same_torques(case, monkeypatch):
    if compiled.pure_requested():
        pytest.skip(f"{compiled.PURE_ENV} is set: the compiled terms are off")
    name, seconds, opts = JUMPS[case]
    rf = load_robot(name)
    controller = dataclasses.replace(rf.controller)

    def run():
        return run_jumping(rf.robot, controller, duration_s=seconds, limits=rf.safety.ground,
                           options=SimOptions(**opts), target=lambda t: 1.0 if t < 1.2 else 1.3)

    cc = run()
    monkeypatch.setenv(compiled.TERMS_PYTHON_ENV, "1")
    py = run()
    assert not py.failed and not cc.failed, (py.failed, cc.failed)
    assert cc.tau_cmd.shape == py.tau_cmd.shape and len(cc.t) > 1500
    for what in ("tau_cmd", "tau_out", "q", "v", "y_est"):
        np.testing.assert_allclose(getattr(cc, what), getattr(py, what), rtol=0,
                                   atol=TOLERANCE, err_msg=f"{case}: {what}")
    np.testing.assert_array_equal(cc.phase, py.phase)
    from hopper_rt.control.controller import Phase

    # it jumped: every hopping phase was reached (the stance ticks use pinned_foot_terms)
    assert {Phase.FLIGHT, Phase.TOUCHDOWN, Phase.LIFTOFF} <= set(py.phase.astype(int))
