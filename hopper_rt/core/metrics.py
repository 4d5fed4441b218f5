"""Figures of a jumping run: the apex of each flight and the NRMSE of apex heights."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["apexes", "nrmse"]


def nrmse(desired: np.ndarray, actual: np.ndarray) -> float:
    """Normalised RMS error of jump heights: RMS(desired - actual) / mean(actual) (thesis 5.2.1).

    The thesis prints the formula without the 1/n under the root; its name and its reported
    values (e.g. 0.00267) are those of the RMS, which is what this returns.
    """
    desired = np.asarray(desired, dtype=float)
    actual = np.asarray(actual, dtype=float)
    if actual.size == 0:
        return math.nan
    return float(np.sqrt(np.mean((desired - actual) ** 2)) / np.mean(actual))


MIN_JUMP_FLIGHT_S = 0.1
"""A flight shorter than this is a bounce (of the foot or of its switches), not a jump."""


def apexes(t: np.ndarray, y: np.ndarray, contact: np.ndarray, target: np.ndarray,
           min_flight_s: float = MIN_JUMP_FLIGHT_S
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return the apexes of the complete flights (contact 0 between two contacts).

    Flights shorter than ``min_flight_s`` [s] are bounces and are left out.
    """
    ts, hs, ds = [], [], []
    c = contact.astype(bool)
    edges = np.flatnonzero(np.diff(c.astype(int)) != 0) + 1
    starts = [i for i in edges if not c[i]]
    for s in starts:
        later = edges[edges > s]
        if len(later) == 0:
            break
        e = later[0]
        if t[e] - t[s] < min_flight_s:
            continue
        k = s + int(np.argmax(y[s:e]))
        if k in (s, e - 1) and e - s > 3:
            continue  # no interior maximum: not a ballistic flight
        ts.append(t[k])
        hs.append(y[k])
        ds.append(target[k])
    return np.array(ts), np.array(hs), np.array(ds)
