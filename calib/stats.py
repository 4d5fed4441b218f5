"""Statistics that fit 1 kHz residuals: contiguous folds and blocks, autocorrelation.

Filtered residuals at 1 kHz are strongly autocorrelated: neighbouring rows carry nearly the same
error, so a statistic that counts rows as independent calls tiny differences significant. Here

- **held-out folds** are long contiguous stretches: each log is cut into ``n_folds`` equal parts
  in time and fold k holds the k-th part of *every* log, so a fit on the other folds has seen
  every log and experiment;
- **blocks** subdivide each fold (``blocks_per_fold`` per log); the held-out error is summed per
  block and compared between two models block by block (a paired test over blocks, each much
  longer than the residual's correlation time, so the blocks are close to independent; a
  Wilcoxon signed-rank test, since the blocks' differences are far from normal);
- the **effective sample size** ``n / tau_int`` of each equation comes from the residual's own
  autocorrelation (``tau_int = 1 + 2 sum rho_k`` over the initial positive sequence), reported
  next to the block length so a reader can check that blocks are long enough.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import wilcoxon

from hopper_rt.core.errors import OptionError

__all__ = ["Blocks", "make_blocks", "integrated_autocorrelation", "effective_samples",
           "paired_z"]


@dataclass(frozen=True)
class Blocks:
    """Fold and block of every row.

    Attributes:
        fold: (m,) fold index 0..n_folds-1.
        block: (m,) block index 0..n_blocks-1 (contiguous in time within a log).
        n_folds: folds.
        n_blocks: blocks over all logs.
        block_fold: (n_blocks,) the fold of each block.
        block_seconds: median duration of a block [s].

    """

    fold: np.ndarray
    block: np.ndarray
    n_folds: int
    n_blocks: int
    block_fold: np.ndarray
    block_seconds: float


def make_blocks(t: np.ndarray, segment: np.ndarray, n_folds: int = 5,
                blocks_per_fold: int = 8) -> Blocks:
    """Contiguous folds across every log, each cut into blocks (module docstring).

    Args:
        t: time of each row [s] (each log from its own start).
        segment: log index of each row.
        n_folds: held-out folds (>= 2).
        blocks_per_fold: blocks per fold and log.

    """
    if n_folds < 2:
        raise OptionError(f"n_folds must be >= 2, got {n_folds}")
    fold = np.zeros(len(t), dtype=int)
    block = np.zeros(len(t), dtype=int)
    per_seg = n_folds * blocks_per_fold
    durations = []
    segs = np.unique(segment)
    for k, si in enumerate(segs):
        m = segment == si
        ts = t[m]
        t0, t1 = float(ts.min()), float(ts.max())
        u = np.clip((ts - t0) / max(t1 - t0, 1e-12), 0.0, 1.0 - 1e-12)
        b = np.floor(u * per_seg).astype(int)
        fold[m] = b // blocks_per_fold
        block[m] = k * per_seg + b
        durations.append((t1 - t0) / per_seg)
    n_blocks = len(segs) * per_seg
    block_fold = np.tile(np.repeat(np.arange(n_folds), blocks_per_fold), len(segs))
    return Blocks(fold=fold, block=block, n_folds=n_folds, n_blocks=n_blocks,
                  block_fold=block_fold, block_seconds=float(np.median(durations)))


def integrated_autocorrelation(x: np.ndarray, max_lag: int | None = None) -> float:
    """Integrated autocorrelation time of ``x`` in samples (>= 1).

    ``1 + 2 sum_k rho_k``, summed over Geyer's initial positive sequence (pairs of lags while
    their sum stays positive), which stops before the noisy tail of the estimate.
    """
    x = np.asarray(x, dtype=float)
    n = len(x)
    if n < 8:
        return 1.0
    x = x - x.mean()
    var = float(np.dot(x, x)) / n
    if var <= 0:
        return 1.0
    nfft = 1 << (2 * n - 1).bit_length()
    f = np.fft.rfft(x, nfft)
    acf = np.fft.irfft(f * np.conj(f), nfft)[:n] / (n * var)
    max_lag = n // 2 if max_lag is None else min(max_lag, n // 2)
    total = 0.0
    for k in range(1, max_lag - 1, 2):
        pair = acf[k] + acf[k + 1]
        if pair <= 0:
            break
        total += pair
    return max(1.0, 1.0 + 2.0 * total)


def effective_samples(r: np.ndarray, name: np.ndarray, segment: np.ndarray, t: np.ndarray
                      ) -> dict[str, dict[str, float]]:
    """Per equation: rows, correlation time [s] and effective sample size of the residual.

    Each log's rows of one equation form one time series (in time order).
    """
    out: dict[str, dict[str, float]] = {}
    for nm in dict.fromkeys(name.tolist()):
        n_rows, n_eff, taus = 0, 0.0, []
        for si in np.unique(segment):
            m = (name == nm) & (segment == si)
            if m.sum() < 8:
                continue
            order = np.argsort(t[m], kind="stable")
            x = r[m][order]
            tau = integrated_autocorrelation(x)
            dt = float(np.median(np.diff(t[m][order])))
            n_rows += int(m.sum())
            n_eff += m.sum() / tau
            taus.append(tau * dt)
        if n_rows:
            out[nm] = {"rows": n_rows, "correlation_time_s": float(np.max(taus)),
                       "effective_samples": float(n_eff)}
    return out


def paired_z(d: np.ndarray) -> float:
    """How consistently the per-block differences ``d`` are positive.

    The Wilcoxon signed-rank statistic as a normal z (one-sided; 0 when every difference is
    zero).

    A rank test, because the blocks' differences are far from normal: a real effect lowers the
    error in every block it is seen in, by amounts that vary with each block's motion.
    """
    d = np.asarray(d, dtype=float)
    d = d[np.isfinite(d) & (d != 0.0)]
    if len(d) < 3:
        return 0.0
    return float(wilcoxon(d, alternative="greater", method="approx").zstatistic)
