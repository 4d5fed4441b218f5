"""Plots a person would rather look at than read (matplotlib, Agg backend, PNG)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["plot_run", "shade_phases", "PHASE_COLORS"]

PHASE_COLORS = {2: "#dbe9f6", 3: "#fde0c5", 4: "#d9f0d3", 5: "#f4c7c3"}
PHASE_NAMES = {2: "flight", 3: "touchdown", 4: "lift-off", 5: "safe"}


def shade_phases(ax: Any, t: np.ndarray, phase: np.ndarray) -> None:
    """Shade the background of ``ax`` by controller phase."""
    if len(t) == 0:
        return
    edges = np.flatnonzero(np.diff(phase) != 0) + 1
    starts = np.concatenate(([0], edges))
    ends = np.concatenate((edges, [len(t) - 1]))
    seen = set()
    for s, e in zip(starts, ends, strict=True):
        p = int(phase[s])
        if p in PHASE_COLORS:
            label = PHASE_NAMES[p] if p not in seen else None
            seen.add(p)
            ax.axvspan(t[s], t[e], color=PHASE_COLORS[p], lw=0, label=label, zorder=0)


def plot_run(path: str | Path, t: np.ndarray, *, height: np.ndarray | None,
             height_est: np.ndarray | None, target: np.ndarray | None, q: np.ndarray,
             tau_cmd: np.ndarray, tau_out: np.ndarray | None, phase: np.ndarray,
             grf: np.ndarray | None = None, apex_t: np.ndarray | None = None,
             apex_h: np.ndarray | None = None, title: str = "") -> Path:
    """Height, joint angles, torques and ground force of a run, phases shaded."""
    rows = 4 if grf is not None else 3
    fig, axes = plt.subplots(rows, 1, figsize=(11, 2.6 * rows), sharex=True)
    ax = axes[0]
    shade_phases(ax, t, phase)
    if height is not None:
        ax.plot(t, height, color="k", lw=1.2, label="hip height (true)")
    if height_est is not None:
        ax.plot(t, height_est, color="tab:orange", lw=1.0, ls="--", label="hip height (estimate)")
    if target is not None:
        ax.plot(t, target, color="tab:red", lw=1.0, ls=":", label="target apex")
    if apex_t is not None and apex_h is not None and len(apex_t):
        ax.plot(apex_t, apex_h, "v", color="tab:red", ms=5, label="apex")
    ax.set_ylabel("height [m]")
    ax.legend(loc="upper right", fontsize=7, ncol=3)
    ax.set_title(title)
    ax = axes[1]
    shade_phases(ax, t, phase)
    ax.plot(t, q[:, -2], label="hip")
    ax.plot(t, q[:, -1], label="knee")
    ax.set_ylabel("angle [rad]")
    ax.legend(loc="upper right", fontsize=7)
    ax = axes[2]
    shade_phases(ax, t, phase)
    ax.plot(t, tau_cmd[:, 0], color="tab:blue", lw=0.8, alpha=0.5, label="hip command")
    ax.plot(t, tau_cmd[:, 1], color="tab:orange", lw=0.8, alpha=0.5, label="knee command")
    if tau_out is not None:
        ax.plot(t, tau_out[:, 0], color="tab:blue", lw=1.2, label="hip applied")
        ax.plot(t, tau_out[:, 1], color="tab:orange", lw=1.2, label="knee applied")
    ax.set_ylabel("torque [N m]")
    ax.legend(loc="upper right", fontsize=7, ncol=2)
    if grf is not None:
        ax = axes[3]
        shade_phases(ax, t, phase)
        ax.plot(t, grf[:, 1], color="k", lw=1.0, label="vertical")
        ax.plot(t, grf[:, 0], color="tab:purple", lw=0.8, label="horizontal")
        ax.set_ylabel("ground force [N]")
        ax.legend(loc="upper right", fontsize=7)
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_replay(path: str | Path, t: np.ndarray, *, logged: np.ndarray, replayed: np.ndarray,
                phase: np.ndarray, tolerance_nm: float, trips_t: list[float],
                title: str = "") -> Path:
    """Logged against recomputed commands (after the safety layer) and where they differ."""
    fig, axes = plt.subplots(3, 1, figsize=(11, 7.5), sharex=True)
    for j, (ax, name) in enumerate(zip(axes[:2], ("hip", "knee"), strict=True)):
        shade_phases(ax, t, phase)
        ax.plot(t, logged[:, j], color="k", lw=1.6, alpha=0.45, label=f"{name}: logged")
        ax.plot(t, replayed[:, j], color="tab:blue", lw=0.8, label=f"{name}: replayed")
        for tt in trips_t:
            ax.axvline(tt, color="tab:red", lw=1.0, ls="--")
        ax.set_ylabel("torque [N m]")
        ax.legend(loc="upper right", fontsize=7, ncol=2)
    axes[0].set_title(title)
    ax = axes[2]
    shade_phases(ax, t, phase)
    diff = np.abs(np.nan_to_num(replayed - logged, nan=0.0)).max(axis=1)
    ax.semilogy(t, np.maximum(diff, 1e-16), color="tab:purple", lw=0.8,
                label="|replayed - logged|, worse joint")
    ax.axhline(tolerance_nm, color="tab:red", lw=0.8, ls=":", label="counted as a difference")
    for tt in trips_t:
        ax.axvline(tt, color="tab:red", lw=1.0, ls="--")
    ax.set_ylim(1e-16, max(1.0, float(diff.max()) * 2))
    ax.set_ylabel("difference [N m]")
    ax.set_xlabel("time [s]")
    ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
