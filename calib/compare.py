"""The model against measurements: residuals by equation and phase, forward re-simulation, and
the thesis's power-balance estimate of the rail friction.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from hopper_rt.calib.residual import EQUATIONS, build_equations

from hopper_rt.core.model import HopperModel
from hopper_rt.core.sim import SimOptions, Simulator
from hopper_rt.logs.store import read_log

__all__ = ["compare", "resimulate", "rail_friction"]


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
    """Forward re-simulation with the logged torques in windows restarted from the measured
    state (multiple shooting), for hanging logs: joint-angle RMS error and the traces.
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


def rail_friction(segment: Any, model: HopperModel, c_act: float = 5.0, i_act: float = 0.43,
                  smooth_s: float = 0.2) -> dict[str, Any]:
    """Thesis 6.1.4 power balance, exactly: b_i = -(P_act - P_jf - P_ji - P_grav) / v_hip^2
    (b_i = 0 where v_hip = 0), smoothed, averaged.
    """
    s = segment.samples
    m_tot = model.total_mass_kg
    g = model.gravity
    v_hip = s.v[:, 0]
    p_act = s.tau[:, 0] * s.v[:, 1] + s.tau[:, 1] * s.v[:, 2]
    p_jf = c_act * (s.v[:, 1] ** 2 + s.v[:, 2] ** 2)
    p_ji = i_act * (s.a[:, 1] * s.v[:, 1] + s.a[:, 2] * s.v[:, 2])
    e_grav = m_tot * g * s.q[:, 0]
    p_grav = np.gradient(e_grav, s.t)
    with np.errstate(divide="ignore", invalid="ignore"):
        b = np.where(np.abs(v_hip) > 1e-9, -(p_act - p_jf - p_ji - p_grav) / v_hip ** 2, 0.0)
    dt = float(np.median(np.diff(s.t)))
    k = max(1, int(smooth_s / dt))
    b_smooth = np.convolve(b, np.ones(k) / k, mode="same")
    use = segment.use
    return {"thesis_power_balance": float(np.mean(b_smooth[use])),
            "thesis_power_balance_median": float(np.median(b_smooth[use])), "_b": b_smooth}
