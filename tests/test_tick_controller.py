"""The compiled tick's phase controller (C++ ``ControllerCore``) against its Python reference.

``hopper_rt/control/controller.py`` is the reference (run here from its ``.py`` source,
:func:`hopper_rt.core.compiled.load_source`, whichever path the package runs). The C++ twin in
``hopper_rt/core/_tick_controller.cpp`` computes every expression in the same order (no fused
multiply-add in the build), so the comparison is EXACT: the torque of every call, and after
every call the whole state (every field of ControllerState, ``_q3``, ``_v3``, ``_Jx``, ``_Jy``
and ``kin``, read back with ``store``), bit for bit (NaN equal to NaN).

Streams: closed-loop jumping runs on the simulated rig (the Python controller in the loop, the
same calls fed to the C++ core each tick) for both robot files and every controller mode, a
supervisor trip, STANDING and IDLE; and seeded random streams over every combination of the
modes, from random states, with random resets, trips, targets and set-points. Each scenario
asserts the paths it is there for (phases, transitions, counters), and the Python reference's
per-tick code is traced: every one of its lines must have run in these streams.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
import os
import sys
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest

from hopper_rt.control.contact import ContactGains
from hopper_rt.control.estimator import HeightEstimate
from hopper_rt.core import compiled
from hopper_rt.core.model import HopperModel
from hopper_rt.core.sim import SimOptions, Simulator, plant_robot
from hopper_rt.drivers.sim import SimDriver
from hopper_rt.robots import load_robot
from hopper_rt.runtime.pipeline import build_estimator, build_runtime
from hopper_rt.studies.scenario import study_limits

EXT, WHY = compiled.terms_core()
BUILT = EXT is not None and hasattr(EXT, "ControllerCore")

ASKED_PYTHON = compiled.pure_requested() or compiled.flag_set(compiled.TERMS_PYTHON_ENV)
"""The Python path was asked for (the suite's pure-Python run): nothing to compare with."""

# CI builds it (a missing build there must fail, not skip)
pytestmark = pytest.mark.skipif(
    not BUILT and (ASKED_PYTHON or os.environ.get("CI") != "true"),
    reason=f"no C++ controller to compare with: {WHY or 'no ControllerCore in the build'}")

REF = compiled.load_source("hopper_rt.control.controller")
"""The Python reference, from its source (traceable, and the same law whatever path runs)."""
Phase = REF.Phase
PHASES = {int(p) for p in Phase}

STATE_FIELDS = tuple(f.name for f in dataclasses.fields(REF.ControllerState))
KIN_FIELDS = ("height_m", "vy_m_s", "foot_x_m", "foot_vx_m_s", "com_offset_m", "com_rate_m_s")
EST_FIELDS = tuple(f.name for f in dataclasses.fields(HeightEstimate))

TRACED = ("kinematics", "reset", "force_safe", "_enter", "update", "_stance_maps",
          "_null_horizontal_force", "touchdown_min_force_n", "_contact_consistent",
          "_add_foot", "current_height_m", "energy_shaping_force", "_on_touchdown")
"""The reference's per-tick code (Controller's methods the C++ core ports), traced."""
TRACED_FUNCTIONS = ("_dot3", "_within_budget")


# --- the two sides -------------------------------------------------------------------------------
def _bits(x: Any) -> Any:
    """A value compared bit for bit (floats by their hex form: -0.0 is not 0.0; NaN is NaN)."""
    if x is None:
        return None
    if isinstance(x, (float, np.floating)):
        return "nan" if math.isnan(x) else float(x).hex()
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    return tuple(_bits(v) for v in x)


SNAPSHOT_FIELDS = (*STATE_FIELDS[:-1], "tau_nm[0]", "tau_nm[1]",
                   *(f"{a}[{i}]" for a in ("_q3", "_v3", "_Jx", "_Jy") for i in range(3)),
                   *(f"kin.{k}" for k in KIN_FIELDS))
"""The names of a snapshot's values (ControllerState's fields, tau_nm last, then the rest)."""
assert STATE_FIELDS[-1] == "tau_nm"


def snapshot(ctl: Any) -> bytes:
    """Everything a controller remembers between ticks, as the bytes of float64 values in
    :data:`SNAPSHOT_FIELDS` order (bit for bit; phase, flags and counters as floats)."""
    s, k = ctl.state, ctl.kin
    values = [float(getattr(s, name)) for name in STATE_FIELDS[:-1]]
    values += [*s.tau_nm.tolist(), *ctl._q3.tolist(), *ctl._v3.tolist(), *ctl._Jx, *ctl._Jy]
    values += [getattr(k, f) for f in KIN_FIELDS]
    return np.array(values, dtype=np.float64).tobytes()


def unpack(snap: bytes) -> dict[str, float]:
    return dict(zip(SNAPSHOT_FIELDS, np.frombuffer(snap, dtype=np.float64).tolist(),
                    strict=True))


def new_controller(model: HopperModel, cfg: Any) -> Any:
    return REF.Controller(model, cfg)


class PySide:
    """The reference: a Python Controller."""

    def __init__(self, ctl: Any) -> None:
        self.ctl = ctl

    def kinematics(self, q: np.ndarray, dq: np.ndarray) -> tuple[float, ...]:
        k = self.ctl.kinematics(q, dq)
        return tuple(getattr(k, f) for f in KIN_FIELDS)

    def update(self, t: float, q: np.ndarray, dq: np.ndarray, contact: bool,
               est: HeightEstimate, own_kin: bool) -> np.ndarray:
        return self.ctl.update(t, q, dq, contact, est, self.ctl.kin if own_kin else None).copy()

    def force_safe(self, t: float) -> None:
        self.ctl.force_safe(t)

    def reset(self, phase: int, t: float) -> None:
        self.ctl.reset(Phase(phase), t)

    def set_target(self, target_m: float) -> None:
        self.ctl.state.target_m = target_m

    def stand(self, height_m: float) -> None:
        self.ctl.stand(height_m)

    def snapshot(self) -> bytes:
        return snapshot(self.ctl)


class CoreSide:
    """The C++ core; its state is read back by ``store`` into a shadow Python Controller."""

    def __init__(self, ctl: Any, perturb: Callable[[int, list], None] | None = None) -> None:
        self.core = EXT.ControllerCore(ctl, ctl.model._core)
        self.shadow = new_controller(ctl.model, ctl.config)
        self.perturb = perturb
        self.calls = 0

    def _args(self, *args: Any) -> list:
        a = list(args)
        if self.perturb is not None:
            self.perturb(self.calls, a)
        self.calls += 1
        return a

    def kinematics(self, q: np.ndarray, dq: np.ndarray) -> tuple[float, ...]:
        return self.core.kinematics(*self._args(q, dq))

    def update(self, t: float, q: np.ndarray, dq: np.ndarray, contact: bool,
               est: HeightEstimate, own_kin: bool) -> np.ndarray:
        t, q, dq, contact, est = self._args(t, q, dq, contact, est)
        return self.core.update(t, q, dq, contact, est, own_kin=own_kin).copy()

    def force_safe(self, t: float) -> None:
        self.core.force_safe(t)

    def reset(self, phase: int, t: float) -> None:
        self.core.reset(phase, t)

    def set_target(self, target_m: float) -> None:
        self.core.target_m = target_m

    def stand(self, height_m: float) -> None:
        # the set-point is the Python side's (Controller.stand): load() picks it up
        self.core.store(self.shadow)
        self.shadow.stand(height_m)
        self.core.load(self.shadow)

    def snapshot(self) -> bytes:
        self.core.store(self.shadow)
        return snapshot(self.shadow)


# --- streams of calls ----------------------------------------------------------------------------
def est_copy(e: Any) -> HeightEstimate:
    return HeightEstimate(**{f: getattr(e, f) for f in EST_FIELDS})


Call = tuple
"""("kinematics", q, dq) | ("update", t, q, dq, contact, est, own_kin) | ("force_safe", t) |
("reset", phase, t) | ("target", m) | ("stand", height_m)."""


def apply(side: Any, call: Call) -> Any:
    return getattr(side, {"target": "set_target"}.get(call[0], call[0]))(*call[1:])


@dataclasses.dataclass
class Record:
    """What a stream did on the reference side, and where the two sides differed."""

    mismatches: list = dataclasses.field(default_factory=list)
    calls: list = dataclasses.field(default_factory=list)
    phases: set = dataclasses.field(default_factory=set)
    transitions: set = dataclasses.field(default_factory=set)
    changes: list = dataclasses.field(default_factory=list)  # (call index, before, after)
    final: dict = dataclasses.field(default_factory=dict)
    updates: int = 0
    latched: bool = False

    def count(self, field_name: str) -> Any:
        return self.final.get(field_name)


def _differences(a: Any, b: Any, what: str) -> list[tuple[str, Any, Any]]:
    if isinstance(a, bytes):  # snapshots: bit for bit, NaN equal to NaN
        if a == b:
            return []
        da, db = unpack(a), unpack(b)
        return [(f"{what}.{k}", da[k], db[k]) for k in da if _bits(da[k]) != _bits(db[k])]
    if a is None or b is None:
        return [] if a is b else [(what, a, b)]
    if np.asarray(a, dtype=np.float64).tobytes() == np.asarray(b, dtype=np.float64).tobytes():
        return []
    return [] if _bits(a) == _bits(b) else [(what, a, b)]


class Lockstep:
    """Feeds each call to both sides and compares the results and the whole state after it."""

    def __init__(self, py: PySide, cpp: CoreSide, record: Record) -> None:
        self.py, self.cpp, self.rec = py, cpp, record
        self.n = 0

    def __call__(self, call: Call) -> Any:
        before = int(self.py.ctl.state.phase)
        a = traced_call(apply, self.py, call)
        b = apply(self.cpp, call)
        k = self.n
        self.n += 1
        self.rec.calls.append(call)
        self.rec.updates += call[0] == "update"
        diffs = _differences(a, b, call[0]) + _differences(self.py.snapshot(),
                                                           self.cpp.snapshot(), "state")
        if diffs:
            self.rec.mismatches.append((k, call[0], diffs))
        after = int(self.py.ctl.state.phase)
        self.rec.phases.add(after)
        if after != before:
            self.rec.transitions.add((before, after))
            self.rec.changes.append((k, before, after))
        return a

    def finish(self) -> Record:
        self.rec.final = unpack(self.py.snapshot())
        return self.rec


class Twin:
    """The runtime's controller: the reference in the loop, the C++ core fed the same calls."""

    def __init__(self, model: HopperModel, cfg: Any, record: Record) -> None:
        self.ctl = new_controller(model, cfg)
        self.state = self.ctl.state  # the runtime reads the phase and sets the target here
        self.step = Lockstep(PySide(self.ctl), CoreSide(self.ctl), record)

    def kinematics(self, q: np.ndarray, dq: np.ndarray) -> Any:
        self.step(("kinematics", q.copy(), dq.copy()))
        return self.ctl.kin

    def update(self, t_s: float, q: np.ndarray, dq: np.ndarray, contact: bool, est: Any,
               kin: Any = None) -> np.ndarray:
        self.step(("target", self.state.target_m))
        self.step(("update", t_s, q.copy(), dq.copy(), contact, est_copy(est),
                   kin is self.ctl.kin))
        return self.ctl.state.tau_nm

    def force_safe(self, t_s: float) -> None:
        self.step(("force_safe", t_s))

    def reset(self, phase: Any, t_s: float = 0.0) -> None:
        self.step(("reset", int(phase), t_s))

    def stand(self, height_m: float) -> None:
        self.step(("stand", height_m))


# --- the reference's lines, traced ---------------------------------------------------------------
LINES: set[int] = set()
"""Lines of the reference's source that ran in the streams of this module."""


def _local_tracer(frame: Any, event: str, _arg: Any) -> Any:
    if event == "line":
        LINES.add(frame.f_lineno)
    return _local_tracer


def _tracer(frame: Any, _event: str, _arg: Any) -> Any:
    return _local_tracer if frame.f_code.co_filename == REF.__file__ else None


def traced_call(fn: Callable[..., Any], *args: Any) -> Any:
    """``fn(*args)``, recording the lines of the reference's source that run (only there)."""
    previous = sys.gettrace()
    sys.settrace(_tracer)
    try:
        return fn(*args)
    finally:
        sys.settrace(previous)


def _code_lines(code: Any) -> set[int]:
    """Lines of a function's body that hold instructions (nested code included)."""
    import dis

    lines = {ln for _, ln in dis.findlinestarts(code) if ln is not None}
    for c in code.co_consts:
        if hasattr(c, "co_code"):
            lines |= _code_lines(c)
    lines.discard(code.co_firstlineno)  # the def line
    return lines


def reference_lines() -> dict[int, str]:
    """Every line of the reference's per-tick code: {line number: source text}."""
    import inspect

    codes = [getattr(REF.Controller, n).__code__ for n in TRACED]
    codes += [getattr(REF, n).__code__ for n in TRACED_FUNCTIONS]
    text = inspect.getsource(REF).splitlines()
    lines: dict[int, str] = {}
    for code in codes:
        for ln in _code_lines(code):
            lines[ln] = text[ln - 1].strip()
    # a docstring is a constant, not run: drop lines that are only inside one
    return {ln: s for ln, s in lines.items() if not s.startswith(('"""', "'''"))}


# --- the closed loop on the simulated rig --------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Loop:
    """A closed-loop jumping run (the simulated rig, the runtime's tick, a fake clock)."""

    robot: str = "ghent"
    changes: dict = dataclasses.field(default_factory=dict)  # ControllerConfig fields
    seconds: float = 1.5
    estimator: str | None = None
    ground: str | None = None
    start: str = "ground"  # ground (lift-off) | drop (flight) | standing | idle
    target: Callable[[float], float] | None = None
    limits: dict = dataclasses.field(default_factory=dict)  # StageLimits fields
    after_trip_s: float = 0.0  # keep ticking this long after a latch (SAFE)


def _config(rf: Any, changes: dict) -> Any:
    cfg = rf.controller
    for path, value in changes.items():
        head, _, leaf = path.partition(".")
        if leaf:
            cfg = dataclasses.replace(cfg, **{head: dataclasses.replace(getattr(cfg, head),
                                                                        **{leaf: value})})
        else:
            cfg = dataclasses.replace(cfg, **{head: value})
    return cfg


def loop_parts(loop: Loop) -> tuple[Any, Any, SimOptions, HopperModel]:
    """The robot file, the controller config, the plant's options and the controller's model
    (the plant's dynamics, as run_jumping builds it)."""
    rf = load_robot(loop.robot)
    opts = SimOptions(actuator_limits="torque", ground=loop.ground)
    return rf, _config(rf, loop.changes), opts, HopperModel(plant_robot(rf.robot, opts))


def run_loop(loop: Loop) -> Record:
    rf, cfg, opts, model = loop_parts(loop)
    sim = Simulator(rf.robot, opts)
    rec = Record()
    twin = Twin(model, cfg, rec)
    tramp = sim.ground == "trampoline"
    est = build_estimator(loop.estimator or cfg.estimator, rf.robot, model, 1e-3,
                          sim.h_tramp if tramp else 0.0, contact=cfg.contact)
    if loop.start == "drop":
        q0, phase = model.neutral(cfg.flight.angle_rad, height_m=1.2), Phase.FLIGHT
    else:
        q0 = model.neutral(cfg.touchdown.start_angle_rad)
        if tramp:
            q0[0] += sim.h_tramp - model.total_mass_kg * rf.robot.gravity_m_s2 / sim.k_tramp
        phase = {"ground": Phase.LIFTOFF, "standing": Phase.STANDING,
                 "idle": Phase.IDLE}[loop.start]
    if loop.start == "standing":
        twin.stand(float(model.hip_height_from_foot(q0)) - 0.05)
    limits = dataclasses.replace(study_limits(rf.safety.ground, opts), **loop.limits)
    latched_at: list[int] = []  # the update count at the latch
    n = int(round(loop.seconds * 1e3))

    def stop() -> bool:  # a trip ends the run, after_trip_s later
        if rt.supervisor.latched and not latched_at:
            latched_at.append(rec.updates)
        return bool(latched_at) and rec.updates - latched_at[0] >= loop.after_trip_s * 1e3

    with SimDriver(plant=sim, start_q=q0) as drv:
        rt = build_runtime(None, drv, limits=limits, estimator=est, controller=twin,
                           model=model, target=loop.target)
        rt.start(phase, height_m=float(sim.q[0]))
        rt.run(ticks=n, until=stop)
    rec.final = unpack(twin.step.py.snapshot())
    rec.latched = rt.supervisor.latched
    return rec


def _steps(t: float) -> float:
    return 1.1 if t < 0.6 else 1.45


LOOPS: dict[str, Loop] = {
    "ghent": Loop("ghent", seconds=3.0),
    "dfki": Loop("dfki", seconds=2.0),
    "ghent_thesis_raw": Loop("ghent", {"stance_force_mode": "thesis",
                                       "contact": ContactGains(mode="raw")}),
    "dfki_thesis_debounced": Loop("dfki", {"stance_force_mode": "thesis",
                                           "liftoff.adapt_e_mult": False}),
    "ghent_contact_raw_no_brake": Loop("ghent", {"contact": ContactGains(mode="raw"),
                                                 "touchdown.brake": False}),
    "ghent_fixed_e_mult_no_blend": Loop("ghent", {"liftoff.adapt_e_mult": False,
                                                  "flight.blend_s": 0.0}),
    "dfki_no_brake_raw": Loop("dfki", {"touchdown.brake": False,
                                       "contact": ContactGains(mode="raw")}),
    "ghent_trampoline": Loop("ghent", {"trampoline.enabled": True,
                                       "trampoline.stiffness_n_m": 5000.0,
                                       "trampoline.height_m": 0.2}, ground="trampoline"),
    "ghent_drop_kalman_steps": Loop("ghent", estimator="kalman", start="drop", seconds=1.2,
                                    target=_steps),
    "dfki_drop_kalman": Loop("dfki", estimator="kalman", start="drop", seconds=1.0),
    "ghent_trip": Loop("ghent", limits={"velocity_limit_rad_s": 6.0}, seconds=1.0,
                       after_trip_s=0.1),
    "dfki_standing": Loop("dfki", start="standing", seconds=0.3),
    "ghent_idle": Loop("ghent", start="idle", seconds=0.2),
}
"""Every robot file and every controller mode (the rest of each run's config: its file's)."""

JUMPING = {"ghent", "dfki", "ghent_thesis_raw", "dfki_thesis_debounced",
           "ghent_contact_raw_no_brake", "ghent_fixed_e_mult_no_blend", "dfki_no_brake_raw",
           "ghent_trampoline", "ghent_drop_kalman_steps", "dfki_drop_kalman"}
STANCE = (int(Phase.TOUCHDOWN), int(Phase.LIFTOFF))


@functools.cache
def loop_record(name: str) -> Record:
    return run_loop(LOOPS[name])


def _report(rec: Record) -> str:
    k, what, diffs = rec.mismatches[0]
    return (f"{len(rec.mismatches)} calls differ; the first, call {k} ({what}: "
            f"{rec.calls[k][:2]}): {diffs[:6]}")


@pytest.mark.parametrize("name", sorted(LOOPS))
def test_closed_loop_runs_agree_tick_by_tick(name):
    rec = loop_record(name)
    assert not rec.mismatches, _report(rec)
    if not LOOPS[name].after_trip_s:
        assert rec.updates == LOOPS[name].seconds * 1e3 and not rec.latched  # the whole run
    if name in JUMPING:
        # the run jumped: every phase of a hop, in the order of a hop, and apexes counted
        F, TD, LO = int(Phase.FLIGHT), int(Phase.TOUCHDOWN), int(Phase.LIFTOFF)
        assert {(F, TD), (TD, LO), (LO, F)} <= rec.transitions, rec.transitions
        assert rec.count("apex_count") >= 1
    cfg = _config(load_robot(LOOPS[name].robot), LOOPS[name].changes)
    if name in ("ghent", "dfki"):  # two apexes: the second adapts E_mult
        assert cfg.liftoff.adapt_e_mult and rec.count("apex_count") >= 2
        assert rec.count("e_mult") != cfg.liftoff.e_mult
    if name in JUMPING and not cfg.liftoff.adapt_e_mult:
        assert rec.count("e_mult") == cfg.liftoff.e_mult
    if name == "ghent_trip":
        assert rec.latched and int(Phase.SAFE) in rec.phases
        assert rec.final["phase"] == int(Phase.SAFE)
    if name == "dfki_standing":
        assert rec.transitions == {(int(Phase.IDLE), int(Phase.STANDING))}  # and it stays
        assert any(c[0] == "stand" for c in rec.calls)
    if name == "ghent_idle":
        assert rec.phases == {int(Phase.IDLE)}


def test_closed_loop_streams_reach_the_budget_clip():
    """The flight PD's budget clip (contact mode) happens in real jumping runs."""
    clips = {n: loop_record(n).count("budget_clips") for n in ("ghent", "dfki")}
    assert all(c > 0 for c in clips.values()), clips
    assert loop_record("ghent_thesis_raw").count("budget_clips") == 0  # not in thesis mode


# --- random streams ------------------------------------------------------------------------------
MODES = list(itertools.product(("contact", "thesis"), ("debounced", "raw"), (True, False),
                               (True, False), (True, False), (0.0, 0.12)))
"""stance_force_mode, contact.mode, touchdown.brake, liftoff.adapt_e_mult, trampoline.enabled,
flight.blend_s: every combination."""


def random_stream(rng: np.random.Generator, ticks: int) -> Iterator[Call]:
    """Calls of a controller's life: ticks at random states with the switches and the estimate
    switching like a hopping leg's, and now and then a reset, a trip, a new target or
    set-point, a tick whose kinematics come from elsewhere."""
    t = float(rng.uniform(0.0, 5.0))
    contact = bool(rng.random() < 0.5)
    flight = not contact
    apex = math.nan
    yield ("reset", int(rng.choice(sorted(PHASES))), t)
    for _ in range(ticks):
        t += 1e-3
        r = rng.random()
        if r < 0.01:
            yield ("force_safe", t)
        elif r < 0.03:
            yield ("reset", int(rng.choice(sorted(PHASES))), t - float(rng.uniform(0.0, 0.3)))
        elif r < 0.04:
            yield ("target", float(rng.uniform(0.8, 1.8)))
        elif r < 0.045:
            yield ("stand", float(rng.uniform(0.3, 0.95)))
        if rng.random() < 0.08:
            contact = not contact
        if rng.random() < 0.08:
            flight = not flight
        if rng.random() < 0.02:
            apex = math.nan if rng.random() < 0.3 else float(rng.uniform(0.8, 1.8))
        hip = float(rng.uniform(-0.4, 1.55))
        q = np.array([hip, -2.0 * hip + float(rng.normal(0.0, 0.2))])
        scale = 30.0 if rng.random() < 0.1 else 3.0
        dq = rng.normal(0.0, scale, 2)
        est = HeightEstimate(y_m=float(rng.uniform(0.3, 2.0)), dy_m_s=float(rng.normal(0, 3)),
                             var_y=float(rng.uniform(0, 1e-3)), last_apex_m=apex,
                             flight=flight)
        own = rng.random() < 0.9
        if own:
            kq = q if rng.random() < 0.95 else q + rng.normal(0.0, 0.1, 2)  # stale kinematics
            yield ("kinematics", kq, dq)
        yield ("update", t, q, dq, contact, est, own)


def random_state(ctl: Any, rng: np.random.Generator) -> None:
    """Put a controller (Python side) in a random state, NaNs where the fields allow them."""
    s = ctl.state

    def maybe_nan(x: float) -> float:
        return math.nan if rng.random() < 0.3 else x

    s.phase_start_s = float(rng.uniform(-1.0, 5.0))
    s.stance_start_s = float(rng.uniform(-1.0, 5.0))
    s.takeoff_angle_rad = maybe_nan(float(rng.uniform(0.0, 1.5)))
    s.airborne, s.pushed = bool(rng.random() < 0.5), bool(rng.random() < 0.5)
    s.e_mult = float(rng.uniform(0.2, 3.0))
    s.target_m = float(rng.uniform(0.8, 1.8))
    s.last_apex_m = maybe_nan(float(rng.uniform(0.8, 1.8)))
    s.open_since_s = maybe_nan(float(rng.uniform(0.0, 5.0)))
    s.apex_count = int(rng.integers(0, 50))
    s.budget_clips = int(rng.integers(0, 50))
    ctl.stand(float(rng.uniform(0.3, 0.95)))


def _mode_config(rf: Any, mode: tuple) -> Any:
    force, contact, brake, adapt, tramp, blend = mode
    return _config(rf, {"stance_force_mode": force, "contact": ContactGains(mode=contact),
                        "touchdown.brake": brake, "liftoff.adapt_e_mult": adapt,
                        "trampoline.enabled": tramp, "flight.blend_s": blend})


@functools.cache
def random_record(robot: str, seed: int, ticks: int = 100) -> Record:
    rf = load_robot(robot)
    model = HopperModel(rf.robot)
    rec = Record()
    rng = np.random.default_rng(seed)
    for mode in MODES:
        py = new_controller(model, _mode_config(rf, mode))
        random_state(py, rng)
        step = Lockstep(PySide(py), CoreSide(py), rec)  # the core starts from that state
        for call in random_stream(rng, ticks):
            step(call)
        rec.final = unpack(step.py.snapshot())
    return rec


@pytest.mark.parametrize("robot", ["ghent", "dfki"])
def test_random_streams_in_every_mode_agree(robot):
    rec = random_record(robot, 17)
    assert not rec.mismatches, _report(rec)
    assert rec.phases == PHASES
    # every transition a tick can make, and the ones only a caller makes (reset, trip)
    F, TD, LO = int(Phase.FLIGHT), int(Phase.TOUCHDOWN), int(Phase.LIFTOFF)
    assert {(F, TD), (TD, LO), (LO, F), (TD, F)} <= rec.transitions
    assert {(p, int(Phase.SAFE)) for p in PHASES - {int(Phase.SAFE)}} <= rec.transitions
    assert {(int(Phase.SAFE), p) for p in PHASES - {int(Phase.SAFE)}} <= rec.transitions
    # the lift-off -> flight re-entry (the energy is there: retract): a lift-off that ends on
    # a tick whose switches are closed and whose estimate says stance (the other way out
    # needs the foot off the ground)
    reentries = [k for k, a, b in rec.changes if (a, b) == (LO, F) and rec.calls[k][0] ==
                 "update" and rec.calls[k][4] and not rec.calls[k][5].flight]
    assert len(reentries) >= 3


def test_every_line_of_the_reference_ran():
    """The streams above ran every line of the reference's per-tick code (so every branch the
    C++ core mirrors was compared); a scenario that stops reaching its path fails here."""
    for name in LOOPS:
        loop_record(name)
    for robot in ("ghent", "dfki"):
        random_record(robot, 17)
    missing = {ln: s for ln, s in reference_lines().items() if ln not in LINES}
    assert not missing, f"lines of controller.py no stream ran: {missing}"


def _scripted(ghent: Any, cfg: Any, phase: Any, ticks: list[tuple],
              airborne: bool | None = None) -> Record:
    """A scripted stream from ``phase`` at t = 0: (q_hip, contact, est flight) per tick."""
    model = HopperModel(ghent.robot)
    py = new_controller(model, cfg)
    py.reset(phase, 0.0)
    if airborne is not None:
        py.state.airborne = airborne
    step = Lockstep(PySide(py), CoreSide(py), Record())  # the core takes that state in
    for k, (hip, contact, flight) in enumerate(ticks):
        q, dq = np.array([hip, -2.0 * hip]), np.zeros(2)
        step(("kinematics", q, dq))
        step(("update", 1e-3 * k, q, dq, contact, HeightEstimate(y_m=0.5, flight=flight,
                                                                last_apex_m=1.2), True))
    return step.finish()


def test_a_grounded_flight_becomes_a_touchdown_on_both_sides(ghent):
    """FLIGHT entered with the foot down (lift-off ended on the ground): a closed switch is no
    landing until FLIGHT_GROUNDED_S, then it is a touchdown without an apex."""
    rec = _scripted(ghent, ghent.controller, Phase.FLIGHT, [(1.0, True, False)] * 150,
                    airborne=False)  # entered from lift-off with the foot down
    assert not rec.mismatches, _report(rec)
    k, a, b = rec.changes[0]
    assert (a, b) == (int(Phase.FLIGHT), int(Phase.TOUCHDOWN))
    assert rec.calls[k][1] == pytest.approx(REF.FLIGHT_GROUNDED_S)
    assert rec.count("apex_count") == 0


@pytest.mark.parametrize("open_ticks", [5, 12])
def test_debounced_lift_off_bridges_short_openings_and_ends_on_long_ones(ghent, open_ticks):
    """In lift-off (debounced) the switches open for LIFTOFF_OPEN_S end the push even while the
    estimate still says stance; shorter openings are bridged."""
    th = ghent.controller.touchdown.start_angle_rad
    ticks = [(th, True, False)] * 40 + [(th, False, False)] * open_ticks + [(th, True, False)]
    rec = _scripted(ghent, ghent.controller, Phase.LIFTOFF, ticks)
    assert not rec.mismatches, _report(rec)
    flights = [k for k, a, b in rec.changes if (a, b) == (int(Phase.LIFTOFF),
                                                          int(Phase.FLIGHT))]
    if open_ticks * 1e-3 >= REF.LIFTOFF_OPEN_S:
        assert len(flights) == 1 and rec.calls[flights[0]][1] == pytest.approx(0.040 + 0.010)
    else:
        assert not flights and rec.final["phase"] == int(Phase.LIFTOFF)


def test_the_packages_controller_round_trips_through_the_core(ghent, rng):
    """The package's own Controller (Cython-compiled where built: the one the fused tick takes)
    gives and takes every field the core keeps, and runs like it. Against the compiled
    Controller to 1e-12 relative: Cython's ``x ** 2`` is the C compiler's x * x, the Python
    source's (and the core's) is libm's pow, 1 ulp apart now and then."""
    from hopper_rt.control.controller import Controller

    model = HopperModel(ghent.robot)
    ctl = Controller(model, ghent.controller)
    random_state(ctl, rng)
    q, dq = np.array([1.2, -2.3]), np.array([0.4, -1.5])
    ctl.kinematics(q, dq)
    ctl.update(0.0, q, dq, True, HeightEstimate(y_m=0.5), ctl.kin)
    core = EXT.ControllerCore(ctl, model._core)
    other = Controller(model, ghent.controller)
    core.store(other)
    assert snapshot(other) == snapshot(ctl)
    side = CoreSide(ctl)
    for call in random_stream(np.random.default_rng(3), 300):
        a, b = apply(PySide(ctl), call), apply(side, call)
        if a is not None:
            np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.frombuffer(side.snapshot()), np.frombuffer(snapshot(ctl)),
                               rtol=1e-12, atol=1e-12)


# --- the state round-trip ------------------------------------------------------------------------
def _recorded(name: str) -> list[Call]:
    """A closed-loop run's calls (the inputs the reference had)."""
    return loop_record(name).calls


@pytest.mark.parametrize("name", ["ghent", "dfki_thesis_debounced", "ghent_trampoline"])
def test_store_then_continue_in_python_is_continuing_in_cpp(name):
    """N calls in C++, store, M more in Python == M more in C++; and back: load mid-run."""
    _, cfg, _, model = loop_parts(LOOPS[name])
    ref = loop_record(name)
    calls = ref.calls
    # the first cut 300 calls before a lift-off, so that the calls continued after it see
    # stance and flight whatever the plant's trajectory; the others at 1/2 and 4/5 of the run
    first = next(k for k, _, b in ref.changes if b == int(Phase.LIFTOFF) and k >= 300 + 200)
    cuts = [first - 300]
    for frac in (0.5, 0.8):
        cuts.append(max(int(frac * len(calls)), cuts[-1] + 800))
    cpp = CoreSide(new_controller(model, cfg))
    k = 0
    phases: set[int] = set()
    for cut in cuts:
        while k < cut:
            apply(cpp, calls[k])
            k += 1
        # C++ -> Python: a fresh controller continues from the core's state
        py = new_controller(model, cfg)
        cpp.core.store(py)
        assert type(py.state.phase) is Phase  # a Phase, as the Python code sets it
        rec = Record()
        step = Lockstep(PySide(py), cpp, rec)
        for call in calls[k:k + 400]:
            step(call)
        assert not rec.mismatches, f"after storing at call {cut}: {_report(rec)}"
        # Python -> C++: a core made from another state takes the Python state in with load
        other = CoreSide(new_controller(model, cfg))
        other.core.load(py)
        rec2 = Record()
        step2 = Lockstep(PySide(py), other, rec2)
        for call in calls[k + 400:k + 800]:
            step2(call)
        assert not rec2.mismatches, f"after loading at call {k + 400}: {_report(rec2)}"
        k += 800
        phases |= rec.phases | rec2.phases
        cpp = other
    assert {int(Phase.FLIGHT), *STANCE} <= phases  # continued in flight and in stance


@pytest.mark.parametrize("name", ["ghent", "dfki_thesis_debounced"])
def test_a_whole_stream_in_one_cpp_call_is_the_reference(name):
    """ControllerCore.run (the benchmark's and a fast replay's path: each tick kinematics, then
    update with them) gives the reference's torques of a closed-loop run, exactly."""
    _, cfg, _, model = loop_parts(LOOPS[name])
    calls = _recorded(name)
    assert calls[0][0] == "reset" and {c[0] for c in calls[1:]} == {"kinematics", "target",
                                                                    "update"}
    py = new_controller(model, cfg)
    py.reset(Phase(calls[0][1]), calls[0][2])
    core = EXT.ControllerCore(py, model._core)
    ups = [c for c in calls if c[0] == "update"]
    expected = []
    for c in calls[1:]:
        if c[0] == "update":
            expected.append(PySide(py).update(*c[1:]))
        else:
            apply(PySide(py), c)
    tau = core.run(np.array([c[1] for c in ups]), np.array([c[2] for c in ups]),
                   np.array([c[3] for c in ups]), np.array([float(c[4]) for c in ups]),
                   np.array([[c[5].y_m, c[5].dy_m_s, c[5].last_apex_m, float(c[5].flight)]
                             for c in ups]))
    assert np.array(expected).tobytes() == tau.tobytes()
    core.store(other := new_controller(model, cfg))
    assert snapshot(other) == snapshot(py)
    with pytest.raises(ValueError, match="one row a tick"):
        core.run(np.zeros(3), np.zeros((2, 2)), np.zeros((3, 2)), np.zeros(3), np.zeros((3, 4)))


# --- the harness itself --------------------------------------------------------------------------
@pytest.mark.parametrize(("arg", "index", "what"), [(2, 0, "state"), (1, 0, "update")])
def test_a_one_ulp_difference_on_the_cpp_side_is_caught(ghent, arg, index, what):
    """Sanity of the comparison: one input one ulp off on the C++ side, on one call only, shows
    up at that call and no other. A velocity's ulp vanishes in the flight PD's torque
    (kd dq is rounded into kp (th - q)) but not in the kinematics the state keeps; an angle's
    reaches the torque."""
    model = HopperModel(ghent.robot)
    py = new_controller(model, ghent.controller)
    py.reset(Phase.FLIGHT, 0.0)
    at = 7

    def perturb(k: int, args: list) -> None:
        if k == at:
            args[arg] = args[arg].copy()
            args[arg][index] = np.nextafter(args[arg][index], np.inf)

    rec = Record()
    step = Lockstep(PySide(py), CoreSide(py, perturb), rec)
    q, dq = np.array([0.4, -0.8]), np.array([0.3, -0.1])
    for k in range(10):
        step(("update", 0.001 * k, q, dq, False, HeightEstimate(flight=True), False))
    assert [m[0] for m in rec.mismatches] == [at]
    assert {d[0].partition(".")[0] for d in rec.mismatches[0][2]} >= {what}


def test_the_cores_constants_are_the_modules(ghent, monkeypatch):
    """The core reads controller.py's constants (TORQUE_BUDGET, ...) from the module when it is
    made: one source for them. With a smaller budget both sides clip the flight PD sooner."""
    calls = [("update", 1e-3 * k, np.array([0.5, -1.0]), np.zeros(2), False,
              HeightEstimate(flight=True), False) for k in range(20)]

    def clips() -> float:
        py = new_controller(HopperModel(ghent.robot), ghent.controller)
        py.reset(Phase.FLIGHT, 0.0)
        step = Lockstep(PySide(py), CoreSide(py), Record())
        for call in calls:
            step(call)
        rec = step.finish()
        assert not rec.mismatches, _report(rec)
        return rec.count("budget_clips")

    assert clips() == 0  # 60 and 120 N m: within 0.95 x 270 N m
    monkeypatch.setattr(REF, "TORQUE_BUDGET", 0.2)
    assert clips() == 2 * len(calls)  # both joints above 0.2 x 270 N m, every tick


def test_bad_arguments_are_clear_errors(ghent, dfki):
    model = HopperModel(ghent.robot)
    ctl = new_controller(model, ghent.controller)
    with pytest.raises(TypeError, match="compiled terms"):
        EXT.ControllerCore(ctl, None)
    with pytest.raises(ValueError, match="model"):
        EXT.ControllerCore(ctl, HopperModel(dfki.robot)._core)
    core = EXT.ControllerCore(ctl, model._core)
    with pytest.raises(ValueError, match="phase 9"):
        core.reset(9, 0.0)
    with pytest.raises(ValueError, match="q must have 2"):
        core.kinematics([0.1, 0.2, 0.3], [0.0, 0.0])
    ctl.state.phase = 7
    with pytest.raises(ValueError, match="phase 7"):
        core.load(ctl)
