"""The model against measurements.

Residuals by equation and phase, forward re-simulation, and the thesis's power-balance estimate
of the rail friction.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from hopper_rt.calib.residual import EQUATIONS, build_equations
from hopper_rt.core.model import HopperModel
from hopper_rt.core.sim import SimOptions, Simulator
from hopper_rt.logs.store import read_log

__all__ = ["compare", "resimulate", "rail_friction", "RAIL_SPEED_MIN_M_S"]


def compare(segments: list[Any], model: HopperModel) -> tuple[dict[str, Any], Any]:
    """Residual RMS and NRMSE per equation and per phase."""
    eq = build_equations(segments, model)
    rms = eq.rms()
    nrmse = {}
    for nm in EQUATIONS:
        m = eq.name == nm
        if m.any():
            ref = float(np.sqrt(np.mean(eq.scale[m] ** 2)))
            nrmse[nm] = rms[nm] / ref if ref > 0 else math.nan
    by_phase: dict[str, dict[str, float]] = {}
    for ph in np.unique(eq.phase):
        by_phase[str(ph)] = {nm: float(np.sqrt(np.mean(eq.r[(eq.phase == ph) & (eq.name == nm)]
                                                       ** 2)))
                             for nm in EQUATIONS if np.any((eq.phase == ph) & (eq.name == nm))}
    floor = eq.floor()
    out = {"residual_rms": {k: round(v, 5) for k, v in rms.items()},
           "noise_floor": {k: round(v, 5) for k, v in floor.items()},
           "residual_vs_floor": {k: round(rms[k] / v, 4) if v > 0 else None
                                 for k, v in floor.items()},
           "nrmse": {k: round(v, 5) for k, v in nrmse.items()},
           "by_phase": {p: {k: round(v, 5) for k, v in d.items()} for p, d in by_phase.items()},
           "equations": int(len(eq.r))}
    return out, eq


def resimulate(log_path: str, robot: Any, window_s: float = 0.5) -> dict[str, Any] | None:
    """Forward re-simulation with the logged torques, for hanging logs.

    Windows restarted from the measured state (multiple shooting): joint-angle RMS error and the
    traces.
    """
    log = read_log(log_path)
    if not log.hanging:
        return None
    sim = Simulator(robot, SimOptions(actuator_limits="torque", clamped=True))
    n = len(log)
    dt = float(np.median(np.diff(log.t)))
    w = max(2, int(window_s / dt))
    sim_q = np.full((n, 2), np.nan)
    for s0 in range(0, n - 1, w):
        q0 = np.array([log.q[s0, 0], log.q[s0, 1], log.q[s0, 2]])
        v0 = np.array([0.0, log.dq[s0, 1], log.dq[s0, 2]])
        sim.reset(q0, v0, t_s=log.t[s0])
        for i in range(s0, min(s0 + w, n)):
            sim_q[i] = sim.q[1:]
            sim.step(log.tau[i])
    err = sim_q - log.q[:, 1:]
    ok = np.all(np.isfinite(err), axis=1)
    return {"window_s": window_s, "rms_rad": {"hip": float(np.sqrt(np.mean(err[ok, 0] ** 2))),
                                              "knee": float(np.sqrt(np.mean(err[ok, 1] ** 2)))},
            "_t": log.t, "_sim": sim_q, "_meas": log.q[:, 1:]}


RAIL_SPEED_MIN_M_S = 0.05
"""Below this hip speed [m/s] the power balance's division by v^2 amplifies the noise."""


def rail_friction(segment: Any, model: HopperModel, c_act: dict[str, float] | None = None,
                  i_act: dict[str, float] | None = None, smooth_s: float = 0.2,
                  blocks: int = 10) -> dict[str, Any]:
    """Thesis 6.1.4 power balance, exactly, with a verdict on whether it means anything.

    ``b_i = -(P_act - P_jf - P_ji - P_grav) / v_hip^2`` (``b_i = 0`` where ``v_hip = 0``),
    smoothed over ``smooth_s``, averaged. The balance divides by the hip speed squared: where the
    hip turns round, noise in the other terms is amplified without bound. It is
    ``well_conditioned`` when the hip moves at least :data:`RAIL_SPEED_MIN_M_S` (RMS) and the
    means of ``blocks`` contiguous parts of the log agree: their standard error is at most
    0.5 N s/m or a quarter of the median.

    Args:
        segment: a stance segment (:func:`hopper_rt.calib.data.prepare`).
        model: the model the segment was prepared for.
        c_act: joint viscous friction per joint [N m s/rad]; default the robot file's (its
            effects' viscous damping; the thesis: 5).
        i_act: actuator inertia per joint [kg m^2]; default the robot file's (its effects'
            reflected inertia, the armature; the thesis: 0.43).
        smooth_s: moving-average window of the per-sample estimate [s].
        blocks: contiguous parts of the log for the standard error.

    Returns:
        ``thesis_power_balance`` (mean) and ``_median`` [N s/m], ``standard_error`` [N s/m],
        ``rail_speed_rms`` [m/s], ``slow_fraction`` (of the samples below the speed),
        ``well_conditioned``, the ``joint_viscous`` and ``armature`` used, and ``_b`` (the
        smoothed per-sample estimate).

    """
    effects = model.robot.effects
    c = c_act or dict(zip(("hip", "knee"), effects.viscous_damping()[1:], strict=True))
    inertia = i_act or dict(zip(("hip", "knee"), effects.reflected_inertia()[1:], strict=True))
    s = segment.samples
    m_tot = model.total_mass_kg
    g = model.gravity
    v_hip = s.v[:, 0]
    p_act = s.tau[:, 0] * s.v[:, 1] + s.tau[:, 1] * s.v[:, 2]
    p_jf = c["hip"] * s.v[:, 1] ** 2 + c["knee"] * s.v[:, 2] ** 2
    p_ji = inertia["hip"] * s.a[:, 1] * s.v[:, 1] + inertia["knee"] * s.a[:, 2] * s.v[:, 2]
    e_grav = m_tot * g * s.q[:, 0]
    p_grav = np.gradient(e_grav, s.t)
    with np.errstate(divide="ignore", invalid="ignore"):
        b = np.where(np.abs(v_hip) > 1e-9, -(p_act - p_jf - p_ji - p_grav) / v_hip ** 2, 0.0)
    dt = float(np.median(np.diff(s.t)))
    k = max(1, int(smooth_s / dt))
    b_smooth = np.convolve(b, np.ones(k) / k, mode="same")
    use = segment.use & np.isfinite(b_smooth)
    mean = float(np.mean(b_smooth[use])) if use.any() else math.nan
    median = float(np.median(b_smooth[use])) if use.any() else math.nan
    parts = [x for x in np.array_split(b_smooth[use], blocks) if len(x)]
    se = (float(np.std([np.mean(x) for x in parts], ddof=1) / math.sqrt(len(parts)))
          if len(parts) > 1 else math.inf)
    speed_rms = float(np.sqrt(np.mean(v_hip[use] ** 2))) if use.any() else 0.0
    slow = float(np.mean(np.abs(v_hip[use]) < RAIL_SPEED_MIN_M_S)) if use.any() else 1.0
    ok = bool(speed_rms >= RAIL_SPEED_MIN_M_S and math.isfinite(median)
              and se <= max(0.5, 0.25 * abs(median)))
    return {"thesis_power_balance": mean, "thesis_power_balance_median": median,
            "standard_error": se, "rail_speed_rms": speed_rms, "slow_fraction": slow,
            "well_conditioned": ok, "joint_viscous": c, "armature": inertia, "_b": b_smooth}
