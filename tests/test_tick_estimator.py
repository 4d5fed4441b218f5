"""The compiled tick's estimator (C++ ``KalmanCore``, ``ContactCore``) against the Python one.

Both paths get the same input streams (seeded random ones and the measurements of simulated
jumping runs of every robot file) and are compared on every tick (the estimate, the filter's
``x`` and ``P``) and at the end (the whole state). What is compared how:

- exactly: the debounce (stance flag, times), the phase (``flight``, ``ballistic``), the time
  step, the process noise ``Q``, the first tick, the state after ``reset`` and after a
  ``store``/``load`` round trip;
- to a relative tolerance: what the covariance update feeds (``P``, the gain, hence ``x``, the
  estimate, ``F``, the apex). numpy runs the 3x3 products through OpenBLAS (fused
  multiply-adds, its own summation order, picked by the CPU at run time) and filterpy inverts
  with scipy.linalg.inv (Cholesky or LU, chosen by the matrix's exact symmetry); the C++ path
  runs plain loops in index order and an LU: the operations cannot be the same. One tick from
  the same state agrees to :data:`STEP_RTOL` (1e-12) times the condition number of that
  tick's innovation covariance S scaled to unit diagonal (up to ~4e3 right after a
  touchdown, when height and velocity are strongly correlated). A whole run, each path on
  its own, agrees to :data:`RUN_RTOL` (1e-9, the issue's figure): the filter's recursion
  compounds the last-bit differences (up to ~1e-11 seen on the random streams, where the
  bounces at touchdown teach the filter a large friction and its flight prediction
  contracts the velocity variance; the simulated runs stay within 1e-12 and are held to
  it). Relative means to the larger magnitude of the two values, floored at the quantity's
  unit scale (1 m, 1 m/s, 1 N s/m, 1 1/s) for the quantities that cross zero; a covariance
  entry relative to ``sqrt(P_ii P_jj)`` of the larger of it and the tick's prior.

Each scenario also asserts that it reached its paths (touchdowns, take-offs, bounces, the
friction clamp, the time-step floor...), so that it fails if a stream stops reaching them.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections import Counter

import numpy as np
import pytest

from hopper_rt.control.contact import ContactDebounce, ContactGains
from hopper_rt.control.estimator import LegKinematics
from hopper_rt.control.kalman import KalmanHeightEstimator
from hopper_rt.core import compiled
from hopper_rt.core.clock import FakeClock
from hopper_rt.core.model import HopperModel
from hopper_rt.core.sensors import SensorNoise, SwitchSettings
from hopper_rt.core.sim import SimOptions
from hopper_rt.drivers.sim import SimDriver
from hopper_rt.robots import load_robot
from hopper_rt.runtime.pipeline import build_runtime

_core, _why = compiled.terms_core()
if _core is None or not hasattr(_core, "KalmanCore"):
    pytest.skip(f"the C++ estimator does not run here: {_why or 'no KalmanCore'}",
                allow_module_level=True)
KalmanCore = _core.KalmanCore
ContactCore = _core.ContactCore

STEP_RTOL = 1e-12
"""One tick from the same state: the relative tolerance where the order of floating-point
operations differs (module docstring), times the condition number of the tick's innovation
covariance S scaled to unit diagonal (the inverse and the gain lose that factor in both
paths; 1 on the ticks without an update)."""
RUN_RTOL = 1e-9
"""A whole run, each path on its own: the rounding differences compound through the filter's
recursion (the issue's 1e-9)."""

FIELDS = ("y_m", "dy_m_s", "var_y", "last_apex_m", "flight", "var_dy", "rail_friction_n_s_m")
FLOORS = {"y_m": 1.0, "dy_m_s": 1.0, "var_y": 0.0, "last_apex_m": 1.0, "var_dy": 0.0,
          "rail_friction_n_s_m": 1.0}
"""Each estimate field's scale floor (the variances': their prior's, per tick, in run_both)."""
X_FLOORS = np.array([1.0, 1.0, 1.0])  # m, m/s, 1/s

ROBOTS = ("ghent", "dfki")


# --- comparison -------------------------------------------------------------------------------


def mismatch(a, b, floor, rtol) -> np.ndarray:
    """Where ``a`` and ``b`` differ by more than ``rtol`` of max(|a|, |b|, floor)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    same = (a == b) | (np.isnan(a) & np.isnan(b))
    with np.errstate(invalid="ignore"):
        scale = np.maximum(np.maximum(np.abs(a), np.abs(b)), floor)
        close = np.abs(a - b) <= rtol * scale
    return ~(same | close)


def cov_mismatch(p, q, prior, rtol) -> np.ndarray:
    """Covariances (..., 3, 3): entry (i, j) relative to sqrt(|P_ii P_jj|) of the larger of
    the covariance and its ``prior`` (the prediction the update started from: the Joseph form
    subtracts terms of the prior's size, so both paths round at that scale)."""
    p, q = np.asarray(p, float), np.asarray(q, float)
    d = np.maximum(np.abs(np.diagonal(p, axis1=-2, axis2=-1)),
                   np.abs(np.diagonal(np.asarray(prior, float), axis1=-2, axis2=-1)))
    scale = np.sqrt(d[..., :, None] * d[..., None, :])
    return mismatch(p, q, scale, rtol)


def assert_close(what, a, b, floor, rtol):
    bad = mismatch(a, b, floor, rtol)
    assert not bad.any(), f"{what}: first difference at {np.argwhere(bad)[0]}: " \
                          f"{np.asarray(a)[bad][0]!r} != {np.asarray(b)[bad][0]!r}"


def python_state(est: KalmanHeightEstimator) -> dict:
    """The Python estimator's state, in KalmanCore.state's layout."""
    kf, c = est.kf, est.contact
    return {"x": kf.x.ravel().tolist(), "P": kf.P.ravel().tolist(),
            "F": np.asarray(kf.F, float).ravel().tolist(),
            "Q": np.asarray(kf.Q, float).ravel().tolist(),
            "x_prior": kf.x_prior.ravel().tolist(), "P_prior": kf.P_prior.ravel().tolist(),
            "dt": kf.dt, "cdot": kf.cdot, "flight": kf.flight, "ballistic": kf.ballistic,
            "t": est._t, "peak": est._peak, "c0": est._c0,
            "contact": contact_state(c)}


def contact_state(c: ContactDebounce) -> dict:
    return {"stance": c.stance, "touching": c.touching, "last_closed_s": c.last_closed_s,
            "takeoff_s": c.takeoff_s}


def estimate_of(est: KalmanHeightEstimator) -> tuple:
    return tuple(getattr(est.estimate, f) for f in FIELDS)


def same(a: tuple, b: tuple) -> bool:
    """Bit-equal tuples of floats (NaN equal to NaN) and bools."""
    return len(a) == len(b) and all(
        x == y or (isinstance(x, float) and math.isnan(x) and math.isnan(y))
        for x, y in zip(a, b, strict=True))


EXACT_STATE = ("Q", "dt", "cdot", "flight", "ballistic", "t", "c0", "contact")


FILTER_STATE = ("x", "P", "F", "x_prior", "P_prior", "peak")


def assert_states(py: dict, cc: dict, exact: bool | tuple[str, ...] = False,
                  rtol: float = STEP_RTOL):
    """The whole state: the discrete part and the noise exactly, the filter to ``rtol`` (or
    exactly: ``exact=True``, or the keys of the filter's state given)."""
    for key in EXACT_STATE:
        assert py[key] == cc[key], f"{key}: {py[key]!r} != {cc[key]!r}"
    keys = FILTER_STATE if exact is True else exact or ()
    for key in keys:
        assert np.array_equal(py[key], cc[key], equal_nan=True), key
    if exact is True:
        return
    assert_close("x", py["x"], cc["x"], X_FLOORS, rtol)
    assert_close("x_prior", py["x_prior"], cc["x_prior"], X_FLOORS, rtol)
    prior = np.reshape(py["P_prior"], (3, 3))
    for key in ("P", "P_prior"):
        bad = cov_mismatch(np.reshape(py[key], (3, 3)), np.reshape(cc[key], (3, 3)), prior,
                           rtol)
        assert not bad.any(), f"{key}: {py[key]} != {cc[key]}"
    assert_close("F", py["F"], cc["F"], 1.0, rtol)
    assert_close("peak", py["peak"], cc["peak"], 1.0, rtol)


# --- the harness ------------------------------------------------------------------------------


@dataclasses.dataclass
class Stream:
    """An estimator's inputs: a start (reset) and one (t_s, closed, kinematics) per tick."""

    start: tuple[float, bool, float]
    ticks: list[tuple[float, bool, LegKinematics]]


def paths_of(py: KalmanHeightEstimator, t_s: float, closed: bool, before: dict) -> list[str]:
    """The paths of KalmanHeightEstimator.update the tick just taken went through (seen from
    the reference's state before and after it)."""
    seen = []
    was_flight, flight = before["flight"], py.kf.flight
    if before["t"] is None:
        seen.append("first_tick")
    elif t_s - before["t"] < 1e-6:
        seen.append("dt_floor")
    elif abs((t_s - before["t"]) - py.period_s) > 1e-9:
        seen.append("nonuniform_dt")
    if was_flight and not flight:
        seen.append("touchdown")
        if math.isfinite(py.estimate.last_apex_m):
            seen.append("apex")
    elif not was_flight and flight:
        seen.append("takeoff")
    if flight:
        seen.append("flight_closed" if closed else "flight")
    elif not closed:
        seen.append("stance_open")  # a debounced stance whose switch is open: ballistic
    elif not was_flight:
        seen.append("stance_update")
        if py.kf.x[2, 0] == 0.0:
            seen.append("friction_clamp")
    return seen


def scaled_condition(S: np.ndarray) -> float:
    """Condition number of S scaled to unit diagonal (its correlation matrix): what the
    inverse's and the gain's relative rounding scales with (a height variance of 1e-8 beside
    a velocity variance of 0.4 is a bad scaling, not an ill-conditioned matrix)."""
    if S.shape == (1, 1):
        return 1.0
    r = abs(0.5 * (S[0, 1] + S[1, 0])) / math.sqrt(abs(S[0, 0] * S[1, 1]))
    return (1.0 + r) / (1.0 - r) if r < 1.0 else math.inf  # of [[1, r], [r, 1]]


class Trace:
    """One path's per-tick record: the estimate, x, P."""

    def __init__(self, n: int) -> None:
        self.e, self.x, self.P = np.empty((n, 7)), np.empty((n, 3)), np.empty((n, 3, 3))
        self._P9 = self.P.reshape(n, 9)

    def put(self, k: int, estimate, x, P) -> None:
        """One tick: the estimate tuple, x and P (flat sequences of 3 and 9)."""
        self.e[k], self.x[k], self._P9[k] = estimate, x, P

    def assert_matches(self, ref: Trace, prior: np.ndarray, rtol, what: str) -> None:
        """Compare with the reference's trace; ``rtol``: a float or one per tick."""
        flips = np.flatnonzero(self.e[:, 4] != ref.e[:, 4])
        assert flips.size == 0, f"{what}: flight differs at tick {flips[0]}"  # exactly
        rtol = np.broadcast_to(np.asarray(rtol, float), (len(prior),))
        floors = dict(FLOORS, var_y=np.abs(prior[:, 0, 0]), var_dy=np.abs(prior[:, 1, 1]))
        for i, f in enumerate(FIELDS):
            if f != "flight":
                assert_close(f"{what}: {f}", ref.e[:, i], self.e[:, i], floors[f], rtol)
        assert_close(f"{what}: x", ref.x, self.x, X_FLOORS, rtol[:, None])
        bad = cov_mismatch(ref.P, self.P, prior, rtol[:, None, None])
        assert not bad.any(), f"{what}: P: first difference at {np.argwhere(bad)[0]}"


def run_both(py: KalmanHeightEstimator, core, stream: Stream, *, reset: bool = True,
             perturb=None, checks: tuple[str, ...] = ("one step", "free run"),
             run_rtol: float = RUN_RTOL) -> Counter:
    """Feed ``stream`` to both; compare every tick and the final state; return the paths seen.

    Two comparisons: ``one step`` (a second core loaded with the reference's state before each
    tick: the same operations, to :data:`STEP_RTOL`) and ``free run`` (``core`` on its own
    from the start, rounding differences compounding over the run: ``run_rtol``).
    ``perturb(k, closed, kin) -> (closed, kin)`` alters the C++ side's input (harness check).
    """
    if reset:
        py.reset(*stream.start)
        core.reset(*stream.start)
        # what reset sets, exactly (filterpy's F and priors are left from the run before)
        assert_states(python_state(py), core.state, exact=("x", "P", "peak"), rtol=RUN_RTOL)
        assert same(estimate_of(py), core.estimate)
    step = KalmanCore(py)
    seen = Counter()
    n = len(stream.ticks)
    ref, free, one = Trace(n), Trace(n), Trace(n)
    prior = np.empty((n, 3, 3))
    cond = np.ones(n)  # of the innovation covariance, on the ticks that updated
    for k, (t_s, closed, kin) in enumerate(stream.ticks):
        before = {"flight": py.kf.flight, "t": py._t}
        step.load(py)
        s_before = py.kf.S
        py.update(t_s, closed, kin)
        if py.kf.S is not s_before:  # filterpy's update makes a new S
            cond[k] = scaled_condition(py.kf.S)
        c_closed, c_kin = perturb(k, closed, kin) if perturb else (closed, kin)
        for core_, trace in ((core, free), (step, one)):
            e = core_.update(t_s, c_closed, c_kin)
            st = core_.state
            trace.put(k, e, st["x"], st["P"])
        ref.put(k, estimate_of(py), py.kf.x[:, 0], py.kf.P.ravel())
        prior[k] = py.kf.P_prior
        seen.update(paths_of(py, t_s, closed, before))
    if "one step" in checks:
        one.assert_matches(ref, prior, STEP_RTOL * cond, "one step")
    if "free run" in checks:
        free.assert_matches(ref, prior, run_rtol, "free run")
        assert_states(python_state(py), core.state, rtol=run_rtol)
    return seen


def pair(rf, **kw):
    """A Python estimator of the robot file's model and a KalmanCore copied from it."""
    py = KalmanHeightEstimator(HopperModel(rf.robot), **kw)
    return py, KalmanCore(py)


def random_stream(seed: int, n: int = 3000, *, start_closed: bool = True,
                  period_s: float = 1e-3, bounces: bool = True) -> Stream:
    """Seeded jumps without rail friction: stances of 80-250 ms in which the hip dips and
    rises back, ballistic flights of 0.5-2.5 m/s take-off speed; noisy kinematics, switch
    bounces after every transition and isolated glitches; the centre of mass moving about the
    hip; a jittered clock with repeated, backward and late time stamps. ``bounces=False``:
    clean switches (the filter's friction then goes to zero and is clamped there; the bounces
    at touchdown, predicted ballistically in stance, teach it a large one)."""
    rng = np.random.default_rng(seed)
    g = 9.81
    ticks = []
    t = 0.0
    h0 = 0.5 + 0.1 * rng.random()
    stance = start_closed
    t_phase, v0 = 0.0, 1.0
    stance_s = 0.15
    bounce = 0
    for _ in range(n):
        r = rng.random()
        if r < 0.01:
            dt = 0.0  # repeated time stamp
        elif r < 0.015:
            dt = -0.3 * period_s  # out of order
        elif r < 0.05:
            dt = period_s * rng.uniform(1.5, 4.0)  # late: missed samples
        else:
            dt = period_s * (1.0 + 0.02 * rng.normal())
        t += dt
        s = t - t_phase
        if stance and s >= stance_s:  # take-off
            stance, t_phase, s = False, t, 0.0
            bounce = int(rng.integers(0, 8)) if bounces else 0
        elif not stance and s >= 2.0 * v0 / g:  # touchdown
            stance, t_phase, s = True, t, 0.0
            v0, stance_s = rng.uniform(0.5, 2.5), rng.uniform(0.08, 0.25)
            bounce = int(rng.integers(0, 8)) if bounces else 0
        if stance:
            w = math.pi / stance_s
            h = h0 - v0 / w * math.sin(w * s)
            vy = -v0 * math.cos(w * s)
        elif s < 0.015:  # the foot just left: the leg still follows the rail
            h, vy = h0 + v0 * s - 0.5 * g * s * s, v0 - g * s
        else:  # the leg swings in flight: its kinematics are not the rail's
            h, vy = h0 + 0.05 * rng.normal(), rng.normal()
        switch = stance
        if bounce > 0:
            bounce -= 1
            switch = bool(rng.random() < 0.5)
        elif bounces and rng.random() < 0.01:
            switch = not stance  # a glitch
        c = 0.02 * math.sin(3.0 * t)
        kin = LegKinematics(height_m=h - c + 2e-4 * rng.normal(),
                            vy_m_s=vy - 0.06 * math.cos(3.0 * t) + 0.01 * rng.normal(),
                            foot_x_m=0.05 * rng.normal(), foot_vx_m_s=rng.normal(),
                            com_offset_m=c, com_rate_m_s=0.06 * math.cos(3.0 * t))
        ticks.append((t, switch, kin))
    return Stream((h0, start_closed, 0.0), ticks)


class _Recording(KalmanHeightEstimator):
    """The runtime's Kalman estimator, keeping a copy of what it was given."""

    def reset(self, y_m, contact, com_offset_m=0.0):
        self.stream = Stream((y_m, contact, com_offset_m), [])
        super().reset(y_m, contact, com_offset_m)

    def update(self, t_s, contact, kin):
        self.stream.ticks.append((t_s, contact, copy.copy(kin)))  # kin is filled in place
        return super().update(t_s, contact, kin)


SIM_RUNS = {"ghent": ("ghent", False), "dfki": ("dfki", False), "ghent-rig": ("ghent", True)}
"""Simulated runs: robot file, the rig's sensors (three switches that bounce for up to 4 ms at
every change, the encoders' quantization and noise: the simulator's sensor model)."""


@pytest.fixture(scope="module")
def sim_streams():
    """Each simulated jumping run (the pipeline of ``hopper run``, Kalman estimator): the
    estimator's inputs, and the last estimate the runtime's estimator gave."""
    out = {}
    for key, (name, rig_sensors) in SIM_RUNS.items():
        rf = load_robot(name)
        rf = dataclasses.replace(rf, controller=dataclasses.replace(rf.controller,
                                                                    estimator="kalman"))
        robot, noise = rf.robot, SensorNoise()
        if rig_sensors:
            robot = dataclasses.replace(robot, contact=dataclasses.replace(
                robot.contact, switches=SwitchSettings.rig(20.0, 0.004)))
            noise = SensorNoise.realistic()
        rec = _Recording(HopperModel(robot), contact=rf.controller.contact)
        drv = SimDriver(robot=robot, options=SimOptions(actuator_limits="torque", noise=noise),
                        start_angle_rad=rf.controller.touchdown.start_angle_rad)
        drv.open()
        rt = build_runtime(rf, drv, estimator=rec, clock=FakeClock(0), realtime=False)
        rt.start()
        rt.run(ticks=3000)
        drv.close()
        out[key] = (rf, rec.stream, estimate_of(rec))
    return out


# --- tests ------------------------------------------------------------------------------------


@pytest.mark.parametrize("robot", ROBOTS)
def test_parameters_and_state_are_copied_exactly(robot):
    rf = load_robot(robot)
    gains = ContactGains(mode="raw", open_s=0.011, blank_s=0.07)
    py, core = pair(rf, sigma_y_m=3e-4, sigma_v_m_s=0.03, beta0_1_s=0.4, contact=gains,
                    period_s=2e-3)
    p = core.params
    assert p["period_s"] == py.period_s == 2e-3
    assert p["g"] == py.kf.g == rf.robot.gravity_m_s2
    assert p["mass_kg"] == py.mass_kg and p["beta0"] == py.beta0 == 0.4
    assert p["var_beta0"] == py.sigma_beta0 ** 2
    assert p["R"] == py.R.ravel().tolist() == [3e-4 ** 2, 0.0, 0.0, 0.03 ** 2]
    assert (p["raw"], p["open_s"], p["blank_s"]) == (True, 0.011, 0.07)
    assert_states(python_state(py), core.state, exact=True)
    assert same(core.estimate, estimate_of(py))
    assert math.isnan(core.estimate[3])  # no apex before the first flight
    assert _core.ESTIMATE_FIELDS == FIELDS == tuple(
        f.name for f in dataclasses.fields(py.estimate))


@pytest.mark.parametrize("contact", [True, False])
def test_reset_matches_exactly(ghent, contact):
    py, core = pair(ghent, beta0_1_s=0.3)
    py.reset(0.61, contact, 0.031)
    core.reset(0.61, contact, 0.031)
    assert_states(python_state(py), core.state, exact=True)
    assert same(core.estimate, estimate_of(py)) and math.isnan(core.estimate[3])
    assert core.estimate[4] is (not contact)


@pytest.mark.parametrize("robot", ROBOTS)
@pytest.mark.parametrize("mode", ["debounced", "raw"])
def test_random_jumping_streams(robot, mode):
    rf = load_robot(robot)
    py, core = pair(rf, contact=ContactGains(mode=mode))
    seen = Counter()
    for seed, bounces in ((1, True), (2, False)):
        seen += run_both(py, core, random_stream(seed, bounces=bounces))
    need = ["first_tick", "dt_floor", "nonuniform_dt", "touchdown", "apex", "takeoff",
            "flight", "stance_update", "friction_clamp"]
    if mode == "debounced":
        need += ["stance_open", "flight_closed"]  # the switch bounced, the debounce held
    missing = [p for p in need if seen[p] == 0]
    assert not missing, f"paths not reached: {missing} (seen {dict(seen)})"
    assert seen["touchdown"] >= 10


@pytest.mark.parametrize("gains", [
    dict(sigma_y_m=1e-3, sigma_v_m_s=0.1),
    dict(sigma_y_m=5e-5, sigma_v_m_s=0.002, beta0_1_s=2.0),
    dict(beta0_1_s=0.0, contact=ContactGains(open_s=0.0, blank_s=0.0)),
    dict(contact=ContactGains(open_s=0.12, blank_s=0.4)),
    dict(contact=ContactGains(mode="raw", open_s=0.2, blank_s=0.5), period_s=2e-3),
], ids=["loose", "tight-beta2", "no-debounce-time", "long-debounce", "raw-2ms"])
def test_non_default_gains(ghent, gains):
    py, core = pair(ghent, **gains)
    seen = run_both(py, core, random_stream(7, period_s=py.period_s))
    assert seen["touchdown"] > 0 and seen["takeoff"] > 0 and seen["stance_update"] > 0


def test_a_run_that_starts_in_flight(dfki):
    """A drop: reset in flight, the first tick is a flight one, the first touchdown closes a
    flight whose peak was the start."""
    py, core = pair(dfki)
    seen = run_both(py, core, random_stream(11, n=1500, start_closed=False))
    assert seen["first_tick"] == 1 and seen["touchdown"] > 0


@pytest.mark.parametrize("run", SIM_RUNS)
@pytest.mark.parametrize("mode", ["debounced", "raw"])
def test_simulated_jumping_run(sim_streams, run, mode):
    """The measurements of a closed-loop jumping run on the simulated rig, with the robot
    file's debounce and with the raw switches. The whole run agrees to 1e-12 (measured: 3e-14
    at most; the random streams' large learned friction is what needs RUN_RTOL)."""
    rf, stream, runtime_estimate = sim_streams[run]
    gains = rf.controller.contact
    py, core = pair(rf, contact=dataclasses.replace(gains, mode=mode))
    seen = run_both(py, core, stream, run_rtol=STEP_RTOL)
    assert seen["touchdown"] >= 2 and seen["takeoff"] >= 2 and seen["apex"] >= 1
    assert seen["stance_update"] > 500 and seen["flight"] > 100
    if SIM_RUNS[run][1] and mode == "debounced":  # the switches bounced, the debounce held
        assert seen["stance_open"] > 0
    if mode == gains.mode:  # the stream is what the runtime's estimator saw
        assert same(estimate_of(py), runtime_estimate)


@pytest.mark.parametrize("first", ["cpp", "python"])
def test_store_then_continue_in_the_other_language(ghent, first):
    """N ticks in one language, the state handed over, M more in the other: the same as M
    more in the first."""
    stream = random_stream(5, n=2400)
    head, tail = Stream(stream.start, stream.ticks[:1300]), Stream(stream.start,
                                                                  stream.ticks[1300:])
    py, core = pair(ghent)
    run_both(py, core, head)
    if first == "cpp":
        other = KalmanHeightEstimator(HopperModel(ghent.robot))
        core.store(other)
        assert_states(python_state(other), core.state, exact=True)
        assert same(estimate_of(other), core.estimate)
        seen = run_both(other, core, tail, reset=False)
    else:
        fresh = KalmanCore(KalmanHeightEstimator(HopperModel(ghent.robot)))
        fresh.load(py)
        assert_states(python_state(py), fresh.state, exact=True)
        seen = run_both(py, fresh, tail, reset=False)
    assert seen["touchdown"] > 0 and seen["takeoff"] > 0  # the tail crosses both switches


def test_store_load_round_trip_is_exact_mid_flight(ghent):
    """Handed over in the middle of a flight (debounce, peak, time stamp all live)."""
    stream = random_stream(3, n=2000)
    py, core = pair(ghent)
    k = next(k for k in range(300, 2000) if not stream.ticks[k][1]
             and all(not c for _, c, _ in stream.ticks[k:k + 60]))
    run_both(py, core, Stream(stream.start, stream.ticks[:k + 50]))
    state = core.state
    assert state["flight"] and state["t"] is not None and math.isfinite(state["peak"])
    target = KalmanHeightEstimator(HopperModel(ghent.robot))
    core.store(target)
    again = KalmanCore(target)
    assert_states(state, again.state, exact=True)
    assert_states(python_state(target), state, exact=True)
    assert same(again.estimate, core.estimate)


def test_a_singular_innovation_raises_where_python_raises(ghent):
    """scipy.linalg.inv (in filterpy's update) raises on a singular innovation covariance; the
    C++ tick stops at the same point (prediction done, no update), says why, and the binding
    raises the same error."""
    py, core = pair(ghent, sigma_y_m=0.0, sigma_v_m_s=0.0)
    py.reset(0.5, False)
    py.kf.P = np.diag([-1e-8, 0.0, 1.0])  # an impossible covariance: S = -1e-8 + 1e-8 = 0
    core.load(py)
    kin = LegKinematics(height_m=0.5)
    with pytest.raises(np.linalg.LinAlgError):
        py.update(0.0, True, kin)  # the touchdown's height update
    with pytest.raises(np.linalg.LinAlgError, match="singular"):
        core.update(0.0, True, kin)
    assert core.error == 2
    assert_states(python_state(py), core.state, exact=True)
    assert core.estimate[3] == estimate_of(py)[3] == 0.5  # the apex was closed first
    py.kf.P = np.diag([1e-4, 1e-2, 1e-2])  # a valid covariance again: both go on
    core.load(py)
    py.update(1e-3, True, kin)
    core.update(1e-3, True, kin)
    assert core.error == 0
    assert_states(python_state(py), core.state)


@pytest.mark.parametrize("channel", ["com_rate_m_s", "vy_m_s", "height_m"])
def test_a_non_finite_measurement_is_no_measurement(ghent, channel):
    """A NaN joint angle or velocity (the supervisor trips on it in the same tick): both paths
    hold the filter on that tick and go on from there, the same. (The Python filter used to let
    it poison its covariance and raise a few ticks later, out of ``Runtime.run``.)"""
    stream = random_stream(4, n=2500, bounces=False)
    nan_ticks = []
    for want_flight in (True, False):  # one in flight, one in stance
        k = next(k for k in range(300 + 900 * want_flight, 2500)
                 if stream.ticks[k][1] != want_flight and stream.ticks[k - 1][1] != want_flight)
        t_s, closed, kin = stream.ticks[k]
        stream.ticks[k] = (t_s, closed, dataclasses.replace(kin, **{channel: math.nan}))
        nan_ticks.append(k)
    py, core = pair(ghent)
    run_both(py, core, stream)  # every tick compared; neither raises
    assert np.isfinite(core.state["P"]).all() and np.isfinite(core.state["x"]).all()
    # the hold itself: the NaN tick changes nothing, on either path
    py, core = pair(ghent)
    py.reset(*stream.start)
    core.reset(*stream.start)
    for k, (t_s, closed, kin) in enumerate(stream.ticks[: nan_ticks[0] + 1]):
        if k == nan_ticks[0]:
            before, est_before = python_state(py), estimate_of(py)
            core_before, core_est_before = core.state, core.estimate
        py.update(t_s, closed, kin)
        core.update(t_s, closed, kin)
    assert_states(before, python_state(py), exact=True)
    assert core.state == core_before
    assert same(est_before, estimate_of(py)) and same(core_est_before, core.estimate)
    assert core.error == 0


@pytest.mark.parametrize("mode", ["debounced", "raw"])
def test_contact_debounce_alone(mode):
    """ContactCore against ContactDebounce: bounces, glitches, both modes, exactly."""
    gains = ContactGains(mode=mode, open_s=0.02, blank_s=0.04)
    py = ContactDebounce(gains)
    py.reset(True, 0.0)
    core = ContactCore(py)
    rng = np.random.default_rng(42)
    t, changes = 0.0, Counter()
    for k in range(5000):
        t += 1e-3 * rng.choice([1.0, 1.0, 1.0, 0.0, 2.5])
        closed = bool(rng.random() < (0.9 if (k // 150) % 2 == 0 else 0.1))
        was = py.stance
        a, b = py.update(t, closed), core.update(t, closed)
        assert a == b, f"tick {k}"
        assert contact_state(py) == core.state, f"tick {k}"
        if was != a:
            changes["landing" if a else "takeoff"] += 1
        elif not a and closed:
            changes["blanked"] += 1
        elif a and not closed:
            changes["held"] += 1
    assert changes["landing"] > 5 and changes["takeoff"] > 5
    if mode == "debounced":
        assert changes["blanked"] > 0 and changes["held"] > 0
    other = ContactDebounce(gains)
    core.store(other)
    assert contact_state(other) == contact_state(py)
    core.reset(False, 1.5)
    py.reset(False, 1.5)
    assert contact_state(py) == core.state
    core.load(other)
    assert core.state == contact_state(other)


@pytest.mark.parametrize("what, by, check", [
    ("height", 1e-9, "one step"), ("com_rate", 1e-9, "one step"), ("contact", None, "one step"),
    ("height", 1e-6, "free run"), ("contact", None, "free run")])
def test_the_harness_catches_a_one_tick_difference(ghent, what, by, check):
    """Perturb one input of one stance tick on the C++ side only: each comparison fails."""
    stream = random_stream(9, n=800)
    k_bad = next(k for k, (_, closed, _) in enumerate(stream.ticks)
                 if closed and k > 400 and stream.ticks[k - 1][1])

    def perturb(k, closed, kin):
        if k != k_bad:
            return closed, kin
        if what == "contact":
            return not closed, kin
        field = {"height": "height_m", "com_rate": "com_rate_m_s"}[what]
        return closed, dataclasses.replace(kin, **{field: getattr(kin, field) + by})

    py, core = pair(ghent)
    run_both(py, core, stream, checks=(check,))  # unperturbed: passes
    py, core = pair(ghent)
    with pytest.raises(AssertionError, match=check):
        run_both(py, core, stream, perturb=perturb, checks=(check,))


def test_update_many_is_update_on_each_row(sim_streams):
    """The batch call (the benchmark's, tools/tick_estimator_bench.py) runs the same C++ tick:
    bit-equal to one update a tick; a row that raises is named."""
    rf, stream, _ = sim_streams["dfki"]
    est = KalmanHeightEstimator(HopperModel(rf.robot), contact=rf.controller.contact)
    one, many = KalmanCore(est), KalmanCore(est)
    for core in (one, many):
        core.reset(*stream.start)
    t_s = np.array([t for t, _, _ in stream.ticks])
    contact = np.array([c for _, c, _ in stream.ticks])
    kin = np.array([[getattr(k, f.name) for f in dataclasses.fields(k)]
                    for _, _, k in stream.ticks])
    rows = many.update_many(t_s, contact, kin)
    for k, (t, c, kn) in enumerate(stream.ticks):
        e = one.update(t, c, kn)
        assert same(tuple(rows[k, :4]) + (bool(rows[k, 4]),) + tuple(rows[k, 5:]), e), k
    assert one.state == many.state
    assert np.count_nonzero(np.diff(rows[:, 4])) >= 4  # it flew
    kin[1500:, 5] = math.nan  # com_rate from row 1500: no measurement, the filter holds
    many.reset(*stream.start)
    rows = many.update_many(t_s, contact, kin)
    held = rows[1500:]
    assert np.array_equal(held, np.broadcast_to(rows[1499], held.shape), equal_nan=True)
    assert np.isfinite(many.state["P"]).all()
    with pytest.raises(ValueError, match="same length"):
        many.update_many(t_s[:-1], contact, kin)


# --- the ballistic estimator (the robot files' default) -----------------------------------------


def ballistic_state(est) -> dict:
    """The Python ballistic estimator's state, in BallisticCore.state's layout."""
    return {"t0": est._t0, "y0": est._y0, "v0": est._v0, "peak": est._peak,
            "flight": est._flight, "contact": contact_state(est.contact)}


@pytest.mark.parametrize("mode", ["debounced", "raw"])
@pytest.mark.parametrize("ground_m", [0.0, 0.12])
def test_the_ballistic_estimator_matches_exactly(mode, ground_m):
    """BallisticCore against BallisticEstimator on the random jumping streams (bounces,
    glitches, repeated and late time stamps), both debounce modes, on the ground and on a
    trampoline's top: every estimate and the final state bit for bit, every path reached; then
    stored into a fresh estimator, both go on the same."""
    from hopper_rt.control.estimator import BallisticEstimator

    gains = ContactGains(mode=mode, open_s=0.02, blank_s=0.04)
    py = BallisticEstimator(9.81, ground_m, contact=gains)
    stream = random_stream(7, n=4000)
    py.reset(*stream.start[:2])
    core = _core.BallisticCore(py)
    apexes = flights = 0
    for t_s, closed, kin in stream.ticks:
        was = py._flight
        e = py.update(t_s, closed, kin)
        assert same(estimate_of(py), core.update(t_s, closed, kin)), t_s
        flights += e.flight and not was
        apexes += was and not e.flight and math.isfinite(e.last_apex_m)
    assert core.state == ballistic_state(py)
    assert flights >= 5 and apexes >= 5
    fresh = BallisticEstimator(9.81, ground_m, contact=gains)
    core.store(fresh)
    assert ballistic_state(fresh) == ballistic_state(py)
    assert same(estimate_of(fresh), estimate_of(py))
    for t_s, closed, kin in random_stream(8, n=500).ticks:  # go on from the stored state
        t_s += stream.ticks[-1][0]
        py.update(t_s, closed, kin)
        fresh.update(t_s, closed, kin)
        assert same(estimate_of(py), core.update(t_s, closed, kin))
    assert same(estimate_of(fresh), estimate_of(py))
    core.load(fresh)
    assert core.state == ballistic_state(fresh)
