"""The compiled core against the Python path: the same numbers, tick by tick.

The tick modules (``hopper_rt.core.compiled.COMPILED_MODULES``) have one source each; the
compiled path is Cython's translation of it. These tests check that translation: the same
scenarios run in two child processes, one on the compiled path and one with
``HOPPER_RT_PURE_PYTHON=1``, and every log row of every tick (commands, supervised outputs,
phase, estimate, latch and trip code) must agree to 1e-9. The scenarios cover every controller
phase (standing, flight, touchdown, lift-off, safe), both stance-force modes, raw and debounced
contact, both estimators, the trampoline and E_mult adaptation laws, two robots, and every case
of the fault matrix on every stage (each trip code, both trip actions). The supervisor is also
compared in-process on the property tests' random runs (its Python source loaded beside it).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
import test_safety
from hypothesis import given, settings

from hopper_rt.core import compiled

TOLERANCE = 1e-9

CHILD = r"""
import dataclasses, json, sys
import numpy as np
from hopper_rt.core.compiled import status
from hopper_rt.logs import store
from hopper_rt.robots import load_robot

rows = []
commit = store.MemoryLog.commit
def recording_commit(self):  # observes every committed row, changes nothing
    commit(self)
    rows.append(np.array(self.data[self.n - 1, :len(store.LOG_COLUMNS)], copy=True))
store.MemoryLog.commit = recording_commit

scenario, out = sys.argv[1], sys.argv[2]
if scenario == "faults":
    from hopper_rt.bringup.fault_matrix import run_matrix
    extra = run_matrix(load_robot("ghent"))
else:
    from hopper_rt.core.sim import SimOptions
    from hopper_rt.studies.scenario import run_jumping
    robot, duration, change = {
        "ghent": ("ghent", 2.5, {}),
        "thesis_raw_kalman": ("ghent", 2.5, {"stance_force_mode": "thesis",
                                             "estimator": "kalman", "contact": "raw"}),
        "trampoline_adapt": ("ghent", 2.5, {"trampoline": True, "adapt": True}),
        "dfki": ("dfki", 2.0, {}),
    }[scenario]
    rf = load_robot(robot)
    c = rf.controller
    if "contact" in change:
        c = dataclasses.replace(c, contact=dataclasses.replace(c.contact, mode="raw"))
    if "trampoline" in change:
        c = dataclasses.replace(c, trampoline=dataclasses.replace(c.trampoline, enabled=True))
    if "adapt" in change:
        c = dataclasses.replace(c, liftoff=dataclasses.replace(c.liftoff, adapt_e_mult=True))
    for key in ("stance_force_mode", "estimator"):
        if key in change:
            c = dataclasses.replace(c, **{key: change[key]})
    res = run_jumping(rf.robot, c, duration_s=duration, limits=rf.safety.stage("ground"),
                      options=SimOptions(actuator_limits="torque"),
                      target=lambda t: 1.0 if t < 1.2 else 1.3)
    extra = {"failed": res.failed, "clamps": res.clamps}
np.save(out, np.array(rows))
print(json.dumps({"path": status()["path"], "extra": extra}))
"""

# the fault matrix's scenario (70 s: the matrix in pure Python) is slow; in the default run the
# fused tick's fault runs (test_tick_fused.py) and the random supervisor runs below cover it
SCENARIOS = ["ghent", "thesis_raw_kalman", "trampoline_adapt", "dfki",
             pytest.param("faults", marks=pytest.mark.slow)]


def _child(scenario: str, out, pure: bool) -> tuple[dict, np.ndarray]:
    env = {k: v for k, v in os.environ.items() if k != compiled.PURE_ENV}
    if pure:
        env[compiled.PURE_ENV] = "1"
    env[compiled.SIM_PYTHON_ENV] = "1"  # the same plant in both: the tick's paths compared
    r = subprocess.run([sys.executable, "-c", CHILD, scenario, str(out)], env=env,
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout.strip().splitlines()[-1]), np.load(out)


def _compiled_expected() -> bool:
    """CI, and any machine whose install found a C compiler, runs the compiled path."""
    return os.environ.get("CI") == "true" or shutil.which(os.environ.get("CC", "cc")) is not None


def test_the_tick_modules_run_compiled_where_they_were_built():
    info = compiled.status()
    if compiled.pure_requested():
        assert info["path"] == "python" and set(info["python"]) == set(compiled.COMPILED_MODULES)
        assert compiled.describe(info).startswith("pure Python (HOPPER_RT_PURE_PYTHON")
        return
    if not _compiled_expected() and info["path"] == "python":
        pytest.skip(f"no C compiler here: {compiled.describe(info)}")
    assert info["path"] == "compiled", compiled.describe(info)
    for name in compiled.COMPILED_MODULES:
        assert sys.modules[name].__file__.endswith((".so", ".pyd")), name


def test_a_source_edited_after_the_build_runs_as_python(tmp_path):
    # the chooser compares each source with the hash the build recorded
    name = "hopper_rt.control.contact"
    if not compiled.status()["path"] == "compiled":
        pytest.skip("needs the compiled path")
    script = (
        "import json, sys\n"
        "import hopper_rt.core.compiled as c\n"
        "c._CHOOSER._manifest = {**c._CHOOSER.manifest(), sys.argv[1]: 'edited'}\n"
        "import importlib; importlib.import_module(sys.argv[1])\n"
        "print(json.dumps(c.status()))\n")
    env = {k: v for k, v in os.environ.items() if k != compiled.PURE_ENV}
    r = subprocess.run([sys.executable, "-c", script, name], env=env, capture_output=True,
                       text=True, check=True)
    info = json.loads(r.stdout)
    assert info["path"] == "mixed" and info["python"] == [name]
    assert "source changed after the build" in info["reasons"][name]


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_compiled_and_python_paths_agree_on_every_tick(scenario, tmp_path):
    a, rows_a = _child(scenario, tmp_path / "compiled.npy", pure=False)
    b, rows_b = _child(scenario, tmp_path / "python.npy", pure=True)
    assert b["path"] == "python"
    assert a["extra"] == b["extra"]
    assert rows_a.shape == rows_b.shape and rows_a.shape[0] > 1000
    from hopper_rt.logs.store import LOG_COLUMNS

    cols = LOG_COLUMNS
    timing = {cols.index(c) for c in ("lateness_us", "compute_us", "driver_us")}
    keep = [i for i in range(len(cols)) if i not in timing]
    x, y = rows_a[:, keep], rows_b[:, keep]
    with np.errstate(invalid="ignore"):  # inf - inf: an injected infinite value, in both
        same = (x == y) | (np.abs(x - y) <= TOLERANCE) | (np.isnan(x) & np.isnan(y))
    if not same.all():
        tick, col = np.argwhere(~same)[0]
        pytest.fail(f"{scenario}: first difference at row {tick}, column "
                    f"{cols[keep[col]]}: {x[tick, col]!r} vs {y[tick, col]!r}")
    if scenario == "faults":  # 7 trip codes, both trip actions (the random runs below: the rest)
        tripped = {r["tripped"] for r in a["extra"]}
        assert len(tripped - {None}) >= 7 and {r["trip_action"] for r in a["extra"]} == {
            "zero", "damp"}
    else:  # every hopping phase was reached
        from hopper_rt.control.controller import Phase

        phases = set(rows_a[:, cols.index("phase")].astype(int))
        assert {Phase.FLIGHT, Phase.TOUCHDOWN, Phase.LIFTOFF} <= phases, phases


PURE_SUPERVISOR = compiled.load_source("hopper_rt.safety.supervisor")


@settings(max_examples=200, deadline=None, database=None)
@given(test_safety.plausible_runs())
def test_supervisor_paths_agree_on_random_runs(ticks):
    from hopper_rt.safety.supervisor import Supervisor

    for limits in (test_safety.LIM, test_safety.DAMP):
        a, b = Supervisor(limits), PURE_SUPERVISOR.Supervisor(limits)
        for k, (q, dq, tau, estop, cmd) in enumerate(ticks):
            m = test_safety.meas(q=q, dq=dq, tau=tau, seq=k, t=k * 1e-3, estop=estop)
            out_a = a.check(m, np.array(cmd)).copy()
            out_b = b.check(m, np.array(cmd)).copy()
            np.testing.assert_allclose(out_a, out_b, rtol=0, atol=TOLERANCE)
        faults = [json.dumps([f.as_dict() for f in s.faults]) for s in (a, b)]  # NaN == NaN
        assert faults[0] == faults[1]
        assert a.clamp_counts == b.clamp_counts and a.latched == b.latched
