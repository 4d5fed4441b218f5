"""Assembling the tick pipeline's parts from a robot file, and the summary of a run's log."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from hopper_rt.control.contact import ContactGains
from hopper_rt.control.estimator import BallisticEstimator, HeightEstimator
from hopper_rt.core.metrics import apexes, nrmse
from hopper_rt.core.model import HopperModel
from hopper_rt.core.plots import plot_run
from hopper_rt.logs.store import read_log
from hopper_rt.runtime.loop import RunStats

__all__ = ["build_estimator", "summarize_log"]


def build_estimator(kind: str, robot: Any, model: HopperModel,
                    contact: ContactGains | None = None) -> HeightEstimator:
    """Build the height estimator named in the controller config (``ballistic``/``kalman``).

    It debounces the switches with ``contact`` (the controller config's).
    """
    if kind == "kalman":
        from hopper_rt.control.kalman import KalmanHeightEstimator

        return KalmanHeightEstimator(model, contact=contact)
    return BallisticEstimator(robot.gravity_m_s2, contact=contact)


def summarize_log(folder: Path, stats: RunStats | None, supervisor: Any) -> dict[str, Any]:
    """Summary of a runtime log: apexes, NRMSE, timing, safety."""
    log = read_log(folder)
    c = log.columns
    y = log.q[:, 0] if log.has_rail else c["y_est"]
    at, ah, ad = apexes(log.t, y, c["contact"], c["target"])
    out: dict[str, Any] = {
        "apex_heights": [round(float(h), 4) for h in ah],
        "apex_source": "rail" if log.has_rail else "estimator",
        "nrmse": None if len(ah) < 3 else round(nrmse(ad[2:], ah[2:]), 5),
        "ticks": len(log),
        "log": str(folder / "log.csv") if (folder / "log.csv").exists() else str(folder),
        "plot": str(folder / "plot.png"),
    }
    if stats is not None:
        out.update(stats.timing())
        out["realtime"] = stats.realtime
        out["interrupted"] = stats.interrupted
        out["log_error"] = stats.log_error
    if supervisor is not None:
        out["safety"] = {
            "latched": supervisor.latched,
            "faults": [f.as_dict() for f in supervisor.faults[:20]],
            "clamps": dict(supervisor.clamp_counts),
        }
    q = np.column_stack((log.q[:, 0], c["q_hip"], c["q_knee"]))
    try:
        plot_run(folder / "plot.png", log.t, height=log.q[:, 0] if log.has_rail else None,
                 height_est=c["y_est"], target=c["target"], q=q,
                 tau_cmd=np.column_stack((c["tau_cmd_hip"], c["tau_cmd_knee"])),
                 tau_out=np.column_stack((c["tau_out_hip"], c["tau_out_knee"])),
                 phase=c["phase"].astype(int), apex_t=at, apex_h=ah,
                 title=f"hopper run — {folder.name}")
        (folder / "summary.json").write_text(json.dumps(out, indent=2))
    except OSError as err:  # a full disk: the summary still reaches the terminal
        out["log_error"] = "; ".join(filter(None, (out.get("log_error"), f"plot/summary: {err}")))
    return out
