"""Offline replay: a recorded log through the same tick pipeline, compared with itself.

``hopper replay LOG`` feeds the log's measurements to a fresh estimator, controller and safety
supervisor (as fast as possible, or in real time), writes the recomputed run as a new log, and
reports where the recomputed commands differ from the logged ones (a regression check for
controller changes) and every safety trip, at the tick it happened.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from hopper_rt.control.controller import Phase
from hopper_rt.core.errors import HopperError
from hopper_rt.logs.store import read_log

__all__ = ["replay_log", "LoggedTarget", "COMMAND_TOLERANCE_NM"]

COMMAND_TOLERANCE_NM = 1e-9
"""A replayed command that differs from the logged one by more than this counts as different."""


class LoggedTarget:
    """The logged apex target as a function of time: the last row with ``t_log <= t``.

    A function of the time alone (it moves no set-point: ``pure_of_time``), so the runtime may
    evaluate it ahead, for a block of ticks (:meth:`values`).
    """

    pure_of_time = True

    def __init__(self, t_log: list[float], targets: list[float]) -> None:
        self.t_log, self.targets = t_log, targets
        self.cursor = 0
        self._t = np.asarray(t_log, dtype=float)
        self._v = np.asarray(targets, dtype=float)
        self._sorted = bool(np.all(np.diff(self._t) >= 0.0))

    def values(self, ts: list[float]) -> np.ndarray:
        """Return the target at each of the times ``ts``, as calls one by one would."""
        if not self._sorted or not len(ts):  # the cursor's walk is the definition
            return np.array([self(t) for t in ts])
        k = np.maximum(np.searchsorted(self._t, ts, side="right") - 1, 0)
        self.cursor = int(k[-1])
        return self._v[k]

    def __call__(self, t: float) -> float:
        """Return the logged target at ``t``."""
        t_log = self.t_log
        k = self.cursor
        if k > 0 and t_log[k] > t:  # time went back (out-of-order rows): search
            k = max(int(np.searchsorted(t_log, t, side="right")) - 1, 0)
        while k + 1 < len(t_log) and t_log[k + 1] <= t:
            k += 1
        self.cursor = k
        return self.targets[k]


def replay_log(path: str | Path, robot_file: Any, *, out: str | Path, realtime: bool = False,
               stage: str = "ground", progress: Any = None, plot: bool = True,
               period_s: float = 1e-3, resample: bool = False) -> dict[str, Any]:
    """Replay ``path``; returns the JSON result (ticks, trips, max_command_difference, ...).

    The replay runs through the same pipeline as the run (:func:`build_runtime`), with the
    stage's limits and the source run's warm-up. An interchange CSV must be sampled at
    ``period_s`` (or be resampled onto it with ``resample``). With ``plot``, ``plot.png`` shows
    the logged and the replayed commands and their difference.
    """
    from hopper_rt.drivers.replay import ReplayDriver
    from hopper_rt.runtime.pipeline import build_runtime, open_log

    log = read_log(path)
    rf = robot_file
    drv = ReplayDriver(log=log, period_s=period_s, resample=resample)
    log = drv.log
    c = log.columns
    target_col = c.get("target")
    warmup = int(log.meta.get("warmup_ticks", 0) or 0)
    meta = {"replay_of": str(path), "source_meta": {k: v for k, v in log.meta.items()
                                                    if k != "robot_file_text"},
            "driver": "replay", "robot_file_text": rf.text, "warmup_ticks": warmup,
            "period_s": period_s}
    out = Path(out)
    with drv:
        target: Callable[[float], float] | None = None
        if target_col is not None:
            target = LoggedTarget(log.t.tolist(), target_col.tolist())
        writer = open_log(out, meta)  # log.bin and log.csv off-CPU
        try:
            rt = build_runtime(rf, drv, stage=stage, period_s=period_s, sink=writer,
                               realtime=realtime, target=target, warmup_ticks=warmup)
            first = c["phase"][0] if "phase" in c else math.nan
            in_motion = math.isfinite(first) and int(first) in (Phase.TOUCHDOWN, Phase.LIFTOFF,
                                                                Phase.FLIGHT)
            rt.start(Phase(int(first)) if in_motion else None)
            stats = rt.run(ticks=len(log), progress=progress)
        finally:
            writer.close()
    sup = rt.supervisor
    if writer.failed:
        raise HopperError(f"{out}: the replay's log is incomplete ({writer.failed}); its "
                          "commands cannot be compared with the input's")
    new = read_log(out)
    result: dict[str, Any] = {"ticks": stats.ticks, "input_log": str(path),
                              "output_log": str(out / "log.csv")}
    diffs = {}
    for pre, post in (("tau_cmd", "tau_out"),):
        for j in ("hip", "knee"):
            for col in (f"{pre}_{j}", f"{post}_{j}"):
                if col in c:
                    a, b = c[col][: stats.ticks], new.columns[col][: stats.ticks]
                    both = np.isfinite(a) & np.isfinite(b)
                    diffs[col] = float(np.max(np.abs(a[both] - b[both]))) if both.any() else 0.0
    result["max_command_difference"] = max(diffs.values()) if diffs else None
    result["command_difference_by_column"] = diffs
    if diffs:
        # a tick differs where any compared column does (or only one of the two is NaN)
        differs = np.zeros(stats.ticks, dtype=bool)
        for col in diffs:
            a, b = c[col][: stats.ticks], new.columns[col][: stats.ticks]
            differs |= (np.abs(np.nan_to_num(a - b)) > COMMAND_TOLERANCE_NM) | (
                np.isnan(a) != np.isnan(b))
        bad = np.flatnonzero(differs)
        result["differing_ticks"] = int(bad.size)
        result["first_difference_tick"] = int(bad[0]) if bad.size else None
        if bad.size:
            result["first_difference_t"] = float(new.t[bad[0]])
            if "phase" in c and math.isfinite(c["phase"][bad[0]]):
                result["first_difference_phase"] = Phase(int(c["phase"][bad[0]])).name
    result["trips"] = [{"tick": f.tick, "t": f.t_s, "code": f.code.name, "joint": f.joint,
                        "value": f.value, "limit": f.limit} for f in sup.faults]
    result["latched"] = sup.latched
    pre = "tau_out" if "tau_out_hip" in c else "tau_cmd"
    if plot and f"{pre}_hip" in c:
        from hopper_rt.core.plots import plot_replay

        n = stats.ticks
        result["plot"] = str(plot_replay(
            out / "plot.png", new.t[:n],
            logged=np.column_stack((c[f"{pre}_hip"][:n], c[f"{pre}_knee"][:n])),
            replayed=np.column_stack((new.columns[f"{pre}_hip"][:n],
                                      new.columns[f"{pre}_knee"][:n])),
            phase=np.nan_to_num(new.columns["phase"][:n]).astype(int),
            tolerance_nm=COMMAND_TOLERANCE_NM, trips_t=[f.t_s for f in sup.faults[:20]],
            title=f"hopper replay — {Path(path).name}: {pre} logged vs replayed"))
    (out / "summary.json").write_text(json.dumps(result, indent=2))
    return result
