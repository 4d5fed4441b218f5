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

Constraint-type Coulomb friction in the model (``variant = "constraint"``) enters as
``-F sign(v)`` on a sliding coordinate; on a coordinate at rest its force is anything up to
``F``, so the row's residual is shrunk towards zero by that bound (the force that holds it).

A real foot is round and rolls: with a radius ``r`` the foot's centre moves by ``-r`` times the
lower leg's absolute rotation (:func:`contact_jacobian`; the robot file's
``contact.foot_radius_m``). A null vector of the wrong radius lets ``dr lambda_x (n_hip +
n_knee)`` of the horizontal ground force into a stance row (the rail carries horizontal forces,
so ``lambda_x`` is tens of N). Each stance row keeps that term per unit radius (``rolling``,
with ``lambda`` solved from the row's residual, ``J^T lambda = rho``) for the diagnosis to fit
the radius as a parameter of the contact.

Every row also carries its **noise floor**: the variance that the log's sensor noise (estimated
from the log itself, :class:`calib.data.SensorNoiseEstimate`) leaves in that row after the
analysis filters, ``g_tau^2 sum_j p_j^2 s_tau,j^2 + g_app^2 sum_j p_j^2 s_app,j^2 +
g_a^2 sum_j (p^T M T_j)^2 s_q,j^2 + g_v^2 sum_j (p^T D T_j)^2 s_q,j^2`` (p the row's
projection, M the mass matrix, D the model's viscous friction, T how the joint angles enter
the coordinates, with the reconstructed rail height). ``s_app`` is the high-frequency torque
the controller really applies in response to the sensor noise (the command's own noise: 1.5
N m in the squat's stiff stance impedance, 0.25 N m hanging): the plant's response to it goes
through the acceleration filter and the logged torque through the smoother, which pass it
differently (gain ``g_app``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hopper_rt.calib.data import Segment
from hopper_rt.core.effects import Effect, JointCoulomb, RailCoulomb, Samples, make_effect
from hopper_rt.core.errors import CalibrationError
from hopper_rt.core.model import HopperModel

__all__ = ["Equations", "build_equations", "EQUATIONS", "soft_threshold", "FILTERED_EFFECTS",
           "contact_jacobian", "RowDynamics"]

FILTERED_EFFECTS = ("joint_coulomb", "rail_coulomb")
"""Effects whose force jumps within the filter window (Coulomb friction flips at a reversal):
the analysed equation sees such a force through the same smoother as the torques, so their
regressors (and stick bounds) are smoothed alike, over each log's whole time history."""

EQUATIONS = ("hip", "knee", "rail", "stance_power")

CLUTCH_MARGIN = 0.55
"""Samples with a joint torque above this fraction of the clutch threshold are skipped: the
clutch budget depends on the rotor acceleration and the slip is not observed."""

_FD_STEP_RAD = 1e-7


def soft_threshold(r: np.ndarray, bound: np.ndarray) -> np.ndarray:
    """Shrink ``r`` towards zero by ``bound`` (>= 0).

    What is left after a force of at most ``bound`` (a friction holding a coordinate at rest)
    has balanced as much as it can.
    """
    return np.sign(r) * np.maximum(np.abs(r) - bound, 0.0)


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
        velocity: the row's velocity (joint speed, or the generalized speed in stance).
        floor_var: per-row noise variance (module docstring) [N^2 m^2].
        rho: (m, 3) the generalized residual of the row's sample, before projection.
        dproj: (m, 3, 3) d proj / d q (stance rows: the null vector moves with the angles).
        mass_rail: (m, 3) the rail column of the mass matrix at the row's sample.
        rolling: (m,) stance rows: what a foot rolling on a unit radius adds to the row (see
            :func:`build_equations`); 0 elsewhere [N m per m].
        segments: the prepared segments.
        dynamics: the model's dynamics at the rows' samples (:class:`RowDynamics`).
        segment_samples: each segment's samples (whole time history).
        segment_offsets: first concatenated sample of each segment.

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
    floor_var: np.ndarray = field(default_factory=lambda: np.zeros(0))
    rho: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    dproj: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3)))
    mass_rail: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    rolling: np.ndarray = field(default_factory=lambda: np.zeros(0))
    segments: list[Segment] = field(default_factory=list)
    dynamics: Any = None
    segment_samples: list[Samples] = field(default_factory=list)
    segment_offsets: list[int] = field(default_factory=list)

    def _dyn(self, model: HopperModel) -> Any:
        return self.dynamics if self.dynamics is not None and self.dynamics.model is model \
            else model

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
        """Return the effect's regressor projected onto the equations (m, p).

        ``fit`` uses the linear fit parameterisation where the effect has one (joint_spring).
        Sensing effects also get what the analysis itself does with a shifted angle: the rail
        height reconstructed from it moves (and so its acceleration), and in stance the null
        vector turns, letting a part of the contact force into the row (:meth:`sensing_terms`).
        """
        if effect.name in FILTERED_EFFECTS:
            out = self._per_segment(lambda seg: seg.smoothed(effect.regressor(seg.samples)))
        elif effect.needs_history:
            out = np.zeros((len(self.r), len(effect.params)))
            for si, s in enumerate(self.segment_samples):
                rows = self.segment == si
                local = self.sample[rows] - self.segment_offsets[si]
                uniq, inverse = np.unique(local, return_inverse=True)
                y = effect.regressor_at(s, self._dyn(model), uniq)
                out[rows] = np.einsum("mi,mip->mp", self.proj[rows], y[inverse])
        else:
            uniq, inverse, sub = self._subset()
            y = type(effect).fit_regressor(sub) if fit and hasattr(effect, "fit_regressor") \
                else effect.regressor(sub, self._dyn(model))
            out = np.einsum("mi,mip->mp", self.proj, y[inverse])
        if effect.kind == "sensing":
            out = out + self.sensing_terms(effect)
        return out

    def sensing_terms(self, effect: Effect) -> np.ndarray:
        """Return the analysis' own response to a measured-angle shift (m, p), per unit.

        With ``dq`` the shift of the measured angles per unit parameter (from the effect's
        ``measured``): the reconstructed rail height moves by ``T dq`` and its filtered
        acceleration by ``d2/dt2 (T dq)``, which the rail column of M turns into a force; the
        null vector moves by ``dproj dq``, which lets ``dproj dq . rho`` of the residual
        (mostly the contact force) into a stance row.
        """
        p = len(effect.params)
        out = np.zeros((len(self.r), p))
        names = [q.name for q in effect.params]
        for si, seg in enumerate(self.segments):
            rows = self.segment == si
            if not rows.any():
                continue
            s = seg.samples
            local = self.sample[rows] - self.segment_offsets[si]
            for k in range(p):
                unit = type(effect)({nm: (1.0 if i == k else 0.0) for i, nm in enumerate(names)},
                                    **effect.opts)
                # measured() shifts one (3,) state; on (3, N) columns it shifts all of them
                dq = unit.measured(s.q.T, s.tau.T).T - s.q
                leak = np.einsum("mij,mj,mi->m", self.dproj[rows], dq[local], self.rho[rows])
                out[rows, k] += leak
                if seg.rail_from_joints is not None:
                    d_rail = np.einsum("nj,nj->n", seg.rail_from_joints, dq[:, 1:])
                    a_rail = seg.acceleration_of(d_rail)
                    out[rows, k] += np.einsum("mi,mi->m", self.proj[rows],
                                              self.mass_rail[rows]) * a_rail[local]
        return out

    def effect_offset(self, effect: Effect, model: HopperModel) -> np.ndarray:
        """The parameter-free part of an affine effect, projected (m,)."""
        uniq, inverse, sub = self._subset()
        return np.einsum("mi,mi->m", self.proj, effect.offset(sub, model)[inverse])

    def _per_segment(self, gen: Any) -> np.ndarray:
        """Project a generalized regressor computed over each segment's whole history.

        ``gen(segment) -> (N, 3, p)``; returns the rows (m, p).
        """
        out: np.ndarray | None = None
        for si, seg in enumerate(self.segments):
            rows = self.segment == si
            if not rows.any():
                continue
            y = gen(seg)[self.sample[rows] - self.segment_offsets[si]]
            if out is None:
                out = np.zeros((len(self.r), y.shape[2]))
            out[rows] = np.einsum("mi,mip->mp", self.proj[rows], y)
        return out if out is not None else np.zeros((len(self.r), 0))

    def sliding_regressor(self, effect: Effect) -> np.ndarray:
        """Return the projected regressor of a constraint-type friction while sliding (m, p).

        Smoothed like the torques (:data:`FILTERED_EFFECTS`).
        """
        friction = _coulomb(effect)
        return self._per_segment(lambda seg: seg.smoothed(friction.sliding_regressor(seg.samples)))

    def stick_weights(self, effect: Effect) -> np.ndarray:
        """Return how much of a unit friction force a row's coordinates at rest hold (m, p).

        ``|proj|`` times the smoothed share of the filter window the coordinate spends at rest
        (0 while it slides throughout).
        """
        friction = _coulomb(effect)

        def gen(seg: Segment) -> np.ndarray:
            mask = friction.stick_mask(seg.samples).astype(float)
            share = np.clip(seg.smoothed(mask), 0.0, 1.0)
            y = np.zeros(mask.shape + (len(friction.params),))
            for k, row in enumerate(friction.coordinates):
                y[:, row, k] = share[:, row]
            return y

        w = self._per_segment(lambda seg: gen(seg))
        return np.abs(w)

    def rms(self, r: np.ndarray | None = None) -> dict[str, float]:
        """RMS of the residual per equation name."""
        r = self.r if r is None else r
        return {nm: float(np.sqrt(np.mean(r[self.name == nm] ** 2)))
                for nm in EQUATIONS if np.any(self.name == nm)}

    def floor(self) -> dict[str, float]:
        """Return the noise floor per equation name: RMS of the rows' noise (module docs)."""
        return {nm: float(np.sqrt(np.mean(self.floor_var[self.name == nm])))
                for nm in EQUATIONS if np.any(self.name == nm)}


class RowDynamics:
    """The model's dynamics at the rows' samples, computed once by :func:`build_equations`.

    It answers the effect library's questions (the ``DynamicsModel`` protocol of
    :mod:`hopper_rt.core.effects`) from what the residual already computed, and asks the model
    for any other state.
    """

    def __init__(self, model: HopperModel) -> None:
        self.model = model
        self.gravity = model.gravity
        self._dq: dict[bytes, np.ndarray] = {}
        self._mass: dict[bytes, np.ndarray] = {}

    def remember(self, q: np.ndarray, v: np.ndarray, a: np.ndarray, mass: np.ndarray,
                 dtau_dq: np.ndarray) -> None:
        """Keep M(q) and d(RNEA)/dq at (q, v, a)."""
        self._mass[q.tobytes()] = mass
        self._dq[q.tobytes() + v.tobytes() + a.tobytes()] = dtau_dq

    def inverse_dynamics_dq(self, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        """Return d(M a + h)/dq (3x3)."""
        hit = self._dq.get(q.tobytes() + v.tobytes() + a.tobytes())
        return hit if hit is not None else self.model.inverse_dynamics_dq(q, v, a)

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """Return M(q) (3x3)."""
        hit = self._mass.get(q.tobytes())
        return hit if hit is not None else self.model.mass_matrix(q)


def _null_vector(J: np.ndarray) -> np.ndarray:
    """Return the unit vector spanning the null space of a 2x3 Jacobian.

    The cross product of its rows, written out: numpy's cross costs ~20x more on 3-vectors.
    """
    return np.array(_unit_cross(J.tolist()))


def _unit_cross(J: list[list[float]]) -> tuple[float, float, float]:
    (a0, a1, a2), (b0, b1, b2) = J
    n0, n1, n2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
    norm = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
    return n0 / norm, n1 / norm, n2 / norm


def contact_jacobian(model: HopperModel, q: np.ndarray, foot_radius_m: float) -> np.ndarray:
    """Return the stance constraint (2x3): the foot's centre, rolling on ``foot_radius_m``.

    A round foot rolling without slip moves its centre by ``-r`` times the lower leg's absolute
    rotation rate ``(qdot_hip + qdot_knee)`` along x, so the x row gains ``r`` on the hip and
    knee columns; its height does not change.
    """
    J = model.jacobian_foot_world(q)
    if foot_radius_m:
        J[0, 1:] += foot_radius_m
    return J


def _null_vector_dq(model: HopperModel, q: np.ndarray, n: np.ndarray,
                    foot_radius_m: float) -> np.ndarray:
    """Return d n / d q (3x3, a column per coordinate).

    Forward differences in the joint angles; the Jacobian does not depend on q_rail.
    """
    d = np.zeros((3, 3))
    n0, n1, n2 = n.tolist()
    for j in (1, 2):
        qp = q.copy()
        qp[j] += _FD_STEP_RAD
        p0, p1, p2 = _unit_cross(contact_jacobian(model, qp, foot_radius_m).tolist())
        if p0 * n0 + p1 * n1 + p2 * n2 < 0:
            p0, p1, p2 = -p0, -p1, -p2
        d[0, j] = (p0 - n0) / _FD_STEP_RAD
        d[1, j] = (p1 - n1) / _FD_STEP_RAD
        d[2, j] = (p2 - n2) / _FD_STEP_RAD
    return d


def _coulomb(effect: Effect) -> JointCoulomb | RailCoulomb:
    """``effect`` as a Coulomb friction, the only effects with a ``constraint`` variant."""
    if not isinstance(effect, JointCoulomb | RailCoulomb):
        raise CalibrationError(f"effect '{effect.name}' has no constraint variant")
    return effect


def _viscous(effects: list[Effect]) -> np.ndarray:
    d = np.zeros(3)
    for e in effects:
        if e.name == "joint_viscous":
            d[1] += e.values["hip"]
            d[2] += e.values["knee"]
        elif e.name == "rail_viscous":
            d[0] += e.values["b"]
    return d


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
    # inertial effects are in the Pinocchio model, sensing ones were undone on the measured
    # angles (:func:`calib.data.prepare`)
    others = [e for e in effects if e.kind not in ("inertial", "sensing")]
    viscous = _viscous(others)
    foot_radius = model.robot.contact.foot_radius_m
    dynamics = RowDynamics(model)
    act = model.robot.actuator
    clutch = ((act.clutch_slip_torque_nm, act.inertia_kg_m2) if act.kind == "series_clutched"
              else None)
    rows_r: list[float] = []
    rows_name: list[str] = []
    rows_phase: list[str] = []
    rows_block: list[int] = []
    rows_sample: list[int] = []
    rows_t: list[float] = []
    rows_seg: list[int] = []
    rows_proj: list[np.ndarray] = []
    rows_scale: list[float] = []
    rows_vel: list[float] = []
    rows_rho: list[np.ndarray] = []
    rows_dproj: list[np.ndarray] = []
    rows_mass: list[np.ndarray] = []
    rows_bound: list[np.ndarray] = []
    rows_rolling: list[float] = []
    qs, vs, as_, taus, ts = [], [], [], [], []
    offset = 0
    block_base = 0
    zero33 = np.zeros((3, 3))
    for si, seg in enumerate(segments):
        s = seg.samples
        n = len(s)
        idx = np.flatnonzero(seg.use)
        idx = idx[::stride]
        q_model = np.zeros((n, 3))
        bound = np.zeros((n, 3))
        for e in others:  # whole segment: delay needs the time history
            if isinstance(e, JointCoulomb | RailCoulomb) and e.constraint:
                q_model += seg.smoothed(np.einsum("nip,p->ni", e.sliding_regressor(s),
                                                  e.theta))
                bound += np.clip(seg.smoothed(e.stick_bound(s)), 0.0, None)
            elif e.name in FILTERED_EFFECTS:
                q_model += seg.smoothed(e.force(s, model))
            else:
                q_model += e.force(s, model)
        t_s = seg.t_s
        t0, t1 = t_s[0], t_s[-1]
        for i in idx:
            ph = seg.phase[i]
            if ph == "flight" and not np.isfinite(s.q[i, 0]):
                continue
            if ph == "flight" and not seg.has_rail:
                continue
            th, tk = s.tau[i, 0], s.tau[i, 1]
            if clutch is not None and max(abs(th), abs(tk)) > CLUTCH_MARGIN * clutch[0]:
                continue  # near the clutch threshold: whether it slips is not known exactly
            idv, M, dtau_dq = model.inverse_dynamics_terms(s.q[i], s.v[i], s.a[i])
            dynamics.remember(s.q[i], s.v[i], s.a[i], M, dtau_dq)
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
            blk = block_base + min(int((t_s[i] - t0) / (t1 - t0 + 1e-12) * blocks_per_segment),
                                   blocks_per_segment - 1)
            first_row = len(rows_r)

            def add(r: float, name: str, proj: np.ndarray, scale: float, vel: float,
                    dproj: np.ndarray) -> None:
                rows_r.append(r)
                rows_name.append(name)
                rows_proj.append(proj)
                rows_scale.append(scale)
                rows_vel.append(vel)
                rows_dproj.append(dproj)
                rows_rolling.append(0.0)

            if ph in ("hanging", "flight"):
                # hanging: the rail row carries the clamp force; flight: no contact force
                rows = ((1, "hip"), (2, "knee")) if ph == "hanging" else \
                    ((0, "rail"), (1, "hip"), (2, "knee"))
                for row, nm in rows:
                    p = np.zeros(3)
                    p[row] = 1.0
                    scale = abs(idv[row]) if row == 0 else abs(s.tau[i, row - 1])
                    add(rho[row], nm, p, scale, s.v[i, row], zero33)
            else:  # stance phases: the contact force drops out along the null vector
                J = contact_jacobian(model, s.q[i], foot_radius)
                nvec = _null_vector(J)
                if nvec @ s.v[i] < 0:
                    nvec = -nvec
                tau3 = np.array([0.0, s.tau[i, 0], s.tau[i, 1]])
                add(float(nvec @ rho), "stance_power", nvec, abs(float(nvec @ tau3)),
                    float(np.linalg.norm(s.v[i])),
                    _null_vector_dq(model, s.q[i], nvec, foot_radius))
                # the contact force, J^T lam = rho (least squares: J J^T lam = J rho, 2x2)
                (a, b), (c, e) = (J @ J.T).tolist()
                f0, f1 = (J @ rho).tolist()
                lam_x = (e * f0 - b * f1) / (a * e - b * c)
                rows_rolling[-1] = lam_x * float(nvec[1] + nvec[2])
            # the sample's own columns, once for each row it gave
            n_rows = len(rows_r) - first_row
            rows_phase += [ph] * n_rows
            rows_block += [blk] * n_rows
            rows_sample += [offset + int(i)] * n_rows
            rows_t += [t_s[i]] * n_rows
            rows_seg += [si] * n_rows
            rows_rho += [rho] * n_rows
            rows_mass += [M] * n_rows
            rows_bound += [bound[i]] * n_rows
        qs.append(s.q)
        vs.append(s.v)
        as_.append(s.a)
        taus.append(s.tau)
        ts.append(t_s)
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
    proj = np.array(rows_proj).reshape(-1, 3)
    mass = np.array(rows_mass).reshape(-1, 3, 3)
    seg_idx = np.array(rows_seg, dtype=int)
    sample = np.array(rows_sample, dtype=int)
    bound_rows = np.einsum("mi,mi->m", np.abs(proj), np.array(rows_bound).reshape(-1, 3))
    r = soft_threshold(np.array(rows_r), bound_rows)
    return Equations(r=r, name=np.array(rows_name), phase=np.array(rows_phase),
                     block=np.array(rows_block), sample=sample,
                     proj=proj, samples=allsamples,
                     scale=np.array(rows_scale), t=np.array(rows_t), segment=seg_idx,
                     velocity=np.array(rows_vel),
                     floor_var=_floor_variance(segments, proj, mass, seg_idx, sample, offsets,
                                               viscous),
                     rho=np.array(rows_rho).reshape(-1, 3),
                     dproj=np.array(rows_dproj).reshape(-1, 3, 3),
                     mass_rail=mass[:, :, 0], rolling=np.array(rows_rolling),
                     segments=list(segments), dynamics=dynamics,
                     segment_samples=[sg.samples for sg in segments],
                     segment_offsets=[int(o) for o in offsets])


def _floor_variance(segments: list[Segment], proj: np.ndarray, mass: np.ndarray,
                    seg_idx: np.ndarray, sample: np.ndarray, offsets: list[int],
                    viscous: np.ndarray) -> np.ndarray:
    """Per-row noise variance (module docstring)."""
    out = np.zeros(len(proj))
    for si, seg in enumerate(segments):
        rows = seg_idx == si
        noise = seg.noise
        if noise is None or not rows.any():
            continue
        m = int(rows.sum())
        T = np.zeros((m, 3, 2))  # how the joint angles enter the coordinates
        T[:, 1, 0] = T[:, 2, 1] = 1.0
        if seg.rail_from_joints is not None:
            T[:, 0, :] = seg.rail_from_joints[sample[rows] - offsets[si]]
        p = proj[rows]
        pm = np.einsum("mi,mij,mjk->mk", p, mass[rows], T)
        pd = np.einsum("mi,mik->mk", p * viscous, T)
        out[rows] = (noise.gain_tau ** 2 * np.sum((p[:, 1:] * noise.tau_nm) ** 2, axis=1)
                     + noise.gain_applied ** 2 * np.sum((p[:, 1:] * noise.tau_applied_nm) ** 2,
                                                        axis=1)
                     + noise.gain_q_to_a ** 2 * np.sum((pm * noise.q_rad) ** 2, axis=1)
                     + noise.gain_q_to_v ** 2 * np.sum((pd * noise.q_rad) ** 2, axis=1))
    return out


def delay_force(eq: Equations, model: HopperModel, seconds: float) -> np.ndarray:
    """Return the projected force of an actuation delay of ``seconds`` (m,)."""
    return eq.effect_force(make_effect("delay", {"seconds": float(seconds)}), model)
