"""Did the supervisor react to a trip as its trip action promises? Judged from the commands
that were sent (a log's ``tau_out`` columns), by the fault matrix and the bring-up stages.

- ``zero``: 0 N m on both joints from the trip's tick on.
- ``damp``: the torque falls: never above the joint's torque on the tick before the trip, never
  stepping away from zero by more than the rate limit, 0 N m once ``damp_s`` has passed; and
  0 N m from the trip on for every joint whose velocity the fault made untrusted.
"""

from __future__ import annotations

import math

import numpy as np

from hopper_rt.safety.config import StageLimits

__all__ = ["reaction_problem", "reaction_criterion"]

EPS_NM = 1e-9


def reaction_criterion(limits: StageLimits) -> str:
    """The promise of ``limits.trip_action``, in words."""
    if limits.trip_action == "zero":
        return "0 N m from the trip's tick"
    return (f"torque falls from the trip (never above its pre-trip value, steps within "
            f"{limits.rate_limit_nm_s * 1e-3:g} N m/tick), 0 N m after {limits.damp_s:g} s; "
            "0 N m at once on untrusted joints")


def reaction_problem(out: np.ndarray, trip_tick: int, limits: StageLimits, period_s: float,
                     untrusted: tuple[bool, bool] = (False, False)) -> str:
    """What is wrong with the torques ``out`` (N, 2) after the trip at ``trip_tick`` ("" if
    nothing).

    Args:
        out: the hip/knee torques sent, one row per tick.
        trip_tick: the tick the supervisor latched.
        limits: the stage's limits (its trip action, rate limit and damping time).
        period_s: the control period.
        untrusted: per joint, the fault made its velocity untrusted (damp: 0 N m at once).
    """
    after = out[trip_tick:]
    if not len(after):
        return "no tick after the trip"
    if limits.trip_action == "zero":
        bad = np.flatnonzero(np.any(after != 0.0, axis=1))
        return "" if not bad.size else (f"{np.max(np.abs(after[bad[0]])):.4g} N m sent "
                                        f"{bad[0]} ticks after the trip (zero action)")
    pre = np.abs(out[trip_tick - 1]) if trip_tick > 0 else np.zeros(2)
    step = limits.rate_limit_nm_s * period_s
    for j in (0, 1):
        u = after[:, j]
        if untrusted[j] and np.any(u != 0.0):
            k = int(np.flatnonzero(u != 0.0)[0])
            return f"joint {j}: {u[k]:.4g} N m {k} ticks after the trip from an untrusted signal"
        above = np.flatnonzero(np.abs(u) > pre[j] + EPS_NM)
        if above.size:
            k = int(above[0])
            return (f"joint {j}: {u[k]:.4g} N m {k} ticks after the trip, above its pre-trip "
                    f"{pre[j]:.4g} N m")
        prev = np.concatenate(([out[trip_tick - 1, j] if trip_tick > 0 else 0.0], u[:-1]))
        towards_zero = (u * prev >= 0.0) & (np.abs(u) <= np.abs(prev))
        jump = np.flatnonzero(~towards_zero & (np.abs(u - prev) > step + EPS_NM))
        if jump.size:
            k = int(jump[0])
            return (f"joint {j}: stepped {u[k] - prev[k]:+.4g} N m away from zero {k} ticks "
                    f"after the trip (rate limit {step:g} N m/tick)")
        n = int(math.ceil(limits.damp_s / period_s - 1e-9))
        late = np.flatnonzero(u[n:] != 0.0)
        if late.size:
            return (f"joint {j}: {u[n + late[0]]:.4g} N m {n + int(late[0])} ticks after the "
                    f"trip, after the damping time {limits.damp_s:g} s")
    return ""
