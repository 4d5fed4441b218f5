"""The one pipeline builder, and the summary of a run's log.

Driver -> estimator -> controller -> supervisor -> log; the summary carries the verdict.

Every loop is assembled here (:func:`build_runtime`): ``hopper run`` on every driver, replay,
the bring-up stages, the bench zeroing, the fault matrix, the bench, and the offline studies.
The robot file's estimator, the control period and the stage's limits reach every part from
here: the supervisor's rate limit and damping time, the Kalman filter's step, the simulated
plant's step and the drivers' clock.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from hopper_rt.control.contact import ContactGains
from hopper_rt.control.controller import Controller
from hopper_rt.control.estimator import BallisticEstimator, HeightEstimator
from hopper_rt.core.clock import Clock, FakeClock, MonotonicClock
from hopper_rt.core.metrics import apexes, nrmse
from hopper_rt.core.model import HopperModel
from hopper_rt.core.plots import plot_run
from hopper_rt.drivers.base import Driver
from hopper_rt.logs.store import LOG_COLUMNS, LogSink, LogWriter, read_log
from hopper_rt.runtime.loop import WARMUP_TICKS, Extras, RunStats, Runtime, TickController
from hopper_rt.safety.config import StageLimits
from hopper_rt.safety.supervisor import Supervisor, TripCode, summarize_faults

__all__ = ["build_estimator", "build_runtime", "open_log", "summarize_log", "trip_verdict",
           "Rig", "Peer"]


def build_estimator(kind: str, robot: Any, model: HopperModel, period_s: float = 1e-3,
                    ground_height_m: float = 0.0,
                    contact: ContactGains | None = None) -> HeightEstimator:
    """Build the height estimator named in the controller config (``ballistic``/``kalman``).

    Args:
        kind: ``ballistic`` or ``kalman``.
        robot: the robot (its gravity).
        model: the robot model (the Kalman filter's).
        period_s: the control period.
        ground_height_m: the surface the foot stands on (a trampoline's top; ballistic).
        contact: the switch debounce (the controller config's).

    """
    if kind == "kalman":
        from hopper_rt.control.kalman import KalmanHeightEstimator

        return KalmanHeightEstimator(model, contact=contact, period_s=period_s)
    return BallisticEstimator(robot.gravity_m_s2, ground_height_m, contact=contact)


def build_runtime(rf: Any, driver: Driver, *, stage: str = "ground",
                  limits: StageLimits | None = None, period_s: float = 1e-3,
                  estimator: str | HeightEstimator | None = None,
                  controller: TickController | None = None, model: HopperModel | None = None,
                  supervisor: Supervisor | None = None,
                  sink: LogSink | None = None, clock: Clock | None = None,
                  realtime: bool = False, target: Callable[[float], float] | None = None,
                  truth: Callable[[], tuple[float, float]] | None = None,
                  extras: Extras | None = None, warmup_ticks: int | None = None,
                  handle_signals: bool = False) -> Runtime:
    """Assemble the tick pipeline for ``driver`` from a robot file.

    Args:
        rf: the robot file (robot, controller parameters, safety limits); None when the
            controller, the estimator and the limits are all given (a study's modified robot).
        driver: the driver (opened by the caller).
        stage: whose safety limits (``limits`` overrides them).
        limits: explicit limits (e.g. tightened ones).
        period_s: the control period (every part gets it).
        estimator: ``ballistic``/``kalman``, an estimator, or None for the robot file's.
        controller: a controller (default: the robot file's phase controller).
        model: the controller's model (default: the robot file's).
        supervisor: a supervisor made by the caller (e.g. one a bring-up pattern tightens);
            default: one with ``limits`` or the stage's.
        sink: where the rows go (:func:`open_log`, a :class:`~hopper_rt.logs.store.MemoryLog`).
        clock: time source (default: the machine's in real time, a fake one otherwise).
        realtime: keep to the deadlines (False: as fast as possible).
        target: apex target as a function of time.
        truth: the plant's rail state, when the driver cannot give it.
        extras: more channels per row.
        warmup_ticks: ticks at zero torque first (default: :data:`WARMUP_TICKS` in real time
            on the machine's clock, none on a fake clock).
        handle_signals: SIGINT/SIGTERM/SIGHUP stop the loop cleanly (commands on hardware).

    """
    if rf is None and (controller is None or not isinstance(estimator, HeightEstimator)
                       or (limits is None and supervisor is None)):
        raise ValueError("build_runtime without a robot file needs the controller, the "
                         "estimator and the limits")
    if isinstance(estimator, HeightEstimator):
        est = estimator
    else:
        model = model or HopperModel(rf.robot)
        est = build_estimator(estimator or rf.controller.estimator, rf.robot, model, period_s,
                              contact=rf.controller.contact)
    if controller is None:
        ctl: TickController = Controller(model or HopperModel(rf.robot), rf.controller)
    else:
        ctl = controller
    sup = supervisor if supervisor is not None else Supervisor(
        limits if limits is not None else rf.safety.stage(stage), period_s=period_s)
    if clock is None:
        clock = MonotonicClock() if realtime else FakeClock()
    if warmup_ticks is None:
        warmup_ticks = WARMUP_TICKS if realtime and not isinstance(clock, FakeClock) else 0
    return Runtime(driver, ctl, est, sup, sink, clock=clock, period_s=period_s,
                   realtime=realtime, target=target, truth=truth, extras=extras,
                   warmup_ticks=warmup_ticks, handle_signals=handle_signals)


def open_log(folder: str | Path, meta: dict[str, Any], *, extras: Extras | None = None,
             csv: bool = True, background: bool = True) -> LogWriter:
    """Open a log folder for a runtime: its columns (and the extras'), trip dumps by the writer."""
    columns = LOG_COLUMNS + (extras.columns if extras is not None else [])
    return LogWriter(folder, columns, meta, background=background, csv=csv, trip_dumps=True)


class Peer(Protocol):
    """A rehearsal's stand-in for the rig (the emulated PLC, the simulated servos)."""

    def stop(self) -> None:
        """Stop serving."""
        ...


@dataclass
class Rig:
    """A driver and what it needs around it.

    The plant's true state (rehearsals) and the rehearsal peers, stopped with it.
    """

    driver: Driver
    truth: Callable[[], tuple[float, float]] | None = None
    peers: list[Peer] = field(default_factory=list)

    def close(self) -> None:
        """Close the driver (zero torque, disable), then stop the peers. Idempotent."""
        try:
            self.driver.close()
        finally:
            for p in self.peers:
                p.stop()
            self.peers = []


def trip_verdict(supervisor: Supervisor, *, floor: dict[str, Any] | None = None,
                 simulated: bool = False) -> str:
    """One line naming the first fault by its cause, the later ones collapsed by code.

    Args:
        supervisor: the run's supervisor.
        floor: the machine's floor (:func:`hopper_rt.runtime.bench.machine_floor`), for a
            timing trip.
        simulated: the rig was simulated (a timing trip there is the machine's, not the
            rig's: ``--fast`` runs it without deadlines).

    """
    first = supervisor.first_fault
    if first is None:
        return "ok: no safety trip"
    text = f"TRIPPED at t={first.t_s:.3f} s (tick {first.tick}): {first.describe()}"
    if first.code == TripCode.OVERRUN:
        if floor is not None:
            text += f"; this machine's floor: {floor['text']}"
        if simulated:
            text += "; try --fast for simulation"
    later = summarize_faults(supervisor.faults[1:])
    if later:
        text += "; then " + ", ".join(f"{code} x{n}" for code, n in later.items())
    return text


def summarize_log(folder: Path, stats: RunStats | None, supervisor: Supervisor | None,
                  *, floor: dict[str, Any] | None = None, simulated: bool = False,
                  plot: bool = True) -> dict[str, Any]:
    """Summary of a runtime log: apexes, NRMSE, timing, safety and the verdict.

    Apexes and NRMSE are taken from before the first trip only (after it the leg collapses at
    zero torque).
    """
    log = read_log(folder)
    c = log.columns
    y = log.q[:, 0] if log.has_rail else c["y_est"]
    first = supervisor.first_fault if supervisor is not None else None
    n = len(log)
    latched = c["safety_latched"] > 0.5
    if first is not None and latched.any():
        n = int(np.argmax(latched))  # the rows before the trip
    at, ah, ad = apexes(log.t[:n], y[:n], c["contact"][:n], c["target"][:n])
    out: dict[str, Any] = {
        "apex_heights": [round(float(h), 4) for h in ah],
        "apex_source": "rail" if log.has_rail else "estimator",
        "nrmse": None if len(ah) < 3 else round(nrmse(ad[2:], ah[2:]), 5),
        "ticks": len(log),
        "log": str(folder / "log.csv") if (folder / "log.csv").exists() else str(folder),
        "plot": str(folder / "plot.png"),
    }
    if first is not None:
        out["apexes_until_t"] = round(float(log.t[n - 1]), 4) if n else None
    if stats is not None:
        out.update(stats.timing())
        out["realtime"] = stats.realtime
        out["interrupted"] = stats.interrupted
        out["stop_signal"] = stats.stop_signal
        out["zero_torque_written"] = stats.zero_torque_written
        out["warmup_ticks"] = stats.warmup_ticks
        out["log_error"] = stats.log_error
        out["tick"] = stats.tick
    if supervisor is not None:
        out["safety"] = {
            "latched": supervisor.latched,
            "first_fault": first.as_dict() if first is not None else None,
            "fault_counts": summarize_faults(supervisor.faults),
            "faults": [f.as_dict() for f in supervisor.faults[:20]],
            "clamps": dict(supervisor.clamp_counts),
        }
        out["verdict"] = trip_verdict(supervisor, floor=floor, simulated=simulated)
    if floor is not None:
        out["machine_floor"] = floor
    q = np.column_stack((log.q[:, 0], c["q_hip"], c["q_knee"]))
    try:
        if plot:
            plot_run(folder / "plot.png", log.t, height=log.q[:, 0] if log.has_rail else None,
                     height_est=c["y_est"], target=c["target"], q=q,
                     tau_cmd=np.column_stack((c["tau_cmd_hip"], c["tau_cmd_knee"])),
                     tau_out=np.column_stack((c["tau_out_hip"], c["tau_out_knee"])),
                     phase=np.nan_to_num(c["phase"]).astype(int), apex_t=at, apex_h=ah,
                     title=f"hopper run — {folder.name}")
        (folder / "summary.json").write_text(json.dumps(out, indent=2, default=_json_default))
    except OSError as err:  # a full disk: the summary still reaches the terminal
        out["log_error"] = "; ".join(filter(None, (out.get("log_error"), f"plot/summary: {err}")))
    return out


def _json_default(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return str(x)
