"""The compiled supervisor (``SupervisorCore``, C++) against its reference, ``Supervisor``.

Both paths are fed the same event streams (checks with their keyword inputs, driver faults
reported after a check, hold/enable, and operator resets, which stay Python: the C++ path
stores, resets in Python and loads again); every output and the whole final state (faults with
their words, clamps, counts, the latch, the ring buffer, the dumps and the private per-joint
state) must be **bit-identical** (no tolerance: both compute the same operations in the same
order; NaNs and signed zeros compared by their bits).

Streams: one scenario per ``# check:`` block of ``safety/supervisor.py`` (both trip actions),
seeded random streams with injected faults on every shipped stage of every robot file, and
the real streams of the simulated rig (a jumping run; the fault matrix's runs). Each check
block is shown to matter: with the block removed from the Python source (the mutation test's
mutant), some stream of the battery must come out different from the C++ path.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_safety import DAMP, LIM, meas, plausible_runs  # its limits: narrow envelopes

from hopper_rt.core import compiled
from hopper_rt.core.types import Measurement
from hopper_rt.robots import builtin_robots, load_robot
from hopper_rt.safety.config import STAGES
from hopper_rt.safety.supervisor import (
    CLAMP_KINDS,
    RING_TICKS,
    Detail,
    Supervisor,
    TripCode,
    fault_detail,
)

_core, _reason = compiled.terms_core()
if _core is None or not hasattr(_core, "SupervisorCore"):
    pytest.skip(f"the compiled supervisor is not built: {_reason or 'no SupervisorCore'}",
                allow_module_level=True)
SupervisorCore = _core.SupervisorCore

ROBOTS = {name: load_robot(name) for name in builtin_robots()}
GHENT = ROBOTS["ghent"]
def shipped_limits():
    """Every stage of every robot file with its shipped trip action, and with the other one."""
    out = {}
    for name, rf in ROBOTS.items():
        for stage in STAGES:
            lim = rf.safety.stage(stage)
            other = "zero" if lim.trip_action == "damp" else "damp"
            out[f"{name}-{stage}"] = lim
            out[f"{name}-{stage}-{other}"] = dataclasses.replace(lim, trip_action=other)
    return out


SHIPPED = shipped_limits()


# --- the harness -------------------------------------------------------------------------------
def chk(m, cmd=(0.0, 0.0), **kw):
    """A check event: the measurement, the command, the keyword inputs."""
    return ("check", m, np.array(cmd, dtype=float), kw)


def apply(ev, sup: Supervisor, core) -> None:
    """One event on the Python supervisor (core None) or on the C++ core."""
    kind, target = ev[0], sup if core is None else core
    if kind == "check":
        target.check(ev[1], ev[2], **ev[3])
    elif kind == "report":
        target.report_driver_fault(ev[1], ev[2])
    elif kind == "hold":
        target.hold()
    elif kind == "enable":
        target.enable()
    elif kind == "reset":  # Python only: the C++ path hands over and takes back
        if core is not None:
            core.store(sup)
        sup.request_reset(ev[1], ev[2], ev[3], data_fresh=ev[4])
        if core is not None:
            core.load(sup)
    else:
        raise ValueError(kind)


def run(events, limits, path="py", *, period_s=1e-3, max_records=10000, cls=Supervisor,
        switch_at=(), perturb=None):
    """Run ``events`` on ``path`` ("py" or "cpp"); at each index of ``switch_at`` the other path
    takes over (C++ -> Python: store; Python -> C++: a new core, or load into the old one).

    Returns:
        (outputs after every event (n, 2), the supervisor holding the final state, whether it
        was latched after every event (n,)).

    """
    sup = cls(limits, period_s=period_s, max_records=max_records)
    core = SupervisorCore(sup) if path == "cpp" else None
    last_core = core
    outs = np.empty((len(events), 2))
    latched = np.zeros(len(events), dtype=bool)
    for i, ev in enumerate(events):
        if i in switch_at:
            if core is not None:
                core.store(sup)
                core = None
            elif last_core is None or i % 2:
                core = last_core = SupervisorCore(sup)
            else:
                last_core.load(sup)
                core = last_core
        if perturb is not None and core is not None:
            ev = perturb(i, ev)
        apply(ev, sup, core)
        now = sup if core is None else core
        outs[i] = now.out
        latched[i] = now.latched
    if core is not None:
        core.store(sup)
    return outs, sup, latched


def _norm(x):
    """A comparable form: floats by their bits (NaN, signed zeros), arrays by their bytes."""
    if isinstance(x, float):
        return ("f", struct.pack("<d", x))
    if isinstance(x, np.ndarray):
        return ("a", x.shape, x.dtype.str, x.tobytes())
    if dataclasses.is_dataclass(x):  # Fault, Clamp (a mutant's module has its own classes)
        return (type(x).__name__, *(_norm(getattr(x, f.name)) for f in dataclasses.fields(x)))
    if isinstance(x, dict):
        return {k: _norm(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_norm(v) for v in x]
    return x


def state_of(sup: Supervisor) -> dict:
    """Everything a supervisor holds (the state round trip's and the records)."""
    return _norm({"state": sup.export_state(), "faults": sup.faults, "clamps": sup.clamps,
                  "clamp_counts": sup.clamp_counts, "dumps": sup.dumps,
                  "needs_enable": sup.needs_enable})


def first_difference(a: dict, b: dict) -> str | None:
    for key in a:
        if a[key] != b[key]:
            if isinstance(a[key], dict):
                sub = [k for k in a[key] if a[key][k] != b[key][k]]
                return f"{key}: {sub}"
            if isinstance(a[key], list):
                if len(a[key]) != len(b[key]):
                    return f"{key}: {len(a[key])} records against {len(b[key])}"
                i = next(i for i, (x, y) in enumerate(zip(a[key], b[key], strict=True)) if x != y)
                return f"{key}[{i}]: {a[key][i]} against {b[key][i]}"
            return key
    return None


def compare(events, limits, **kw) -> tuple[np.ndarray, Supervisor]:
    """Run both paths; assert bit-identical outputs and final state; return the Python run."""
    outs_py, py, lat_py = run(events, limits, "py", **kw)
    outs_c, cpp, lat_c = run(events, limits, "cpp", **kw)
    bad = np.flatnonzero(np.any(outs_py.view(np.uint64) != outs_c.view(np.uint64), axis=1))
    assert bad.size == 0, (f"outputs differ first at event {bad[0]}: python {outs_py[bad[0]]}, "
                           f"C++ {outs_c[bad[0]]}")
    assert np.array_equal(lat_py, lat_c), "the latch differs"
    diff = first_difference(state_of(py), state_of(cpp))
    assert diff is None, f"final state differs: {diff}"
    py.latched_at = lat_py
    return outs_py, py


def differs(events, limits, cls) -> bool:
    """Whether ``cls`` (a mutant) gives other outputs or another final state than the C++ core."""
    outs_m, m, _ = run(events, limits, "py", cls=cls)
    outs_c, c, _ = run(events, limits, "cpp")
    return (not np.array_equal(outs_m.view(np.uint64), outs_c.view(np.uint64))
            or state_of(m) != state_of(c))


def paths(sup: Supervisor, outs: np.ndarray, latched: np.ndarray, events) -> set[str]:
    """The paths a run went through (so a scenario that stops reaching its path fails)."""
    seen = {f"trip:{f.code.name}" for f in sup.faults}
    seen |= {f"clamp:{k}" for k, n in sup.clamp_counts.items() if n}
    if np.any(outs[latched] != 0.0):
        seen.add("damped")
    if len(sup.dumps) >= 2:  # latched, reset, latched again
        seen.add("reset")
    if any(ev[0] == "report" for ev in events):
        seen.add("report")
    return seen


# --- one scenario per check block --------------------------------------------------------------
def steady(n=20, q=(0.5, -1.0), dq=(0.0, 0.0), cmd=(-3.6, 2.0), t0=0, dt=1e-3, tau=(0.0, 0.0)):
    """``n`` consistent ticks (positions advancing with the reported velocity) and the last q."""
    q = np.array(q, dtype=float)
    evs = []
    for k in range(n):
        evs.append(chk(meas(q=tuple(q), dq=dq, tau=tau, seq=t0 + k, t=(t0 + k) * dt), cmd))
        q = q + np.array(dq) * dt
    return evs, q


def scenarios() -> dict[str, tuple[list, object]]:
    """Named event streams and their limits, each aimed at one check block or trip path."""
    s = {}
    nan, inf = math.nan, math.inf
    for lim_name, lim in (("zero", LIM), ("damp", DAMP)):
        pre, q = steady(30, dq=(0.5, -0.5), cmd=(20.0, -20.0))
        # finite: each value of each joint, NaN and both infinities, and a sum overflowing
        for j in (0, 1):
            for field, bad in (("q", nan), ("dq", inf), ("tau", -inf), ("cmd", nan)):
                vals = {"q": list(q), "dq": [0.5, -0.5], "tau": [0.0, 0.0], "cmd": [5.0, 5.0]}
                vals[field][j] = bad
                ev = chk(meas(q=vals["q"], dq=vals["dq"], tau=vals["tau"], seq=30, t=0.03),
                           vals["cmd"])
                s[f"finite-{field}-{j}-{lim_name}"] = (pre + [ev] + steady(
                    40, q=tuple(q), dq=(0.5, -0.5), t0=31)[0], lim)
        s[f"finite-overflow-{lim_name}"] = ([chk(meas(tau=(1e308, 1e308)), (1e308, 0.0))],
                                            lim)
        # envelope at the limit (and pulling back in), braking envelope, torque and rate clamps
        s[f"envelope-limit-{lim_name}"] = ([chk(meas(q=(1.5, 0.3), seq=k), (30.0, 30.0))
                                            for k in range(5)]
                                           + [chk(meas(q=(-0.5, -2.8), seq=5 + k),
                                                    (-30.0 + k, 30.0)) for k in range(5)], lim)
        s[f"envelope-brake-{lim_name}"] = (
            steady(30, q=(1.40, -2.70), dq=(3.0, -3.0), cmd=(20.0, -20.0))[0]
            + steady(30, q=(-0.45, 0.25), dq=(-3.0, 3.0), cmd=(-20.0, 20.0), t0=30)[0], lim)
        s[f"clamps-{lim_name}"] = ([chk(meas(seq=k), (40.0 * (-1) ** (k // 7), -500.0 + k))
                                    for k in range(30)], lim)
        # the trips
        s[f"trip-torque-{lim_name}"] = (pre + steady(20, q=tuple(q), tau=(0.0, 200.0), t0=30)[0],
                                        lim)
        s[f"trip-position-{lim_name}"] = (pre + [chk(meas(q=(2.0, -1.0), seq=30), (5.0, 5.0)),
                                                 chk(meas(q=(2.0, -3.5), seq=31))], lim)
        s[f"trip-velocity-{lim_name}"] = (pre + steady(20, q=tuple(q), dq=(0.5, 7.0), t0=30)[0],
                                          lim)
        jump = [chk(meas(q=(0.5, -1.0))), chk(meas(q=(0.7, -1.0), seq=1)),
                chk(meas(q=(0.9, -1.0), seq=4), missed_frames=3)]
        s[f"trip-encoder-jump-{lim_name}"] = (jump, lim)
        s[f"encoder-jump-missed-{lim_name}"] = ([chk(meas(q=(0.5, -1.0))),
                                                 chk(meas(q=(0.58, -1.0), seq=3),
                                                       missed_frames=2)], lim)
        frozen = dataclasses.replace(lim, frozen_ticks=10, frozen_torque_nm=5.0)
        s[f"trip-frozen-speed-{lim_name}"] = (
            steady(30, tau=(20.0, 0.0))[0]
            + steady(15, dq=(0.5, 0.0), tau=(20.0, 0.0), t0=30)[0][:1] * 15, frozen)
        s[f"trip-frozen-torque-{lim_name}"] = (
            [chk(meas(tau=(20.0 + (k > 12) * 10.0, 1.0), seq=k)) for k in range(30)], frozen)
        s[f"trip-missed-frames-{lim_name}"] = (pre + [chk(meas(q=tuple(q), seq=33),
                                                            missed_frames=3)], lim)
        s[f"trip-stale-{lim_name}"] = (pre + [chk(meas(q=tuple(q), dq=(0.5, -0.5), seq=29),
                                                    stale_ticks=k + 1) for k in range(5)], lim)
        s[f"trip-out-of-order-{lim_name}"] = (pre + [chk(meas(q=tuple(q), seq=5),
                                                           out_of_order=True)], lim)
        s[f"trip-overrun-{lim_name}"] = (pre + [chk(meas(q=tuple(q), seq=30 + k),
                                                      overrun=k != 2, lateness_s=1e-3 * k)
                                                for k in range(12)], lim)
        s[f"trip-stall-{lim_name}"] = (pre + [chk(meas(q=tuple(q), seq=30),
                                                    stall_s=lim.stall_limit_s * 0.9),
                                              chk(meas(q=tuple(q), seq=31), stall_s=2.0)], lim)
        s[f"trip-estop-{lim_name}"] = (pre + steady(50, q=tuple(q), dq=(0.5, -0.5), t0=30)[0][:1]
                                       + [chk(meas(q=tuple(q), seq=31, estop=True))], lim)
        s[f"trip-driver-{lim_name}"] = (pre + [
            chk(meas(q=tuple(q), seq=30, fault="drive 2 overcurrent")),
            chk(meas(q=tuple(q), seq=31, fault="drive 2 overcurrent")),
            chk(meas(q=tuple(q), seq=32, fault="read failed: timeout"))], lim)
        s[f"trip-watchdog-{lim_name}"] = (pre + [chk(meas(q=tuple(q), seq=30),
                                                       watchdog_ok=False)], lim)
        s[f"report-driver-fault-{lim_name}"] = (pre + [("report", "write failed: EIO", 0.029)]
                                                + steady(30, q=tuple(q), dq=(0.5, -0.5),
                                                         t0=30)[0], lim)
        s[f"report-at-start-{lim_name}"] = ([("report", "write failed: closed", 0.0),
                                             chk(meas(), (10.0, 10.0))], lim)
        # hold / enable, and the reset protocol (a second latch after the reset)
        s[f"hold-enable-{lim_name}"] = ([("hold",)] + steady(10, cmd=(10.0, -10.0))[0]
                                        + [("enable",)] + steady(10, cmd=(10.0, -10.0), t0=10)[0],
                                        lim)
        m50 = meas(seq=50)
        z = np.zeros(2)
        s[f"reset-{lim_name}"] = ([chk(meas(estop=True))] + steady(20, t0=1)[0]
                                  + [("reset", True, meas(estop=True), z, True),
                                     ("reset", False, m50, z, True),
                                     ("reset", True, m50, np.array([1.0, 0.0]), True),
                                     ("reset", False, m50, z, True),
                                     ("reset", True, m50, z, False),
                                     ("reset", False, m50, z, True),
                                     ("reset", True, m50, z, True),
                                     ("enable",)]
                                  + steady(20, dq=(0.5, 0.0), cmd=(10.0, 10.0), t0=51)[0]
                                  + [chk(meas(q=(0.51, -1.0), seq=71), watchdog_ok=False)]
                                  + steady(20, q=(0.51, -1.0), t0=72)[0], lim)
        # ring wrap-around before the dump, and a max_records smaller than the clamps
        s[f"ring-wrap-{lim_name}"] = (steady(RING_TICKS + 37, dq=(0.3, -0.3),
                                             cmd=(150.0, -150.0))[0]
                                      + [chk(meas(seq=999, estop=True))], lim)
    # the damping: the tripping signal, a stopped stream, energy, bound, rate, trust
    spike, q = steady(20, dq=(0.2, -0.4))
    ground = GHENT.safety.stage("ground")
    q2 = q.copy()
    tail = []
    for k in range(20, 60):
        tail.append(chk(meas(q=tuple(q2), dq=(100.0, -0.4), seq=k, t=k * 1e-3)))
        q2 = q2 + np.array([0.2, -0.4]) * 1e-3
    s["damp-spike"] = (spike + tail, ground)
    stream, q = steady(20, dq=(1.0, 0.0), cmd=(-10.0, 0.0))
    frozen_m = meas(q=tuple(q), dq=(1.0, 0.0), seq=19, t=0.02)
    s["damp-stream-stops"] = (stream + [chk(frozen_m, stale_ticks=k + 1) for k in range(10)],
                              DAMP)
    evs, q = steady(30, dq=(1.0, -1.0), cmd=(40.0, -40.0))
    evs.append(chk(meas(q=tuple(q), dq=(1.0, -1.0), seq=30, t=0.03, estop=True)))
    for k in range(31, 31 + 700):
        v = 1.0 if k < 230 else -1.0
        q = q + np.array([v, -v]) * 1e-3
        evs.append(chk(meas(q=tuple(q), dq=(v, -v), seq=k, t=k * 1e-3)))
    s["damp-energy-reversal"] = (evs, DAMP)
    evs, q = steady(30, dq=(5.0, 0.0), cmd=(40.0, 0.0))
    evs.append(chk(meas(q=tuple(q), dq=(5.0, 0.0), seq=30, estop=True)))
    for k in range(31, 80):
        q = q + np.array([5.0, 0.0]) * 1e-3
        evs.append(chk(meas(q=tuple(q), dq=(5.0, 0.0), seq=k)))
    s["damp-bound-rate"] = (evs, DAMP)
    s["damp-bound-budget"] = (evs, dataclasses.replace(DAMP, damp_max_nm=15.0,
                                                       rate_limit_nm_s=3000.0))
    evs, q = steady(30, cmd=(10.0, 0.0))
    evs.append(chk(meas(q=tuple(q), seq=30, estop=True)))
    for k in range(31, 60):
        q = q + np.array([-0.1, 0.0]) * 1e-3
        evs.append(chk(meas(q=tuple(q), dq=(0.3, 0.0), seq=k)))
    s["damp-against-positions"] = (evs, DAMP)
    evs, q = steady(20, cmd=(20.0, 20.0))
    evs += [chk(meas(q=tuple(q), seq=20, estop=True)), chk(meas(q=tuple(q), dq=(2.0, 2.0),
                                                                    seq=21))]
    s["damp-untrusted"] = (evs, DAMP)
    # damping from a small velocity that disagrees only a little (trust tolerance), the rate
    # limit stepping the damping up from zero
    evs, q = steady(40, dq=(2.0, -2.0), cmd=(0.0, 0.0))
    evs.append(chk(meas(q=tuple(q), dq=(2.0, -2.0), seq=40, estop=True)))
    for k in range(41, 120):
        q = q + np.array([2.0, -2.0]) * 1e-3
        evs.append(chk(meas(q=tuple(q), dq=(2.0 + 0.9 * (k > 100), -2.4), seq=k)))
    s["damp-from-zero"] = (evs, dataclasses.replace(DAMP, rate_limit_nm_s=2000.0))
    # the limits' edge values: no braking distance, no damping time, no damping budget, none
    # from the gain
    for key, value in (("brake_distance_rad", 0.0), ("damp_s", 0.0), ("damp_max_nm", 0.0),
                       ("damp_nm_s_rad", 0.0)):
        lim = dataclasses.replace(DAMP, **{key: value})
        evs, q = steady(30, q=(1.40, -2.70), dq=(3.0, -3.0), cmd=(20.0, -20.0))
        evs.append(chk(meas(q=tuple(q), dq=(3.0, -3.0), seq=30, t=0.03, estop=True)))
        s[f"edge-{key}-0"] = (evs + steady(100, q=tuple(q), dq=(-1.0, 1.0), t0=31)[0], lim)
    s["damp-from-zero-pre"] = (steady(40, dq=(2.0, -2.0), cmd=(12.0, -12.0))[0] + evs[40:],
                               dataclasses.replace(DAMP, rate_limit_nm_s=2000.0))
    return s


SCENARIOS = scenarios()


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_scenario_is_identical(name):
    events, limits = SCENARIOS[name]
    compare(events, limits)


def test_scenarios_reach_every_trip_code_and_path():
    seen = set()
    for events, limits in SCENARIOS.values():
        outs, sup, latched = run(events, limits)
        seen |= paths(sup, outs, latched, events)
    want = {f"trip:{c.name}" for c in TripCode if c != TripCode.NONE}
    want |= {f"clamp:{k}" for k in CLAMP_KINDS} | {"damped", "reset", "report"}
    assert want <= seen, want - seen


# --- seeded random streams with injected faults, every shipped stage --------------------------
FAULTS = ("nan", "inf", "jump", "frozen", "stale", "drop", "out_of_order", "overrun", "stall",
          "estop", "driver", "watchdog", "report", "torque", "spike", "beyond", "nan_cmd")


def random_stream(seed: int, limits, n: int = 700, fault: str | None = None) -> list:
    """A plausible run (positions following the reported velocity, often near and heading for
    a limit, commands from small to far beyond the clamp) with ``fault`` injected at a random
    tick (and, now and then, a second one later), hold/enable at the start and an operator
    reset after the latch."""
    rng = np.random.default_rng(seed)
    dt = 1e-3
    lims = (limits.hip_rad, limits.knee_rad)
    q = [float(rng.uniform(lo + 0.02, hi - 0.02)) for lo, hi in lims]
    vcap = 0.9 * min(limits.velocity_limit_rad_s, 5.0)
    v = (rng.uniform(-0.5, 0.5, 2) * vcap).tolist()
    scale = float(rng.choice([0.2, 1.0, 3.0])) * limits.torque_limit_nm
    hold_for = limits.frozen_ticks + 40 if fault == "frozen" else 80
    at = int(rng.integers(min(n // 4, max(n - hold_for, 1)), max(n - hold_for, n // 4 + 1)))
    at = at if fault else n + 1
    again = int(rng.integers(at + 10, n)) if fault and at + 10 < n and rng.random() < 0.5 else -1
    # the per-tick draws at once (plain floats: fast to generate)
    acc = rng.uniform(-40.0, 40.0, (n, 2)).tolist()
    new_cmd = (rng.random(n) < 0.1).tolist()
    cmds = rng.uniform(-scale, scale, (n, 2)).tolist()
    taus = (rng.uniform(-0.3, 0.3, (n, 2)) * limits.trip_torque_nm).tolist()
    late = rng.uniform(0.0, 2e-4, n).tolist()
    pick = rng.integers(0, 6, n).tolist()
    sign = rng.choice([-1.0, 1.0], n).tolist()
    coin = rng.random(n).tolist()
    evs: list = []
    warm = int(rng.integers(0, 20))
    if warm:
        evs.append(("hold",))
    cmd = cmds[0]
    frozen_q = None
    stale = 0
    seq = 0
    for k in range(n):
        if k == warm and warm:
            evs.append(("enable",))
        for j, (lo, hi) in enumerate(lims):
            v[j] = max(-vcap, min(vcap, v[j] + acc[k][j] * dt))
            if q[j] > hi + 0.1 and v[j] > 0 or q[j] < lo - 0.1 and v[j] < 0:
                v[j] = -v[j]  # turn back beyond the envelope (not beyond the trip)
            q[j] += v[j] * dt
        if new_cmd[k]:
            cmd = cmds[k]
        kw: dict = {"lateness_s": late[k]}
        qq, vv, tau, c = list(q), list(v), list(taus[k]), list(cmd)
        estop, text = False, ""
        seq += 1
        kind = fault if k in (at, again) else None
        if kind is None and frozen_q is not None:
            qq = list(frozen_q)
        if stale and evs[-1][0] == "check":  # the same frame again
            stale += 1
            evs.append(("check", evs[-1][1], np.array(c), {**kw, "stale_ticks": stale}))
            continue
        j, which = pick[k] % 2, pick[k] // 2  # a joint; q, dq or tau
        if kind == "nan":
            (qq, vv, tau)[which][j] = math.nan
        elif kind == "inf":
            (qq, vv, tau)[which][j] = sign[k] * math.inf
        elif kind == "nan_cmd":
            c[j] = math.nan
        elif kind == "jump":
            qq[j] += sign[k] * 3 * limits.encoder_jump_rad
        elif kind == "frozen":
            frozen_q = list(qq)
            vv = [max(abs(x), 2 * limits.frozen_speed_rad_s + 0.1) for x in vv]
        elif kind == "stale":
            stale = 1
            kw["stale_ticks"] = 1
        elif kind == "drop":
            kw["missed_frames"] = 1 + pick[k] % (limits.max_missed_frames + 2)
            seq += kw["missed_frames"]
        elif kind == "out_of_order":
            kw["out_of_order"] = True
            seq -= 3
        elif kind == "overrun":
            kw["overrun"] = True
        elif kind == "stall":
            kw["stall_s"] = (0.5 + 2.5 * coin[k]) * limits.stall_limit_s
        elif kind == "estop":
            estop = True
        elif kind == "driver":
            text = ("drive 1 overcurrent", "read failed: CAN bus off")[j]
        elif kind == "watchdog":
            kw["watchdog_ok"] = False
        elif kind == "torque":
            tau[j] = sign[k] * 1.5 * limits.trip_torque_nm
        elif kind == "spike":
            vv[j] = sign[k] * 1.5 * limits.velocity_limit_rad_s
        elif kind == "beyond":
            qq[j] = lims[j][1] + limits.brake_distance_rad + 0.3
        if fault == "overrun" and at <= k < at + limits.overrun_trip_ticks + 2:
            kw["overrun"] = True
        if fault == "driver" and k > at and coin[k] < 0.3:
            text = "drive 1 overcurrent"
        evs.append(chk(meas(q=qq, dq=vv, tau=tau, seq=seq, t=k * dt, estop=estop, fault=text),
                       c, **kw))
        if kind == "report":
            evs.append(("report", "write failed: EPIPE", k * dt))
        if fault and k == at + hold_for:  # the operator tries a reset (often refused: moving)
            zero_m = meas(q=q, seq=seq, t=k * dt)
            evs += [("reset", False, zero_m, np.zeros(2), True),
                    ("reset", True, zero_m, np.zeros(2), True), ("enable",)]
            frozen_q, stale = None, 0
    return evs


@functools.lru_cache(maxsize=None)
def random_case(lim_name: str, fault: str | None, seed: int) -> list:
    """:func:`random_stream` on a shipped limit set, made once per session."""
    return random_stream(seed, SHIPPED[lim_name], fault=fault)


RANDOM = [(f"{lim_name}-{fault}", lim_name, fault, seed)
          for seed, (lim_name, fault) in enumerate(
              (name, f) for i, name in enumerate(sorted(SHIPPED))
              for k, f in enumerate((None, *FAULTS)) if (i + k) % 3 == 0)]
"""A third of (limits x fault) pairs, the thirds rotating with the limits: every fault on
every robot's stages, every limit set with some faults."""


@pytest.mark.parametrize("name,lim_name,fault,seed", RANDOM, ids=[r[0] for r in RANDOM])
def test_random_stream_is_identical(name, lim_name, fault, seed):
    compare(random_case(lim_name, fault, seed), SHIPPED[lim_name])


def test_random_streams_reach_every_trip_code_and_both_actions():
    seen, actions = set(), set()
    for _, lim_name, fault, seed in RANDOM:
        lim = SHIPPED[lim_name]
        events = random_case(lim_name, fault, seed)
        outs, sup, latched = run(events, lim)
        seen |= paths(sup, outs, latched, events)
        if sup.faults:
            actions.add(lim.trip_action)
    want = {f"trip:{c.name}" for c in TripCode if c != TripCode.NONE}
    want |= {f"clamp:{k}" for k in CLAMP_KINDS} | {"damped", "report"}
    assert want <= seen, want - seen
    assert actions == {"zero", "damp"}
    assert {f for _, _, f, _ in RANDOM} == {None, *FAULTS}
    assert {n.split("-")[0] for _, n, _, _ in RANDOM} == set(ROBOTS)


@settings(max_examples=150, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(st.integers(0, 2 ** 32 - 1), st.sampled_from(sorted(SHIPPED) + ["LIM", "DAMP"]),
       st.sampled_from((None, *FAULTS)), st.integers(20, 400))
def test_property_identical(seed, lim_name, fault, n):
    lim = {"LIM": LIM, "DAMP": DAMP}.get(lim_name) or SHIPPED[lim_name]
    compare(random_stream(seed, lim, n=n, fault=fault), lim)


@settings(max_examples=100, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(plausible_runs(), st.sampled_from([LIM, DAMP]))
def test_property_identical_on_the_property_tests_runs(ticks, limits):
    compare([chk(meas(q=q, dq=dq, tau=tau, seq=k, t=k * 1e-3, estop=estop), cmd)
             for k, (q, dq, tau, estop, cmd) in enumerate(ticks)], limits)


def test_max_records_and_a_period_other_than_1_ms():
    events, _ = SCENARIOS["ring-wrap-zero"]
    _, sup = compare(events, LIM, max_records=5)
    assert len(sup.clamps) == 5 and sum(sup.clamp_counts.values()) > 5
    events, _ = SCENARIOS["damp-energy-reversal"]
    _, sup = compare(events, DAMP, period_s=2.5e-3)
    assert sup.period_s == 2.5e-3 and sup.faults


# --- the real streams: the simulated rig ------------------------------------------------------
class Recording(Supervisor):
    """The reference supervisor, recording every call it gets (the runtime's own stream)."""

    made: list[Recording] = []

    def __init__(self, *a, **kw) -> None:
        super().__init__(*a, **kw)
        self.events: list = []
        Recording.made.append(self)

    def check(self, meas, command, **kw):
        self.events.append(chk(Measurement().copy_from(meas), np.array(command, dtype=float),
                                 **kw))
        return super().check(meas, command, **kw)

    def report_driver_fault(self, detail, t_s):
        self.events.append(("report", detail, t_s))
        super().report_driver_fault(detail, t_s)

    def hold(self):
        self.events.append(("hold",))
        super().hold()

    def enable(self):
        self.events.append(("enable",))
        super().enable()


def _jumping_run(rf, ticks=1500):
    from hopper_rt.core.clock import FakeClock
    from hopper_rt.core.sim import SimOptions
    from hopper_rt.drivers.sim import SimDriver
    from hopper_rt.runtime.pipeline import build_runtime

    drv = SimDriver(rf.robot, SimOptions(actuator_limits="torque"),
                    start_angle_rad=rf.controller.touchdown.start_angle_rad)
    drv.open()
    sup = Recording(rf.safety.stage("ground"))
    try:
        rt = build_runtime(rf, drv, supervisor=sup, clock=FakeClock(0), realtime=False,
                           warmup_ticks=30)
        rt.start()
        rt.run(ticks=ticks)
    finally:
        drv.close()
    return sup


def _replay_recorded(sup: Recording) -> tuple[np.ndarray, Supervisor]:
    outs, py = compare(sup.events, sup.limits, period_s=sup.period_s)
    assert state_of(py) == state_of(sup)  # the recording replays to the runtime's own state
    return outs, py


@pytest.mark.parametrize("robot", sorted(ROBOTS))
def test_a_simulated_jumping_run_is_identical(robot):
    sup = _jumping_run(ROBOTS[robot])
    outs, _ = _replay_recorded(sup)
    assert sup.tick == 1500 and not sup.latched
    assert {ev[0] for ev in sup.events} == {"check", "hold", "enable"}
    assert np.abs(outs).max() > 1.0 and sum(sup.clamp_counts.values()) > 0


FAST_CASES = ("stream_stop", "frozen_encoder", "slow_tick", "write_exception", "estop")
"""The fault matrix's kinds the fast test runs (stale data, a frozen encoder, overruns and the
stall, the failed write, the e-stop; the slow test runs every case on every stage)."""


def _fault_matrix_streams(monkeypatch, rf, stages, kinds=None):
    """The fault matrix's runs (each case on each stage, the shipped trip action), recorded."""
    import hopper_rt.runtime.pipeline as pipeline
    from hopper_rt.bringup.fault_matrix import CASES, run_case

    monkeypatch.setattr(pipeline, "Supervisor", Recording)
    Recording.made.clear()
    rows = []
    for stage in stages:
        for case in CASES:
            if kinds is None or case.kind in kinds:
                rows.append(run_case(rf, case, stage=stage))
    assert len(Recording.made) == len(rows)
    return rows, list(Recording.made)


def _check_matrix(rows, sups, kinds=None):
    codes, actions = set(), set()
    for row, sup in zip(rows, sups, strict=True):
        _replay_recorded(sup)
        assert row["passed"], row
        if sup.faults:
            codes.add(sup.faults[0].code.name)
            actions.add(sup.limits.trip_action)
    from hopper_rt.bringup.fault_matrix import CASES

    assert codes == {c.expect for c in CASES if c.expect and (kinds is None or c.kind in kinds)}
    return actions


def test_the_fault_matrix_streams_are_identical_ground(monkeypatch):
    rows, sups = _fault_matrix_streams(monkeypatch, GHENT, ("ground",), FAST_CASES)
    assert _check_matrix(rows, sups, FAST_CASES) == {"damp"}
    assert len(rows) == 6  # two slow-tick cases: 5 x 3 ms, one stall of 2 s
    assert any(ev[0] == "report" for s in sups for ev in s.events)


@pytest.mark.slow
@pytest.mark.parametrize("robot", sorted(ROBOTS))
def test_the_fault_matrix_streams_are_identical_every_stage(monkeypatch, robot):
    rows, sups = _fault_matrix_streams(monkeypatch, ROBOTS[robot], STAGES)
    assert _check_matrix(rows, sups) == {"zero", "damp"}


# --- the state round trip ------------------------------------------------------------------------
ROUND_TRIPS = ["damp-energy-reversal", "reset-zero", "reset-damp", "trip-frozen-speed-damp",
               "damp-from-zero-pre", "ring-wrap-damp", "trip-overrun-zero",
               "report-driver-fault-damp", "clamps-zero"]


@pytest.mark.parametrize("name", ROUND_TRIPS)
def test_store_then_continue_in_python_equals_continuing_in_cpp(name):
    events, limits = SCENARIOS[name]
    outs_c, cpp, _ = run(events, limits, "cpp")
    n = len(events)
    for splits in ([n // 3], [n // 2], [1, n // 4, n // 2, 3 * n // 4], list(range(1, n, 7))):
        for path in ("cpp", "py"):
            outs, sup, _ = run(events, limits, path, switch_at=set(splits))
            assert np.array_equal(outs.view(np.uint64), outs_c.view(np.uint64)), (splits, path)
            assert first_difference(state_of(cpp), state_of(sup)) is None, (splits, path)


def test_round_trip_through_the_latch_and_the_damping_private_state():
    # split right before, at and after the trip, and in the damping (trusted, pre-trip torque,
    # previous output, previous positions and frozen counts all matter there)
    events, limits = SCENARIOS["damp-energy-reversal"]
    outs_c, cpp, _ = run(events, limits, "cpp")
    for k in (29, 30, 31, 32, 100, 229, 230, 231, 530):
        for path in ("py", "cpp"):
            outs, sup, _ = run(events, limits, path, switch_at={k})
            assert np.array_equal(outs.view(np.uint64), outs_c.view(np.uint64)), (k, path)
            assert first_difference(state_of(cpp), state_of(sup)) is None, (k, path)
    assert np.any(outs_c[31:530] != 0.0)  # the split points are inside a real damping


def test_store_twice_appends_records_once_and_load_forgets_unstored_ones():
    events, limits = SCENARIOS["trip-driver-damp"]
    _, ref, _ = run(events, limits, "py")
    sup = Supervisor(limits)
    core = SupervisorCore(sup)
    for ev in events:
        apply(ev, sup, core)
        core.store(sup)
    core.store(sup)
    assert first_difference(state_of(ref), state_of(sup)) is None
    core.report_driver_fault("write failed: EIO", 1.0)
    core.load(sup)  # the unstored fault is forgotten: the Python object is the truth
    core.store(sup)
    assert first_difference(state_of(ref), state_of(sup)) is None
    assert core.latched and core.first_code == int(TripCode.DRIVER) == int(sup.faults[0].code)


def test_load_takes_new_limits():
    sup = Supervisor(LIM)
    core = SupervisorCore(sup)
    cmd = np.array([90.0, 0.0])
    assert core.check(meas(), cmd)[0] == sup.check(meas(), cmd)[0] == 50.0  # the rate limit
    sup.limits = LIM.tightened(torque_limit_nm=60.0)
    core.load(sup)
    assert core.check(meas(seq=1), cmd)[0] == sup.check(meas(seq=1), cmd)[0] == 60.0


# --- the harness notices a difference, and each check block matters ----------------------------
def test_a_deliberate_difference_on_the_cpp_side_is_caught():
    events, limits = SCENARIOS["damp-energy-reversal"]

    def nudge(i, ev):  # one velocity, one ulp, on the C++ side only
        if i == 40 and ev[0] == "check":
            m = Measurement().copy_from(ev[1])
            m.dq[0] = np.nextafter(m.dq[0], np.inf)
            return (ev[0], m, ev[2], ev[3])
        return ev

    outs_py, _, _ = run(events, limits, "py")
    outs_c, _, _ = run(events, limits, "cpp", perturb=nudge)
    assert not np.array_equal(outs_py.view(np.uint64), outs_c.view(np.uint64))
    # a difference in the records alone (the same outputs) is caught too
    events, limits = SCENARIOS["trip-driver-zero"]

    def retext(i, ev):  # the last driver fault's text, one character longer, C++ side only
        if i == len(events) - 1:
            m = Measurement().copy_from(ev[1])
            m.fault += "!"
            return (ev[0], m, ev[2], ev[3])
        return ev

    outs_py, py, _ = run(events, limits, "py")
    outs_c, cpp, _ = run(events, limits, "cpp", perturb=retext)
    assert np.array_equal(outs_py, outs_c)
    assert first_difference(state_of(py), state_of(cpp)).startswith("faults[2]:")


def _battery(every=1):
    for name in sorted(SCENARIOS):
        yield SCENARIOS[name]
    for _, lim_name, fault, seed in RANDOM[::every]:
        yield random_case(lim_name, fault, seed), SHIPPED[lim_name]


def test_every_check_block_is_exercised_by_the_equality_battery():
    from test_supervisor_mutations import CHECKS, mutant

    unchanged = mutant("no such check")  # the same source, exec'd as its own module
    assert not any(differs(events, limits, unchanged) for events, limits in _battery(every=8))
    missed = []
    for name in CHECKS:
        cls = mutant(name)
        if not any(differs(events, limits, cls) for events, limits in _battery()):
            missed.append(name)
    assert len(CHECKS) >= 20 and not missed, f"no stream notices the removal of {missed}"


def test_the_fault_words_have_one_definition():
    # the detail of each kind, as the Python path words it at the trip and the C++ path's
    # store words it from the recorded numbers
    assert fault_detail(Detail.FROZEN, 0.5, 20.0) == "reported speed 0.500 rad/s, torque 20.0 N m"
    assert fault_detail(Detail.OVERRUNS, 5.0, 1.0) == "5 consecutive ticks over 1 ms"
    assert fault_detail(Detail.NON_FINITE_TAU, -math.inf) == "tau is -inf"
    assert fault_detail(Detail.TEXT, text="drive 2") == "drive 2"
    words = {}
    for events, limits in SCENARIOS.values():
        _, sup, _ = run(events, limits, "cpp")
        for f in sup.faults:
            words.setdefault(f.code.name, set()).add(f.detail)
    assert "the loop stalled 2000.0 ms (stall limit 20 ms): the last command was held that " \
           "long" in words["OVERRUN"]
    assert {"missed frames", "the same frame again: stream stalled",
            "sequence went backwards"} <= words["STALE_DATA"]
    assert {"q is nan", "dq is inf", "tau is -inf", "command is nan"} <= words["NON_FINITE"]
