"""Which physical effect is the model missing? Fit, rank, add greedily, report.

For every candidate effect of the library (those the model lacks, and re-fits of those it has),
the parameters are fitted to the residual of :mod:`calib.residual` on half of the data and judged
on the other half: the data are cut into contiguous blocks and the two halves alternate (2-fold
block cross-validation), because filtered residuals are autocorrelated and per-sample statistics
would invent effects. A candidate is *significant* when it removes at least
``min_improvement`` of the held-out residual on both folds and its parameters are far from zero
compared with their block-jackknife standard error. The best significant candidate (held-out
improvement minus a per-parameter penalty) is added, the residual updated, and the search
repeated. At the end the added effects are re-fitted jointly on all data.

Candidates whose fitted forces are nearly collinear on this data with the winner's are reported
as *indistinguishable*, with the experiment that would separate them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from hopper_rt.calib.residual import Equations

from hopper_rt.core.effects import EFFECTS, Effect, make_effect
from hopper_rt.core.model import HopperModel

__all__ = ["Candidate", "Diagnosis", "diagnose", "SEPARATING_EXPERIMENTS"]

_HANGING_SEPARATES_JOINT_FROM_RAIL = (
    "a hanging test (base clamped): with the foot pinned the joint and rail speeds are "
    "proportional, hanging only the joints move")

SEPARATING_EXPERIMENTS: dict[frozenset[str], str] = {
    frozenset({"joint_coulomb", "rail_coulomb"}): _HANGING_SEPARATES_JOINT_FROM_RAIL,
    frozenset({"joint_viscous", "rail_viscous"}): _HANGING_SEPARATES_JOINT_FROM_RAIL,
    frozenset({"payload", "torque_scale"}):
        "a hanging test (base clamped): a payload on the base does not load the joints, a "
        "torque-constant error shows in every joint torque",
    frozenset({"payload", "rail_viscous"}):
        "a slow squat (low rail speed) next to a fast one: friction scales with speed, mass not",
    frozenset({"payload", "rail_coulomb"}):
        "squats at several accelerations: a mass error scales with (g + a), Coulomb friction "
        "only with the direction of motion",
    frozenset({"torque_scale", "armature"}):
        "a slow, loaded hold (gravity torque, no acceleration): a torque-constant error shows, "
        "inertia does not",
    frozenset({"joint_coulomb", "backlash"}):
        "a hanging test with slow motion under constant load: friction opposes velocity, "
        "backlash follows the torque sign",
    frozenset({"encoder_offset", "joint_spring"}):
        "a hanging test at several poses with the leg at rest: an offset shifts gravity "
        "torque with the pose, a spring adds torque proportional to the angle",
    frozenset({"joint_viscous", "joint_coulomb"}):
        "the same motion at two speeds: viscous friction scales with speed, Coulomb does not",
    frozenset({"delay", "torque_scale"}):
        "a fast chirp: a delay grows with frequency, a scale error does not",
}
"""Pairs the data may not tell apart, and the experiment that separates them."""

_DELAY_GRID_S = np.array([0.5, 1, 1.5, 2, 3, 4, 5, 6, 8, 10, 12, 15, 20, 25, 30]) * 1e-3
_PENALTY_PER_PARAM = 0.002


@dataclass
class Candidate:
    """One fitted candidate."""

    effect: str
    params: dict[str, float]
    """Total parameter values in the corrected model (SI)."""
    improvement: float
    """Fraction of the held-out residual (sum of squares) removed."""
    significant: bool
    folds: tuple[float, float] = (0.0, 0.0)
    t_stat: float = 0.0
    physical: bool = True
    """The fitted totals are inside the parameters' physical ranges (a negative friction or
    gap is not a finding)."""
    n_params: int = 0
    refit: bool = False
    force: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    fitted: Effect | None = field(default=None, repr=False)

    def as_dict(self) -> dict[str, Any]:
        """JSON form."""
        return {"effect": self.effect, "params": {k: round(v, 6) for k, v in self.params.items()},
                "improvement": round(self.improvement, 5), "significant": self.significant,
                "held_out_folds": [round(f, 5) for f in self.folds],
                "t_stat": round(self.t_stat, 2), "physical": self.physical,
                "refit_of_existing": self.refit}


@dataclass
class Diagnosis:
    """Result of :func:`diagnose`."""

    residual_before: dict[str, float]
    residual_after: dict[str, float]
    candidates: list[Candidate]
    missing: list[Candidate]
    indistinguishable: list[dict[str, Any]]
    steps: list[dict[str, Any]]
    corrected_effects: dict[str, dict[str, Any]]
    final_residual: np.ndarray


def _folds(eq: Equations) -> tuple[np.ndarray, np.ndarray]:
    a = (eq.block % 2) == 0
    return a, ~a


def _lstsq(Y: np.ndarray, r: np.ndarray) -> np.ndarray:
    scale = np.linalg.norm(Y, axis=0)
    scale[scale == 0] = 1.0
    theta, *_ = np.linalg.lstsq(Y / scale, r, rcond=None)
    return theta / scale


def _improvement(r: np.ndarray, pred: np.ndarray, mask: np.ndarray) -> float:
    base = float(np.sum(r[mask] ** 2))
    if base <= 0:
        return 0.0
    return 1.0 - float(np.sum((r[mask] - pred[mask]) ** 2)) / base


def _jackknife_t(Y: np.ndarray, r: np.ndarray, blocks: np.ndarray, theta: np.ndarray) -> float:
    ids = np.unique(blocks)
    if len(ids) < 4:
        return 0.0
    reps = []
    for b in ids:
        keep = blocks != b
        reps.append(_lstsq(Y[keep], r[keep]))
    reps = np.array(reps)
    k = len(ids)
    se = np.sqrt((k - 1) / k * np.sum((reps - reps.mean(axis=0)) ** 2, axis=0))
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.abs(theta) / np.where(se > 0, se, np.inf)
    return float(np.max(t)) if t.size else 0.0


class _Fitter:
    """Fits one candidate effect to a residual."""

    def __init__(self, eq: Equations, model: HopperModel, base: dict[str, Effect],
                 min_improvement: float, min_t: float) -> None:
        self.eq = eq
        self.model = model
        self.base = base
        self.min_improvement = min_improvement
        self.min_t = min_t
        self.fold_a, self.fold_b = _folds(eq)
        self._cache: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    def _linear_design(self, name: str) -> tuple[np.ndarray, np.ndarray, Effect]:
        """Y (m, p) and the offset c such that the *added* force is Y delta (+ 0)."""
        if name in self._cache:
            Y, c = self._cache[name]
            return Y, c, make_effect(name, {})
        e = make_effect(name, {})
        if name == "joint_spring":
            Y = self.eq.effect_regressor(e, self.model, fit=True)
        else:
            Y = self.eq.effect_regressor(e, self.model)
        c = np.zeros(len(self.eq.r))
        self._cache[name] = (Y, c)
        return Y, c, e

    def fit(self, name: str, r: np.ndarray) -> Candidate | None:
        cls = EFFECTS[name]
        existing = self.base.get(name)
        if cls.linear:
            Y, _, e = self._linear_design(name)
            active = np.linalg.norm(Y, axis=0) > 1e-9 * max(1.0, np.linalg.norm(r))
            if not active.any():
                return None  # this data cannot see the effect at all
            Ya = Y[:, active]
            folds = []
            for tr, te in ((self.fold_a, self.fold_b), (self.fold_b, self.fold_a)):
                th = _lstsq(Ya[tr], r[tr])
                folds.append(_improvement(r, Ya @ th, te))
            theta_a = _lstsq(Ya, r)
            t = _jackknife_t(Ya, r, self.eq.block, theta_a)
            theta = np.zeros(Y.shape[1])
            theta[active] = theta_a
            force = Y @ theta
            params = self._totals(name, theta, existing)
            n_par = int(active.sum())
        else:
            best = None
            for trial_params in self._grid(name):
                trial = make_effect(name, trial_params)
                f = self.eq.effect_force(trial, self.model)
                if existing is not None:
                    f = f - self.eq.effect_force(existing, self.model)
                sse = float(np.sum((r - f) ** 2))
                if best is None or sse < best[0]:
                    best = (sse, trial_params, f)
            if best is None:
                return None
            _, params, force = best
            folds = [_improvement(r, force, self.fold_b), _improvement(r, force, self.fold_a)]
            # significance of a 1-D grid fit: the improvement itself, against its block spread
            per_block = []
            for b in np.unique(self.eq.block):
                m = self.eq.block == b
                base = np.sum(r[m] ** 2)
                per_block.append(1 - np.sum((r[m] - force[m]) ** 2) / base if base > 0 else 0)
            pb = np.array(per_block)
            t = float(pb.mean() / (pb.std(ddof=1) / math.sqrt(len(pb)))) if pb.std() > 0 else 0.0
            n_par = len(params)
        improvement = float(np.mean(folds))
        physical = all(p.min <= params.get(p.name, p.nominal) <= p.max for p in cls.params)
        significant = bool(min(folds) >= self.min_improvement and t >= self.min_t and physical)
        fitted = make_effect(name, params) if name in EFFECTS else None
        return Candidate(effect=name, params=params, improvement=improvement,
                         significant=significant, folds=(float(folds[0]), float(folds[1])),
                         t_stat=t, physical=physical, n_params=n_par,
                         refit=existing is not None, force=force,
                         fitted=fitted)

    def _totals(self, name: str, delta: np.ndarray, existing: Effect | None) -> dict[str, float]:
        cls = EFFECTS[name]
        if name == "joint_spring":
            from hopper_rt.core.effects import JointSpring

            cur = np.zeros(4)
            if existing is not None:
                v = existing.values
                cur = np.array([v["hip"], v["knee"], v["hip"] * v["rest_hip"],
                                v["knee"] * v["rest_knee"]])
            return JointSpring.from_fit(cur + delta)
        base = {p.name: p.nominal for p in cls.params}
        if existing is not None:
            base = dict(existing.values)
        return {p.name: float(base[p.name] + delta[i]) for i, p in enumerate(cls.params)}

    def _grid(self, name: str) -> list[dict[str, float]]:
        if name == "delay":
            return [{"seconds": float(d)} for d in _DELAY_GRID_S]
        if name == "torque_saturation":
            tau = np.abs(self.eq.samples.tau)
            hip = list(np.linspace(np.quantile(tau[:, 0], 0.5), tau[:, 0].max(), 14))
            knee = list(np.linspace(np.quantile(tau[:, 1], 0.5), tau[:, 1].max(), 14))
            return [{"hip": h, "knee": k} for h in hip + [math.inf] for k in knee + [math.inf]
                    if not (math.isinf(h) and math.isinf(k))]
        return []


def diagnose(eq: Equations, model: HopperModel, *, candidates: list[str] | None = None,
             min_improvement: float = 0.05, min_t: float = 4.0, max_effects: int = 4
             ) -> Diagnosis:
    """Rank the candidate effects on ``eq`` and add the significant ones greedily."""
    base = {e.name: e for e in list(model.robot.effects)}
    names = candidates if candidates is not None else list(EFFECTS)
    fitter = _Fitter(eq, model, base, min_improvement, min_t)
    r = eq.r.copy()
    before = eq.rms(r)
    added: list[Candidate] = []
    steps = [{"added": None, "residual": before, "sse": float(np.sum(r ** 2))}]
    first_round: list[Candidate] = []
    indist: list[dict[str, Any]] = []
    remaining = [n for n in names]
    for step in range(max_effects):
        round_c = [c for c in (fitter.fit(n, r) for n in remaining) if c is not None]
        round_c.sort(key=lambda c: c.improvement - _PENALTY_PER_PARAM * c.n_params, reverse=True)
        if step == 0:
            first_round = round_c
        sig = [c for c in round_c if c.significant]
        if not sig:
            break
        best = sig[0]
        group = [best.effect]
        for c in round_c[1:]:
            if c.improvement < 0.5 * best.improvement or c.force.size == 0:
                continue
            corr = np.corrcoef(best.force, c.force)[0, 1] if np.std(c.force) > 0 else 0.0
            if corr > 0.97 and c.improvement > best.improvement - 0.05 and \
                    c.effect not in group:
                group.append(c.effect)
        if len(group) > 1:
            exps = [v for k, v in SEPARATING_EXPERIMENTS.items() if k <= set(group)]
            indist.append({"effects": group, "chosen": best.effect,
                           "experiment": exps[0] if exps else
                           "an experiment that excites them differently (other speeds, "
                           "loads or poses)"})
        added.append(best)
        r = r - best.force
        remaining.remove(best.effect)
        steps.append({"added": best.effect, "residual": eq.rms(r), "sse": float(np.sum(r ** 2))})
    # joint re-fit of the linear effects that were added
    corrected = model.robot.effects.to_table()
    lin = [c for c in added if EFFECTS[c.effect].linear]
    if len(lin) > 1:
        r0 = eq.r.copy()
        for c in added:
            if not EFFECTS[c.effect].linear:
                r0 = r0 - c.force
        designs = [fitter._linear_design(c.effect)[0] for c in lin]
        Y = np.column_stack(designs)
        active = np.linalg.norm(Y, axis=0) > 0
        theta = np.zeros(Y.shape[1])
        theta[active] = _lstsq(Y[:, active], r0)
        k = 0
        for c, d in zip(lin, designs, strict=True):
            delta = theta[k:k + d.shape[1]]
            k += d.shape[1]
            c.params = fitter._totals(c.effect, delta, base.get(c.effect))
            c.force = d @ delta
        r = r0 - sum(c.force for c in lin)
    for c in added:
        table = {key: val for key, val in c.params.items() if math.isfinite(val)}
        if c.effect in corrected:
            corrected[c.effect].update(table)
        else:
            corrected[c.effect] = table
    after = eq.rms(r)
    # the first round's list, with the parameters of the winners as finally fitted
    final_params = {c.effect: c.params for c in added}
    for c in first_round:
        if c.effect in final_params:
            c.params = final_params[c.effect]
    return Diagnosis(residual_before=before, residual_after=after, candidates=first_round,
                     missing=added, indistinguishable=indist, steps=steps,
                     corrected_effects=corrected, final_residual=r)
