"""Which physical effects is the model missing? Subset search against the noise floor.

Every candidate of the effect library (effects the model lacks, and re-fits of those it has) is
a *term*: its columns in the residual regression (:mod:`calib.residual`), linear in its
parameters (first order for the sensing effects), or, for the actuation ``delay``, a grid of
exact delayed-torque forces. Coulomb friction comes in two exclusive variants: the smooth law
and the constraint type of a physics engine's friction loss (held at rest up to ``F``: rows at
rest are left out of the fit and shrunk by the bound when judged).

**Statistics** (:mod:`calib.stats`): the held-out error comes from ``n_folds`` contiguous folds
across every log; a difference between two sets of effects is judged block by block (a
Wilcoxon signed-rank z over the blocks, each much longer than the residual's correlation time),
in units of the rows' noise floor.

**Contact**: in stance rows the foot's rolling radius (:mod:`calib.residual`) is fitted with
every set, the empty one included: it is geometry of the contact, not an effect, so it is
reported apart (``contact``) and written to the corrected model's ``[contact]`` table.

**Selection**: all sets of up to three terms are fitted (jointly, on every fold; from
precomputed per-block Gram matrices, so a set costs a few small solves). A set is *admissible*
when every term in it

1. has physical values (no negative friction),
2. moves at least one parameter by more than the effect's declared practical minimum
   (:attr:`hopper_rt.core.effects.Effect.practical_min`, with its physical reason), and
3. is needed: removing it raises the held-out error significantly (block z >= ``min_z``) and by
   clearly more than the noise allows (by >= ``min_floor_fraction`` of the floor's variance in
   at least one equation).

The admissible set with the lowest held-out error wins; from there terms are added stepwise
(each addition re-fitted jointly and every term re-checked) up to ``max_effects``. Admissible
sets of the same size that the blocks cannot tell from the winner are reported as
*indistinguishable*, with the experiment that separates them.

**Verdict**: ``explained`` (nothing missing, the residual within ``floor_tolerance`` x the floor),
``missing`` (the effects, their values, the error before and after) or ``unexplained`` (above
the floor and nothing in the library accounts for it: where, and which log to record next).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hopper_rt.calib.residual import EQUATIONS, Equations, delay_force, soft_threshold
from hopper_rt.calib.stats import Blocks, effective_samples, make_blocks, paired_z
from hopper_rt.core.effects import EFFECTS, Effect, JointSpring, make_effect
from hopper_rt.core.model import HopperModel

__all__ = ["Candidate", "Diagnosis", "diagnose", "fit_delay", "SEPARATING_EXPERIMENTS", "METHOD"]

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
    frozenset({"encoder_offset", "torque_scale"}):
        "holds at several poses, hanging: an angle offset moves the gravity torque's zero "
        "crossing, a torque-constant error scales it",
    frozenset({"encoder_offset", "payload"}):
        "a hanging test (base clamped): a payload does not load the joints, an angle offset does",
    frozenset({"joint_viscous", "joint_coulomb"}):
        "the same motion at two speeds: viscous friction scales with speed, Coulomb does not",
    frozenset({"delay", "torque_scale"}):
        "a fast chirp: a delay grows with frequency, a scale error does not",
    frozenset({"delay", "joint_coulomb"}):
        "slow reversals under load: friction flips with the velocity, a delay follows the "
        "torque's rate of change",
}
"""Pairs the data may not tell apart, and the experiment that separates them."""

METHOD = (
    "Held-out error from {folds} contiguous folds across every log (fold k = the k-th {frac} of "
    "each log), each cut into {bpf} blocks per log ({block_s:.1f} s); differences between sets "
    "of effects judged block by block (Wilcoxon signed-rank z over the {n_blocks} blocks, or "
    "those in which the effect is seen, in units of the rows' noise floor; the residual's "
    "correlation time, from its autocorrelation, is reported next to the block length). "
    "Noise floor: the sensor noise of each log, estimated from its own high-frequency "
    "content (4th differences; the torque as measured minus commanded where the command is "
    "logged), propagated through the analysis filters and the "
    "mass matrix to every row. An effect is missing only if removing it raises the held-out "
    "error with z >= {min_z:g} and by >= {kappa:g} x the floor's variance in some equation, "
    "and a parameter moves by more than the effect's practical minimum. Sets of up to three "
    "effects are searched exhaustively, then extended stepwise.")

_DELAY_GRID_S = np.array([0.0, 0.5, 1, 1.5, 2, 2.5, 3, 4, 5, 6, 7, 8, 10, 12, 15, 20, 25, 30]
                         ) * 1e-3
_STICK_WEIGHT = 0.05
"""A row counts as 'at rest' for a constraint-type friction when a coordinate at rest carries at
least this much of the row's projection."""


@dataclass
class Candidate:
    """One candidate effect, as judged against the chosen set of effects."""

    effect: str
    params: dict[str, float]
    """Total parameter values in the corrected model (SI)."""
    improvement: float
    """Fraction of the held-out residual (sum of squares) the effect removes (added to the
    chosen set, or, for an effect in it, what removing it would cost)."""
    significant: bool
    """It passes every criterion (it is, or would be, added)."""
    folds: tuple[float, ...] = ()
    t_stat: float = 0.0
    """Paired block statistic of the held-out error with and without it."""
    physical: bool = True
    n_params: int = 0
    refit: bool = False
    variant: str | None = None
    floor_fraction: float = 0.0
    """Held-out mean-square reduction in its best equation, in units of that equation's noise
    floor variance."""
    above_minimum: bool = True
    change: dict[str, float] = field(default_factory=dict)
    """Change of each parameter from the model's value."""
    reason: str = ""
    added: bool = False
    alone: float = 0.0
    """Held-out improvement of the effect alone on the model (the first round)."""
    force: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    fitted: Effect | None = field(default=None, repr=False)

    def as_dict(self) -> dict[str, Any]:
        """JSON form."""
        return {"effect": self.effect, "params": {k: round(v, 6) for k, v in self.params.items()},
                "improvement": round(self.improvement, 5), "significant": self.significant,
                "held_out_folds": [round(f, 5) for f in self.folds],
                "t_stat": round(self.t_stat, 2) if math.isfinite(self.t_stat) else None,
                "physical": self.physical, "refit_of_existing": self.refit,
                "variant": self.variant, "floor_fraction": round(self.floor_fraction, 4),
                "above_minimum": self.above_minimum,
                "change": {k: round(v, 6) for k, v in self.change.items()},
                "added": self.added, "alone": round(self.alone, 5), "reason": self.reason}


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
    verdict: str = "explained"
    verdict_text: str = ""
    floor: dict[str, float] = field(default_factory=dict)
    statistics: dict[str, Any] = field(default_factory=dict)
    method: str = ""
    where: list[dict[str, Any]] = field(default_factory=list)
    contact: dict[str, Any] = field(default_factory=dict)
    """Nuisance parameters of the contact model fitted with every set (the foot's rolling
    radius ``rolling_radius_m``)."""
    noise: list[dict[str, Any]] = field(default_factory=list)
    """Per log: the sensor noise estimated from it (what the floor is made of)."""
    corrected_contact: dict[str, Any] = field(default_factory=dict)
    """``[contact]`` keys of the corrected model (the fitted ``foot_radius_m``)."""
    partial: list[Candidate] = field(default_factory=list)
    """Effects that lower the error but leave it far above the floor (verdict ``unexplained``):
    they may stand in for an effect the library lacks, so they are not written."""

    def as_json(self) -> dict[str, Any]:
        """Return the JSON form (``hopper diagnose --json``; stable keys)."""
        def rnd(d: dict[str, float]) -> dict[str, float]:
            return {k: round(v, 5) for k, v in d.items()}

        return {
            "verdict": self.verdict, "verdict_text": self.verdict_text,
            "residual_before": rnd(self.residual_before),
            "candidates": [c.as_dict() for c in self.candidates],
            "missing": [c.as_dict() for c in self.missing],
            "partial": [c.as_dict() for c in self.partial],
            "residual_after": rnd(self.residual_after),
            "noise_floor": rnd(self.floor),
            "after_vs_floor": {k: round(self.residual_after[k] / v, 4)
                               for k, v in self.floor.items() if v > 0},
            "indistinguishable": self.indistinguishable,
            "steps": [{"added": s["added"], "residual": rnd(s["residual"])} for s in self.steps],
            "where": [{k: (round(v, 5) if isinstance(v, float) else v) for k, v in w.items()}
                      for w in self.where],
            "contact": {k: round(v, 6) for k, v in self.contact.items()},
            "noise": self.noise, "statistics": self.statistics, "method": self.method}

    def summary(self) -> list[str]:
        """Return the human summary, verdict first."""
        def eqs(d: dict[str, float]) -> str:
            return ", ".join(f"{k} {v:.4f}" for k, v in d.items())

        lines = [self.verdict_text,
                 f"  residual before: {eqs(self.residual_before)} N m",
                 f"  residual after:  {eqs(self.residual_after)} N m",
                 f"  noise floor:     {eqs(self.floor)} N m (sensor noise of each log, "
                 "through the analysis filters)"]
        if self.contact.get("rolling_radius_m") is not None:
            mm = 1e3 * self.contact["rolling_radius_m"]
            lines.append(f"  contact: the foot rolls on {mm:.1f} mm (fitted with every set; "
                         "geometry, not an effect)")
        lines.append(f"  {'candidate':<28} {'held-out':>8} {'z':>6} {'x floor':>8}  "
                     "parameters (totals); why")
        for c in self.candidates:
            label = c.effect + (f" ({c.variant})" if c.variant else "")
            z = f"{c.t_stat:6.1f}" if math.isfinite(c.t_stat) else "   inf"
            par = ", ".join(f"{k}={v:.4g}" for k, v in c.params.items())
            lines.append(f"  {label:<28} {c.improvement:>8.3f} {z} {c.floor_fraction:>8.2g}  "
                         f"{par}; {c.reason}")
        for g in self.indistinguishable:
            lines.append(f"  indistinguishable: {' + '.join(g['chosen'])} / "
                         f"{' + '.join(g['alternative'])}: separate them with {g['experiment']}")
        st = self.statistics
        eqs_stat = "; ".join(f"{k}: correlation time {v['correlation_time_s'] * 1e3:.0f} ms, "
                             f"{v['effective_samples']:.0f} effective samples of {v['rows']}"
                             for k, v in st.get("equations", {}).items())
        lines.append(f"  statistics: {st.get('folds')} contiguous folds, {st.get('blocks')} "
                     f"blocks of {st.get('block_seconds')} s; {eqs_stat}")
        return lines


@dataclass
class _Term:
    effect: str
    variant: str | None
    cols: np.ndarray
    """Indices into the design's columns (linear terms)."""
    pnames: list[str]
    """Fit parameter of each column (joint_spring: k_hip, k_knee, k_hip rest_hip, ...)."""
    constraint: bool = False
    delay: bool = False
    stick: np.ndarray | None = None
    """(m, len(cols)) stick weights of a constraint-type friction."""

    @property
    def label(self) -> str:
        return self.effect + (f" ({self.variant})" if self.variant else "")


@dataclass
class _Fit:
    terms: tuple[int, ...]
    cell_sse: np.ndarray
    fold_sse: np.ndarray
    theta: np.ndarray
    """All-data fit, per column of the set (design units)."""
    delay_index: int
    residual: np.ndarray | None = None


class _Search:
    """The regression data of one diagnosis and the fits of sets of terms."""

    def __init__(self, eq: Equations, model: HopperModel, names: list[str], blocks: Blocks
                 ) -> None:
        self.eq = eq
        self.model = model
        self.blocks = blocks
        self.base = {e.name: e for e in model.robot.effects}
        r = eq.r
        scale = max(1.0, float(np.linalg.norm(r)))
        cols: list[np.ndarray] = []
        self.terms: list[_Term] = []
        # nuisance of the contact model, fitted with every set: the foot's rolling radius
        if np.linalg.norm(eq.rolling) > 1e-9 * scale:
            cols.append(eq.rolling)
        self.nuis = np.arange(len(cols), dtype=int)
        for name in names:
            cls = EFFECTS[name]
            existing = self.base.get(name)
            if name == "delay":
                self.terms.append(_Term(name, None, np.zeros(0, dtype=int), [], delay=True))
                continue
            if not cls.linear:
                continue
            variants: list[str | None] = [None]
            if name in ("joint_coulomb", "rail_coulomb"):
                cur = existing.opts["variant"] if existing is not None else None
                variants = ["smooth", "constraint"] if cur is None else [cur]
            for var in variants:
                e = make_effect(name, {} if var is None else {"variant": var})
                constraint = var == "constraint"
                if constraint:
                    Y = eq.sliding_regressor(e)
                elif name == "joint_spring":
                    Y = eq.effect_regressor(e, model, fit=True)
                else:
                    Y = eq.effect_regressor(e, model)
                pn = ["hip", "knee", "hip_rest", "knee_rest"] if name == "joint_spring" else \
                    [p.name for p in cls.params]
                active = np.linalg.norm(Y, axis=0) > 1e-9 * scale
                if not active.any():
                    continue  # this data cannot see the effect at all
                start = len(cols)
                idx: list[int] = []
                for k in np.flatnonzero(active):
                    cols.append(Y[:, k])
                    idx.append(start + len(idx))
                stick = eq.stick_weights(e)[:, active] if constraint else None
                self.terms.append(_Term(name, var, np.array(idx, dtype=int),
                                        [pn[k] for k in np.flatnonzero(active)],
                                        constraint=constraint, stick=stick))
        X = np.column_stack(cols) if cols else np.zeros((len(r), 0))
        self.col_scale = np.sqrt(np.mean(X ** 2, axis=0)) if X.size else np.zeros(0)
        self.col_scale[self.col_scale == 0] = 1.0
        self.X = X / self.col_scale
        # the delay grid: exact delayed-torque forces relative to the model's delay
        d0 = self.base["delay"].values["seconds"] if "delay" in self.base else 0.0
        self.delay0 = d0
        self.delay_grid = np.unique(np.concatenate(([d0], _DELAY_GRID_S[_DELAY_GRID_S >= 0])))
        f0 = delay_force(eq, model, d0) if d0 > 0 else np.zeros(len(r))
        self.F = np.column_stack([delay_force(eq, model, d) - f0 if d != d0 else
                                  np.zeros(len(r)) for d in self.delay_grid])
        self.delay_zero = int(np.flatnonzero(self.delay_grid == d0)[0])
        # cells: (block, equation)
        self.eq_names = [nm for nm in EQUATIONS if np.any(eq.name == nm)]
        eq_idx = np.array([self.eq_names.index(nm) for nm in eq.name])
        self.n_eq = len(self.eq_names)
        self.cell = blocks.block * self.n_eq + eq_idx
        self.n_cells = blocks.n_blocks * self.n_eq
        self.cell_fold = np.repeat(blocks.block_fold, self.n_eq)
        self.cell_eq = np.tile(np.arange(self.n_eq), blocks.n_blocks)
        self.cell_block = np.repeat(np.arange(blocks.n_blocks), self.n_eq)
        self.floor_cell = np.bincount(self.cell, eq.floor_var, self.n_cells)
        self.floor_eq = np.array([np.mean(eq.floor_var[eq_idx == k]) for k in range(self.n_eq)])
        self.rows_eq = np.bincount(eq_idx, minlength=self.n_eq).astype(float)
        self.floor_block = np.bincount(blocks.block, eq.floor_var, blocks.n_blocks)
        # the blocks in which each term has any signal (its paired test uses only those)
        self.term_blocks = []
        for t in self.terms:
            sig = np.abs(self.F).sum(axis=1) if t.delay else (self.X[:, t.cols] ** 2).sum(axis=1)
            self.term_blocks.append(np.bincount(blocks.block, sig, blocks.n_blocks) > 0)
        self._grams: dict[frozenset[str], dict[str, Any]] = {}
        self._fits: dict[tuple[int, ...], _Fit] = {}

    # --- Gram matrices per cell, for rows outside the 'at rest' set of a constraint mode ------
    def _stuck(self, mode: frozenset[str]) -> np.ndarray:
        m = np.zeros(len(self.eq.r), dtype=bool)
        for t in self.terms:
            if t.constraint and t.effect in mode and t.stick is not None:
                m |= np.any(t.stick > _STICK_WEIGHT, axis=1)
        return m

    def _gram(self, mode: frozenset[str]) -> dict[str, Any]:
        if mode in self._grams:
            return self._grams[mode]
        stuck = self._stuck(mode)
        keep = ~stuck
        X, r, F = self.X, self.eq.r, self.F
        P, G = X.shape[1], F.shape[1]
        nc = self.n_cells
        XX = np.zeros((nc, P, P))
        Xr = np.zeros((nc, P))
        rr = np.zeros(nc)
        XF = np.zeros((nc, P, G))
        rF = np.zeros((nc, G))
        FF = np.zeros((nc, G))
        order = np.argsort(self.cell, kind="stable")
        cells = self.cell[order]
        bounds = np.searchsorted(cells, np.arange(nc + 1))
        for c in range(nc):
            rows = order[bounds[c]:bounds[c + 1]]
            rows = rows[keep[rows]]
            if rows.size == 0:
                continue
            Xc, rc, Fc = X[rows], r[rows], F[rows]
            XX[c] = Xc.T @ Xc
            Xr[c] = Xc.T @ rc
            rr[c] = rc @ rc
            XF[c] = Xc.T @ Fc
            rF[c] = rc @ Fc
            FF[c] = np.einsum("ng,ng->g", Fc, Fc)
        fold_sum = {}
        for name, arr in (("XX", XX), ("Xr", Xr), ("rr", rr), ("XF", XF), ("rF", rF),
                          ("FF", FF)):
            fs = np.stack([arr[self.cell_fold == k].sum(axis=0)
                           for k in range(self.blocks.n_folds)])
            fold_sum[name] = (fs, fs.sum(axis=0))
        g = {"XX": XX, "Xr": Xr, "rr": rr, "XF": XF, "rF": rF, "FF": FF, "folds": fold_sum,
             "stuck": np.flatnonzero(stuck)}
        self._grams[mode] = g
        return g

    # --- one set of terms ---------------------------------------------------------------------
    def fit(self, terms: tuple[int, ...]) -> _Fit:
        """Held-out and all-data fit of a set of terms."""
        key = tuple(sorted(terms))
        if key in self._fits:
            return self._fits[key]
        ts = [self.terms[i] for i in key]
        cols = np.concatenate([self.nuis] + [t.cols for t in ts])
        has_delay = any(t.delay for t in ts)
        mode = frozenset(t.effect for t in ts if t.constraint)
        g = self._gram(mode)
        fs = g["folds"]
        grid = np.arange(self.F.shape[1]) if has_delay else np.array([self.delay_zero])
        cell_sse = np.zeros(self.n_cells)
        nf = self.blocks.n_folds
        fold_sse = np.zeros(nf)
        ridge = 1e-10 * max(1.0, float(len(self.eq.r)))

        def solve(XX: np.ndarray, Xr: np.ndarray, rr: np.ndarray, XF: np.ndarray,
                  rF: np.ndarray, FF: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            """Solve a batch of training sums (leading axis) for every delay of the grid.

            Returns the best delay's parameters and grid index per batch.
            """
            nb = XX.shape[0]
            A = XX[:, cols][:, :, cols] + ridge * np.eye(len(cols))
            B = Xr[:, cols][:, :, None] - XF[:, cols][:, :, grid]  # (nb, p, g)
            sse = rr[:, None] - 2 * rF[:, grid] + FF[:, grid]
            if len(cols):
                th = np.linalg.solve(A, B)
                sse = sse - np.einsum("bpg,bpg->bg", th, B)
            else:
                th = np.zeros((nb, 0, len(grid)))
            best = np.argmin(sse, axis=1)
            return th[np.arange(nb), :, best], grid[best]

        stuck = g["stuck"]
        tr = [fs[nm][1][None] - fs[nm][0] for nm in ("XX", "Xr", "rr", "XF", "rF", "FF")]
        ths, gis = solve(*tr)
        for k in range(nf):
            th, gi = ths[k], int(gis[k])
            cells = np.flatnonzero(self.cell_fold == k)
            A = g["XX"][cells][:, cols][:, :, cols]
            b = g["Xr"][cells][:, cols] - g["XF"][cells][:, cols, gi]
            s = g["rr"][cells] - 2 * g["rF"][cells, gi] + g["FF"][cells, gi]
            sse = s - 2 * b @ th + np.einsum("cij,i,j->c", A, th, th)
            cell_sse[cells] = sse
            if stuck.size:
                rows = stuck[self.blocks.fold[stuck] == k]
                res = self._stuck_residual(ts, cols, th, gi, rows)
                np.add.at(cell_sse, self.cell[rows], res ** 2)
            fold_sse[k] = cell_sse[cells].sum()
        tot = [fs[nm][1][None] for nm in ("XX", "Xr", "rr", "XF", "rF", "FF")]
        theta, gi_all = solve(*tot)
        f = _Fit(terms=key, cell_sse=cell_sse, fold_sse=fold_sse, theta=theta[0],
                 delay_index=int(gi_all[0]))
        self._fits[key] = f
        return f

    def _stuck_residual(self, ts: list[_Term], cols: np.ndarray, th: np.ndarray, gi: int,
                        rows: np.ndarray) -> np.ndarray:
        r = self.eq.r[rows] - self.F[rows, gi] - self.X[np.ix_(rows, cols)] @ th
        bound = np.zeros(len(rows))
        k = len(self.nuis)
        for t in ts:
            n = len(t.cols)
            if t.constraint and t.stick is not None:
                force = np.maximum(th[k:k + n] / self.col_scale[t.cols], 0.0)
                bound += t.stick[rows] @ force
            k += n
        return soft_threshold(r, bound)

    def residual(self, f: _Fit) -> np.ndarray:
        """Return the residual after the set's all-data fit (m,)."""
        if f.residual is None:
            ts = [self.terms[i] for i in f.terms]
            cols = np.concatenate([self.nuis] + [t.cols for t in ts])
            r = self.eq.r - self.F[:, f.delay_index] - self.X[:, cols] @ f.theta
            mode = frozenset(t.effect for t in ts if t.constraint)
            if mode:
                stuck = self._gram(mode)["stuck"]
                r[stuck] = self._stuck_residual(ts, cols, f.theta, f.delay_index, stuck)
            f.residual = r
        return f.residual

    # --- what a fit says ----------------------------------------------------------------------
    def params(self, f: _Fit) -> dict[int, dict[str, float]]:
        """Total parameter values per term of the set."""
        out: dict[int, dict[str, float]] = {}
        k = len(self.nuis)
        for i in f.terms:
            t = self.terms[i]
            if t.delay:
                out[i] = {"seconds": float(self.delay_grid[f.delay_index])}
                continue
            n = len(t.cols)
            delta = f.theta[k:k + n] / self.col_scale[t.cols]
            k += n
            out[i] = self._totals(t, dict(zip(t.pnames, delta, strict=True)))
        return out

    def rolling_radius(self, f: _Fit) -> float | None:
        """Return the foot's rolling radius the set's fit finds [m].

        The model's radius plus the fitted change; None without stance rows.
        """
        if not len(self.nuis):
            return None
        r0 = self.model.robot.contact.foot_radius_m
        return float(r0 + f.theta[0] / self.col_scale[0])

    def _totals(self, t: _Term, delta: dict[str, float]) -> dict[str, float]:
        cls = EFFECTS[t.effect]
        existing = self.base.get(t.effect)
        if t.effect == "joint_spring":
            cur = np.zeros(4)
            if existing is not None:
                v = existing.values
                cur = np.array([v["hip"], v["knee"], v["hip"] * v["rest_hip"],
                                v["knee"] * v["rest_knee"]])
            d = np.array([delta.get(k, 0.0) for k in ("hip", "knee", "hip_rest", "knee_rest")])
            return JointSpring.from_fit(cur + d)
        base = {p.name: p.nominal for p in cls.params}
        if existing is not None:
            base = dict(existing.values)
        return {p.name: float(base[p.name] + delta.get(p.name, 0.0)) for p in cls.params}

    def change(self, i: int, totals: dict[str, float]) -> dict[str, float]:
        """Change of each parameter from the model's value."""
        t = self.terms[i]
        cls = EFFECTS[t.effect]
        existing = self.base.get(t.effect)
        base = {p.name: p.nominal for p in cls.params}
        if existing is not None:
            base = dict(existing.values)
        return {k: float(v - base[k]) for k, v in totals.items()
                if k in base and math.isfinite(v) and math.isfinite(base[k])}

    def physical(self, i: int, totals: dict[str, float]) -> bool:
        """Tell whether the totals are inside the parameters' ranges.

        A value within the practical minimum of a bound is the bound itself: a friction of
        -0.01 N m is 0.
        """
        cls = EFFECTS[self.terms[i].effect]
        mins = cls.practical_min
        return all(p.min - mins.get(p.name, 0.0) <= totals.get(p.name, p.nominal)
                   <= p.max + mins.get(p.name, 0.0) for p in cls.params)

    def above_minimum(self, i: int, totals: dict[str, float]) -> bool:
        """Tell whether some parameter moves by more than its practical minimum."""
        mins = EFFECTS[self.terms[i].effect].practical_min
        ch = self.change(i, totals)
        if not mins:
            return True
        return any(abs(ch.get(k, 0.0)) >= m for k, m in mins.items())

    def compare(self, worse: _Fit, better: _Fit, term: int | None = None,
                min_ratio: float = -math.inf) -> tuple[float, float, float]:
        """Return (block z, best equation's mean-square drop / floor variance, SSE fraction).

        With ``term``, the paired statistic uses only the blocks where that term has signal
        (a rail effect is not seen in a hanging log's blocks). The z is computed only when the
        ratio reaches ``min_ratio`` (NaN otherwise): the rank test is the costly part.
        """
        dc = worse.cell_sse - better.cell_sse
        de = np.bincount(self.cell_eq, dc, self.n_eq) / self.rows_eq
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = float(np.max(np.where(self.floor_eq > 0, de / self.floor_eq,
                                          np.inf * np.sign(de))))
        base = float(worse.cell_sse.sum())
        frac = float(dc.sum()) / base if base > 0 else 0.0
        if ratio < min_ratio:
            return math.nan, ratio, frac
        db = np.bincount(self.cell_block, dc, self.blocks.n_blocks)
        fb = np.where(self.floor_block > 0, self.floor_block, 1.0)
        active = self.term_blocks[term] if term is not None else np.ones(len(db), dtype=bool)
        return paired_z((db / fb)[active]), ratio, frac


def _fold_fractions(worse: _Fit, better: _Fit) -> tuple[float, ...]:
    return tuple(float(1 - b / w) if w > 0 else 0.0
                 for w, b in zip(worse.fold_sse, better.fold_sse, strict=True))


def diagnose(eq: Equations, model: HopperModel, *, candidates: list[str] | None = None,
             min_improvement: float = 0.25, min_t: float = 3.0, max_effects: int = 5,
             max_subset: int = 3, n_folds: int = 5, blocks_per_fold: int = 8,
             floor_tolerance: float = 1.5, partial_factor: float = 3.0,
             min_excess_removed: float = 0.95) -> Diagnosis:
    """Find the effects the model lacks (module docstring).

    Args:
        eq: the residual equations.
        model: the analysed model.
        candidates: effect names to consider (default: the whole library).
        min_improvement: a term must lower the held-out mean square of some equation by at
            least this fraction of that equation's noise-floor variance.
        min_t: and with at least this paired block statistic.
        max_effects: most effects reported.
        max_subset: sets up to this size are searched exhaustively.
        n_folds: contiguous held-out folds across every log.
        blocks_per_fold: blocks per fold and log for the paired statistic.
        floor_tolerance: the residual counts as at the floor within this factor.
        partial_factor: effects that leave an equation above this many times its floor ...
        min_excess_removed: ... count as missing only if they removed at least this fraction
            of its excess over the floor (mean square); otherwise they are reported as
            ``partial`` and the verdict is ``unexplained``.

    """
    names = list(candidates) if candidates is not None else list(EFFECTS)
    blocks = make_blocks(eq.t, eq.segment, n_folds, blocks_per_fold)
    S = _Search(eq, model, [n for n in names if n in EFFECTS], blocks)
    kappa, zmin = min_improvement, min_t
    n_terms = len(S.terms)
    empty = S.fit(())

    def compatible(ts: tuple[int, ...]) -> bool:
        groups = [S.terms[i].effect for i in ts]
        return len(groups) == len(set(groups))

    verdicts: dict[tuple[int, ...], bool] = {(): True}

    def admissible(ts: tuple[int, ...]) -> bool:
        key = tuple(sorted(ts))
        if key in verdicts:
            return verdicts[key]
        f = S.fit(key)
        p = S.params(f)
        ok = all(S.physical(i, p[i]) and S.above_minimum(i, p[i]) for i in key)
        if ok:
            for i in key:
                rest = tuple(j for j in key if j != i)
                z, ratio, _ = S.compare(S.fit(rest), f, i, min_ratio=kappa)
                if not (z >= zmin and ratio >= kappa):
                    ok = False
                    break
        verdicts[key] = ok
        return ok

    sets = [ts for size in range(1, max_subset + 1)
            for ts in itertools.combinations(range(n_terms), size) if compatible(ts)]
    best: tuple[int, ...] = ()
    for ts in sets:
        if admissible(ts) and S.fit(ts).cell_sse.sum() < S.fit(best).cell_sse.sum():
            best = ts
    # stepwise beyond the exhaustive size: add, re-fit jointly, every term re-checked
    while len(best) >= max_subset and len(best) < max_effects:
        trials = [tuple(sorted(best + (i,))) for i in range(n_terms) if i not in best]
        trials = [ts for ts in trials if compatible(ts) and admissible(ts)]
        if not trials:
            break
        nxt = min(trials, key=lambda ts: S.fit(ts).cell_sse.sum())
        if S.fit(nxt).cell_sse.sum() >= S.fit(best).cell_sse.sum():
            break
        best = nxt
    fb = S.fit(best)
    params = S.params(fb)
    # sets of the same size the blocks cannot tell from the winner
    indist: list[dict[str, Any]] = []
    if best:
        for ts in sets:
            if len(ts) != len(best) or ts == best or not admissible(ts):
                continue
            z, ratio, _ = S.compare(S.fit(ts), fb)
            if z < zmin or ratio < kappa:
                a = {S.terms[i].effect for i in best}
                b = {S.terms[i].effect for i in ts}
                if a == b:
                    continue
                pairs = [v for k, v in SEPARATING_EXPERIMENTS.items()
                         if len(k & (a - b)) == 1 and len(k & (b - a)) == 1]
                indist.append({
                    "effects": [S.terms[i].label for i in best],
                    "alternative": [S.terms[i].label for i in ts],
                    "chosen": [S.terms[i].label for i in best],
                    "experiment": pairs[0] if pairs else
                    "an experiment that excites them differently (other speeds, loads or "
                    "poses)"})
    # the candidate table: every term against the chosen set
    table: list[Candidate] = []
    for i, t in enumerate(S.terms):
        alone_f = S.fit((i,))
        alone = 1 - alone_f.cell_sse.sum() / max(empty.cell_sse.sum(), 1e-300)
        if i in best:
            rest = tuple(j for j in best if j != i)
            worse, better = S.fit(rest), fb
            p = params[i]
        else:
            same = [j for j in best if S.terms[j].effect == t.effect]
            base_set = tuple(j for j in best if j not in same)
            worse, better = fb, S.fit(tuple(sorted(base_set + (i,))))
            p = S.params(better)[i]
        z, ratio, frac = S.compare(worse, better, i)
        phys = S.physical(i, p)
        above = S.above_minimum(i, p)
        c = Candidate(effect=t.effect, params=p, improvement=frac, significant=False,
                      folds=_fold_fractions(worse, better), t_stat=z, physical=phys,
                      n_params=len(t.cols) or 1, refit=t.effect in S.base, variant=t.variant,
                      floor_fraction=ratio, above_minimum=above, change=S.change(i, p),
                      added=i in best, alone=float(alone))
        c.reason = _reason(S, i, c, best, indist, zmin, kappa)
        c.significant = c.added
        c.fitted = make_effect(t.effect, _table(t, p))
        table.append(c)
    table.sort(key=lambda c: (not c.added, -c.improvement))
    missing = [c for c in table if c.added]
    # the order the effects enter (greedy within the chosen set) for the staircase
    order: list[int] = []
    steps: list[dict[str, Any]] = [{"added": None, "residual": eq.rms(S.residual(empty)),
              "sse": float(np.sum(eq.r ** 2))}]
    left = list(best)
    while left:
        added = min(left, key=lambda i: float(np.sum(S.residual(S.fit(tuple(order + [i]))) ** 2)))
        order.append(added)
        left.remove(added)
        rr = S.residual(S.fit(tuple(order)))
        steps.append({"added": S.terms[added].label, "residual": eq.rms(rr),
                      "sse": float(np.sum(rr ** 2))})
    missing.sort(key=lambda c: [S.terms[i].label for i in order].index(
        c.effect + (f" ({c.variant})" if c.variant else "")))
    r_final = S.residual(fb)
    before, after, floor = eq.rms(), eq.rms(r_final), eq.floor()
    partial: list[Candidate] = []
    if best and not _trusted(before, after, floor, partial_factor, min_excess_removed):
        # the set lowers the error but leaves it far above the floor: it may stand in for an
        # effect the library lacks; nothing is reported missing or written
        partial, missing = missing, []
        for c in partial:
            c.added = c.significant = False
            c.reason = (f"partial: with it the residual still stays at "
                        f"{_ratio_text(after, floor)} the floor; it may stand in for an effect "
                        "the library does not have")
        best, fb = (), empty
        r_final = S.residual(fb)
        after = eq.rms(r_final)
    corrected = model.robot.effects.to_table()
    for i in best:
        t = S.terms[i]
        tbl = _table(t, params[i])
        cls = EFFECTS[t.effect]
        for par in cls.params:  # a value within the minimum of a bound is the bound
            if par.name in tbl:
                tbl[par.name] = float(min(max(tbl[par.name], par.min), par.max))
        corrected.setdefault(t.effect, {}).update(tbl)
    stats = {"blocks": blocks.n_blocks, "folds": blocks.n_folds,
             "block_seconds": round(blocks.block_seconds, 3),
             "equations": effective_samples(r_final, eq.name, eq.segment, eq.t),
             "sets_searched": len(S._fits), "min_z": zmin, "min_floor_fraction": kappa,
             "floor_tolerance": floor_tolerance}
    where = _where(eq, r_final, floor)
    radius = S.rolling_radius(fb)
    contact = {} if radius is None else {"rolling_radius_m": radius}
    corrected_contact = {} if radius is None else {"foot_radius_m": max(radius, 0.0)}
    noise = [{"log": seg.name, "q_rad": [float(x) for x in seg.noise.q_rad],
              "tau_nm": [float(x) for x in seg.noise.tau_nm],
              "tau_source": seg.noise.tau_source} for seg in eq.segments
             if seg.noise is not None]
    verdict, text = _verdict(missing, before, after, floor, floor_tolerance, where, partial)
    method = METHOD.format(folds=n_folds, frac=f"1/{n_folds}", bpf=blocks_per_fold,
                           block_s=blocks.block_seconds, n_blocks=blocks.n_blocks, min_z=zmin,
                           kappa=kappa)
    return Diagnosis(residual_before=before, residual_after=after, candidates=table,
                     missing=missing, indistinguishable=indist, steps=steps,
                     corrected_effects=corrected, final_residual=r_final, verdict=verdict,
                     verdict_text=text, floor=floor, statistics=stats, method=method,
                     where=where, contact=contact, noise=noise,
                     corrected_contact=corrected_contact, partial=partial)


def _trusted(before: dict[str, float], after: dict[str, float], floor: dict[str, float],
             far: float, min_removed: float) -> bool:
    """Tell whether no equation stays far above its floor with most of its excess left.

    Far: above ``far`` x the floor; most: more than ``1 - min_removed`` of the excess over the
    floor (in mean square).
    """
    for k, f in floor.items():
        if after[k] <= far * f:
            continue
        excess = before[k] ** 2 - f ** 2
        if excess <= 0 or 1 - (after[k] ** 2 - f ** 2) / excess < min_removed:
            return False
    return True


def _ratio_text(after: dict[str, float], floor: dict[str, float]) -> str:
    return ", ".join(f"{k} {after[k] / f:.1f} x" for k, f in floor.items() if f > 0)


def _table(t: _Term, params: dict[str, float]) -> dict[str, Any]:
    tbl: dict[str, Any] = {k: v for k, v in params.items() if math.isfinite(v)}
    if t.variant is not None:
        tbl["variant"] = t.variant
    return tbl


def _fmt_params(p: dict[str, float]) -> str:
    return ", ".join(f"{k} {v:.4g}" for k, v in p.items())


def _reason(S: _Search, i: int, c: Candidate, best: tuple[int, ...],
            indist: list[dict[str, Any]], zmin: float, kappa: float) -> str:
    t = S.terms[i]
    cls = EFFECTS[t.effect]
    if c.added:
        return (f"added: removing it raises the held-out error by {c.floor_fraction:.2g} x the "
                f"floor variance (z = {c.t_stat:.1f})")
    rival = [S.terms[j] for j in best if S.terms[j].effect == t.effect]
    if rival:
        return f"the {rival[0].variant or 'other'} form explains the data better"
    if not c.physical:
        return f"not physical ({_fmt_params(c.params)})"
    if not c.above_minimum:
        mins = ", ".join(f"{k} {abs(c.change.get(k, 0.0)):.3g} < {m:g}"
                         for k, m in cls.practical_min.items())
        return f"change below the practical minimum ({mins}: {cls.practical_reason})"
    for g in indist:
        if t.label in g["alternative"] and t.label not in g["chosen"]:
            return (f"indistinguishable from {' + '.join(g['chosen'])} on these logs; "
                    f"separate them with {g['experiment']}")
    if not (c.t_stat >= zmin):
        return f"not significant across blocks (z = {c.t_stat:.1f} < {zmin:g})"
    if c.floor_fraction < kappa:
        return (f"within the noise: lowers the held-out mean square by {c.floor_fraction:.2g} "
                f"x the floor variance (needs {kappa:g})")
    return "with it another effect of the set is no longer needed (the set is not better)"


def _where(eq: Equations, r: np.ndarray, floor: dict[str, float]) -> list[dict[str, Any]]:
    """Residual RMS by equation and phase, against the floor, largest excess first."""
    out: list[dict[str, Any]] = []
    for nm in floor:
        for ph in np.unique(eq.phase[eq.name == nm]):
            m = (eq.name == nm) & (eq.phase == ph)
            if m.sum() < 20:
                continue
            rms = float(np.sqrt(np.mean(r[m] ** 2)))
            fl = float(np.sqrt(np.mean(eq.floor_var[m])))
            out.append({"equation": nm, "phase": str(ph), "rms": rms, "floor": fl,
                        "ratio": rms / fl if fl > 0 else math.inf,
                        "follows": _follows(eq, r, m)})
    out.sort(key=lambda d: -d["ratio"])
    return out


def _follows(eq: Equations, r: np.ndarray, m: np.ndarray) -> str:
    """Which measured signal the residual of rows ``m`` correlates with most."""
    s = eq.samples
    idx = eq.sample[m]
    p = eq.proj[m]
    sig = {"velocity": np.einsum("mi,mi->m", p, s.v[idx]),
           "direction of motion": np.sign(np.einsum("mi,mi->m", p, s.v[idx])),
           "acceleration": np.einsum("mi,mi->m", p, s.a[idx]),
           "angle": np.einsum("mi,mi->m", p[:, 1:], s.q[idx, 1:]),
           "torque": np.einsum("mi,mi->m", p[:, 1:], s.tau[idx])}
    best, corr = "nothing measured", 0.0
    for k, x in sig.items():
        if np.std(x) > 0 and np.std(r[m]) > 0:
            c = abs(float(np.corrcoef(x, r[m])[0, 1]))
            if c > corr:
                best, corr = k, c
    return f"{best} (|corr| {corr:.2f})"


_NEXT_LOG = {
    "stance_power": "a hanging log (base clamped) with the same joint motion: it separates the "
                    "joints' effects from the contact's and the rail's",
    "rail": "a squat on the ground at two speeds: rail friction scales with speed, mass with "
            "acceleration",
    "hip": "a hanging log at a second speed, with slow holds at several poses and a fast chirp: "
           "speed-, pose- and frequency-dependent errors then differ",
    "knee": "a hanging log at a second speed, with slow holds at several poses and a fast chirp: "
            "speed-, pose- and frequency-dependent errors then differ",
}


def _verdict(missing: list[Candidate], before: dict[str, float], after: dict[str, float],
             floor: dict[str, float], tol: float, where: list[dict[str, Any]],
             partial: list[Candidate] | None = None) -> tuple[str, str]:
    def eqs(d: dict[str, float]) -> str:
        return ", ".join(f"{k} {v:.3g}" for k, v in d.items())

    above = {k: after[k] / floor[k] for k in after if floor.get(k, 0) > 0
             and after[k] > tol * floor[k]}
    rest = ""
    if above and where:
        w = where[0]
        nxt = _NEXT_LOG.get(w["equation"], "a log of another motion")
        rest = (f"; the rest is largest in {w['equation']} during {w['phase']} "
                f"({w['ratio']:.1f} x the floor, it follows the {w['follows']}): no effect in "
                f"the library accounts for it; record {nxt} next")
    if missing:
        found = "; ".join(
            f"{c.effect}{' (' + c.variant + ')' if c.variant else ''} "
            f"({_fmt_params({k: v for k, v in c.params.items() if k in c.change})})"
            for c in missing)
        return "missing", (f"missing: {found}. With them the residual falls from "
                           f"{eqs(before)} to {eqs(after)} N m (noise floor {eqs(floor)} N m)"
                           f"{rest}")
    if not above:
        return "explained", (f"explained: the model explains these logs to {eqs(after)} N m; "
                             f"the noise floor is {eqs(floor)} N m")
    part = ""
    if partial:
        part = ("; the library's best try (" + ", ".join(
            f"{c.effect} {_fmt_params({k: v for k, v in c.params.items() if k in c.change})}"
            for c in partial) + ") leaves it far above the floor, so it is not reported")
    return "unexplained", (f"unexplained: the residual stays at {eqs(after)} N m against a noise "
                           f"floor of {eqs(floor)} N m{rest}{part}")


def fit_delay(eq: Equations, model: HopperModel, grid_s: np.ndarray | None = None) -> float:
    """Return the actuation delay that best explains ``eq``'s residual alone [s].

    Least squares over a fine grid (default 0 to 3 ms in 0.1 ms) of the exact delayed-torque
    force, refined by a parabola through the best three. A log written by the interchange CSV's
    logging convention gives 0 here; one whose torque column is one row early gives one period.
    """
    grid = np.arange(0.0, 3.05e-3, 1e-4) if grid_s is None else np.asarray(grid_s, dtype=float)
    sse = np.array([float(np.sum((eq.r - (delay_force(eq, model, d) if d > 0 else 0.0)) ** 2))
                    for d in grid])
    k = int(np.argmin(sse))
    if 0 < k < len(grid) - 1:
        a, b, c = sse[k - 1:k + 2]
        den = a - 2 * b + c
        if den > 0:
            return float(grid[k] + 0.5 * (a - c) / den * (grid[k + 1] - grid[k]))
    return float(grid[k])

