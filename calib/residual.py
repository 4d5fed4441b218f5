"""Inverse-dynamics residual equations and their effect regressors.

Per sample, the generalized residual is ``rho = M a + h - S^T tau - sum Q_model`` (Pinocchio RNEA
with the model's armature and payload; the model's other effects subtracted): exactly the
generalized force of whatever the model lacks. Which rows are usable depends on the phase:

- **hanging** (base clamped): the hip and knee rows (the rail row carries the clamp force);
- **flight** (rail measured): all three rows (no contact force);
- **stance** (foot pinned): the projection onto the null space of the foot Jacobian, ``n^T rho``
  with ``J n = 0`` and ``|n| = 1``: the contact force drops out. With the foot pinned the null
  space is spanned by the velocity, so ``qdot^T rho`` is the thesis's power balance; the equation
  name is ``stance_power``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from hopper_rt.calib.data import Segment

from hopper_rt.core.effects import Effect, Samples
from hopper_rt.core.errors import CalibrationError
from hopper_rt.core.model import HopperModel

__all__ = ["Equations", "build_equations", "EQUATIONS"]

EQUATIONS = ("hip", "knee", "rail", "stance_power")

CLUTCH_MARGIN = 0.55
"""Samples with a joint torque above this fraction of the clutch threshold are skipped: the
clutch budget depends on the rotor acceleration and the slip is not observed."""


@dataclass
class Equations:
    """Stacked scalar equations of one or more segments.

    Attributes:
        r: residual (m,).
        name: equation name per row (:data:`EQUATIONS`).
        phase: phase label per row.
        block: held-out block id per row (contiguous in time within a segment).
        sample: index into the concatenated samples per row.
        proj: (m, 3) row-projection of each equation (applied to generalized forces).
        samples: the concatenated samples (for effect forces and regressors).
        scale: per-row magnitude of the measured side (for NRMSE).
        t: time per row.
        segment: segment index per row.
    """

    r: np.ndarray
    name: np.ndarray
    phase: np.ndarray
    block: np.ndarray
    sample: np.ndarray
    proj: np.ndarray
    samples: Samples
    scale: np.ndarray
    t: np.ndarray
    segment: np.ndarray
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(0))
    segment_samples: list[Samples] = field(default_factory=list)
    segment_offsets: list[int] = field(default_factory=list)

    def _subset(self) -> tuple[np.ndarray, np.ndarray, Samples]:
        uniq, inverse = np.unique(self.sample, return_inverse=True)
        return uniq, inverse, self.samples.subset(uniq)

    def effect_force(self, effect: Effect, model: HopperModel) -> np.ndarray:
        """The effect's generalized force projected onto the equations (m,)."""
        if effect.needs_history:  # each segment's whole time history
            gen = np.concatenate([effect.force(s, model) for s in self.segment_samples])
            return np.einsum("mi,mi->m", self.proj, gen[self.sample])
        uniq, inverse, sub = self._subset()
        gen = effect.force(sub, model)
        return np.einsum("mi,mi->m", self.proj, gen[inverse])

    def effect_regressor(self, effect: Effect, model: HopperModel,
                         fit: bool = False) -> np.ndarray:
        """The effect's regressor projected onto the equations (m, p); ``fit`` uses the
        linear fit parameterisation where the effect has one (joint_spring)."""
        if effect.needs_history:
            y = np.concatenate([effect.regressor(s, model) for s in self.segment_samples])
            return np.einsum("mi,mip->mp", self.proj, y[self.sample])
        uniq, inverse, sub = self._subset()
        y = type(effect).fit_regressor(sub) if fit and hasattr(effect, "fit_regressor") else \
            effect.regressor(sub, model)
        return np.einsum("mi,mip->mp", self.proj, y[inverse])

    def effect_offset(self, effect: Effect, model: HopperModel) -> np.ndarray:
        """The parameter-free part of an affine effect, projected (m,)."""
        uniq, inverse, sub = self._subset()
        return np.einsum("mi,mi->m", self.proj, effect.offset(sub, model)[inverse])

    def rms(self, r: np.ndarray | None = None) -> dict[str, float]:
        """RMS of the residual per equation name."""
        r = self.r if r is None else r
        return {nm: float(np.sqrt(np.mean(r[self.name == nm] ** 2)))
                for nm in EQUATIONS if np.any(self.name == nm)}


def _null_vector(J: np.ndarray) -> np.ndarray:
    # J is 2x3: the null vector is the cross product of its rows
    n = np.cross(J[0], J[1])
    return n / np.linalg.norm(n)


def build_equations(segments: list[Segment], model: HopperModel, effects: list[Effect] | None
                    = None, *, stride: int = 5, blocks_per_segment: int = 20) -> Equations:
    """Residual equations of ``segments`` against ``model`` (with its robot file's effects).

    Args:
        segments: prepared logs.
        model: the analysed model (armature and payload inside).
        effects: the model's non-inertial effects (default: from the robot file).
        stride: use every ``stride``-th sample (the data are oversampled and autocorrelated).
        blocks_per_segment: contiguous blocks for held-out evaluation.
    """
    if effects is None:
        effects = list(model.robot.effects)
    others = [e for e in effects if e.kind != "inertial"]
    act = model.robot.actuator
    clutch = ((act.clutch_slip_torque_nm, act.inertia_kg_m2) if act.kind == "series_clutched"
              else None)
    rows_r, rows_name, rows_phase, rows_block, rows_sample, rows_proj = [], [], [], [], [], []
    rows_scale, rows_t, rows_seg, rows_vel = [], [], [], []
    qs, vs, as_, taus, ts = [], [], [], [], []
    offset = 0
    block_base = 0
    for si, seg in enumerate(segments):
        s = seg.samples
        n = len(s)
        idx = np.flatnonzero(seg.use)
        idx = idx[::stride]
        q_model = np.zeros((n, 3))
        for e in others:
            q_model += e.force(s, model)  # whole segment: delay needs the time history
        t0, t1 = s.t[0], s.t[-1]
        for i in idx:
            ph = seg.phase[i]
            if ph == "flight" and not np.isfinite(s.q[i, 0]):
                continue
            if ph == "flight" and not seg.has_rail:
                continue
            th, tk = s.tau[i, 0], s.tau[i, 1]
            if clutch is not None and max(abs(th), abs(tk)) > CLUTCH_MARGIN * clutch[0]:
                continue  # near the clutch threshold: whether it slips is not known exactly
            idv = model.inverse_dynamics(s.q[i], s.v[i], s.a[i])
            rho = idv.copy()
            if clutch is not None:
                # the clutch carries tau - I_act qdd up to the slip threshold: known actuator
                # physics, part of every model (thesis 5)
                t_slip, i_act = clutch
                rh, rk = i_act * s.a[i, 1], i_act * s.a[i, 2]
                th = min(max(th, -t_slip + rh), t_slip + rh)
                tk = min(max(tk, -t_slip + rk), t_slip + rk)
            rho[1] -= th
            rho[2] -= tk
            rho -= q_model[i]
            blk = block_base + min(int((s.t[i] - t0) / (t1 - t0 + 1e-12) * blocks_per_segment),
                                   blocks_per_segment - 1)
            gi = offset + i

            def add(r: float, name: str, proj: np.ndarray, scale: float, vel: float) -> None:
                rows_r.append(r)
                rows_name.append(name)
                rows_proj.append(proj)
                rows_scale.append(scale)
                rows_vel.append(vel)
                rows_phase.append(ph)
                rows_block.append(blk)
                rows_sample.append(gi)
                rows_t.append(s.t[i])
                rows_seg.append(si)

            if ph in ("hanging", "flight"):
                # hanging: the rail row carries the clamp force; flight: no contact force
                rows = ((1, "hip"), (2, "knee")) if ph == "hanging" else \
                    ((0, "rail"), (1, "hip"), (2, "knee"))
                for row, nm in rows:
                    p = np.zeros(3)
                    p[row] = 1.0
                    scale = abs(idv[row]) if row == 0 else abs(s.tau[i, row - 1])
                    add(rho[row], nm, p, scale, s.v[i, row])
            else:  # stance phases: the contact force drops out along the null vector
                J = model.jacobian_foot_world(s.q[i])
                nvec = _null_vector(J)
                if nvec @ s.v[i] < 0:
                    nvec = -nvec
                tau3 = np.array([0.0, s.tau[i, 0], s.tau[i, 1]])
                add(float(nvec @ rho), "stance_power", nvec, abs(float(nvec @ tau3)),
                    float(np.linalg.norm(s.v[i])))
        qs.append(s.q)
        vs.append(s.v)
        as_.append(s.a)
        taus.append(s.tau)
        ts.append(s.t)
        offset += n
        block_base += blocks_per_segment
    if not rows_r:
        raise CalibrationError(
            f"{', '.join(sg.name for sg in segments)}: no usable equation: a log needs a "
            "constant q_rail (hanging, base clamped; hopper log import-scope --hanging M writes "
            "one), foot contact (stance), or a measured q_rail (flight)")
    allsamples = Samples(np.concatenate(qs), np.concatenate(vs), np.concatenate(as_),
                         np.concatenate(taus), np.concatenate(ts))
    offsets = list(np.cumsum([0] + [len(sg.samples) for sg in segments])[:-1])
    return Equations(r=np.array(rows_r), name=np.array(rows_name), phase=np.array(rows_phase),
                     block=np.array(rows_block), sample=np.array(rows_sample),
                     proj=np.array(rows_proj).reshape(-1, 3), samples=allsamples,
                     scale=np.array(rows_scale), t=np.array(rows_t), segment=np.array(rows_seg),
                     velocity=np.array(rows_vel),
                     segment_samples=[sg.samples for sg in segments],
                     segment_offsets=[int(o) for o in offsets])
