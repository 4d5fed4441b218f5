"""Mutation test of the safety supervisor: each check, removed in turn, must be noticed.

Every check in ``safety/supervisor.py`` sits between ``# check: NAME`` and ``# end check:
NAME``. For each one a mutant module is compiled with that block replaced by ``pass``, and the
supervisor tests of ``tests/test_safety.py`` that need no fixture (the unit tests, then the
property tests) run against the mutant's ``Supervisor``: at least one must fail.
"""

from __future__ import annotations

import inspect
import itertools
import re
import sys
import types
from pathlib import Path

import pytest
import test_safety
from hypothesis import Phase, given, settings

import hopper_rt.safety.supervisor as real

SOURCE = Path(real.__file__).read_text()
CHECKS = re.findall(r"^\s*# check: (\w+)$", SOURCE, flags=re.M)


def mutant(name: str) -> type:
    """The supervisor with the check ``name`` removed."""
    out, skipping = [], False
    for line in SOURCE.splitlines():
        stripped = line.strip()
        if stripped == f"# check: {name}":
            skipping = True
            out.append(line[: len(line) - len(line.lstrip())] + "pass")
            continue
        if stripped == f"# end check: {name}":
            skipping = False
            continue
        if not skipping:
            out.append(line)
    mod = types.ModuleType(f"supervisor_without_{name}")
    sys.modules[mod.__name__] = mod  # dataclasses look their module up
    try:
        exec(compile("\n".join(out), mod.__name__, "exec"), mod.__dict__)  # noqa: S102
    finally:
        del sys.modules[mod.__name__]
    return mod.Supervisor


def _cases(fn):
    """A test function's parametrized calls (kwargs), or one call without arguments."""
    marks = [m for m in getattr(fn, "pytestmark", []) if m.name == "parametrize"]
    if not marks:
        return [{}]
    names, values = marks[0].args[0], marks[0].args[1]
    names = [n.strip() for n in names.split(",")]
    return [dict(zip(names, v if len(names) > 1 else (v,), strict=True)) for v in values]


def _tests(kind: str):
    for name, fn in sorted(vars(test_safety).items()):
        if not name.startswith("test_") or not callable(fn):
            continue
        hyp = hasattr(fn, "hypothesis")
        if any(m.name == "slow" for m in getattr(fn, "pytestmark", [])):
            continue
        params = set(inspect.signature(fn).parameters) - {"ticks"}
        params -= set(itertools.chain.from_iterable(c.keys() for c in _cases(fn)))
        if params or name == "test_property_strategy_is_mostly_unlatched":
            continue  # needs fixtures (robot files, folders): not a supervisor unit test
        if (kind == "property") == hyp:
            yield name, fn


def _no_shrink(fn):
    """The property test as it is, but a failure is not shrunk (a mutant's counterexample need
    not be minimal, and shrinking one can take minutes)."""
    inner = fn.hypothesis.inner_test
    return settings(max_examples=300, deadline=None, database=None,
                    phases=[Phase.generate])(given(test_safety.plausible_runs())(inner))


UNIT = list(_tests("unit"))
PROPERTY = [(name, _no_shrink(fn)) for name, fn in _tests("property")]


def _first_failure(monkeypatch, cls, tests) -> str | None:
    monkeypatch.setattr(test_safety, "Supervisor", cls)
    for name, fn in tests:
        for kwargs in _cases(fn):
            try:
                fn(**kwargs)
            except Exception as err:  # noqa: BLE001 - any failure is the mutant being caught
                return f"{name}{kwargs or ''}: {type(err).__name__}"
    return None


def test_every_check_is_marked():
    assert len(CHECKS) == len(set(CHECKS)) >= 20
    assert UNIT and PROPERTY


def test_the_real_supervisor_passes_the_battery(monkeypatch):
    assert _first_failure(monkeypatch, real.Supervisor, UNIT) is None


@pytest.mark.parametrize("check", CHECKS)
def test_removing_a_check_fails_a_test(monkeypatch, check):
    cls = mutant(check)
    caught = _first_failure(monkeypatch, cls, UNIT) or _first_failure(monkeypatch, cls,
                                                                        PROPERTY)
    assert caught, f"the supervisor without '{check}' passes every test"
