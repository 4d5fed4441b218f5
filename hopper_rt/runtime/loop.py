"""The fixed-rate runtime: driver read -> estimator -> controller -> safety -> driver write -> log.

Every loop of hopper_rt runs through :class:`Runtime`: ``hopper run`` on every driver, replay,
the bring-up stages, the bench zeroing and sign test, the fault matrix, the bench timing, and
the offline studies (on a :class:`FakeClock`, as fast as possible). So every check of the
supervisor runs everywhere; :mod:`hopper_rt.runtime.pipeline` assembles the parts.

One tick per control period on absolute deadlines of a monotonic clock (``next += period``, no
drift). The loop busy-waits to each deadline (or, with ``wait="sleep"``, sleeps until shortly
before it and then spins). A tick that ends after the next deadline is an overrun: it is
counted and the loop resynchronises to the next future slot of the grid (it never bursts to
catch up); the logged ``t`` is the tick's slot, so a missed slot shows as a gap. A tick that
starts more than the stall limit after the previous one trips the supervisor on that tick. In
real time the first ``warmup_ticks`` run the whole pipeline at zero torque (the supervisor
holds, overruns are not counted: a process's first ticks run cold), then the controller starts
afresh.
A failed driver write trips the supervisor on the same tick. SIGINT, SIGTERM and SIGHUP (with
``handle_signals``) end the loop like its end: zero torque is written, the caller then closes
the driver (disable) and the log.

Python hazards and what is done about them:

- garbage collection: ``gc.collect(); gc.freeze(); gc.disable()`` for the duration of the loop
  (as fast as possible, without the collection, whose 0.1-0.2 s were half a 20 s replay);
- per-tick allocation: measurements, estimates, commands and the log ring are preallocated and
  filled in place; what a tick still creates are short-lived float tuples and lists (the
  controller's and the supervisor's scalar algebra), freed by reference counting as the tick
  ends, with the garbage collector off: cheaper than numpy's per-element access (measured: the
  supervisor went from 10 to 5.5 us);
- timing: ``compute_us`` in the log is estimator + controller + safety of that tick; the run
  statistics add the log write of the tick; ``driver_us`` is read + write (for the simulated rig
  the write includes the physics step, which on the rig is the PLC's job);
- threads: none in the loop's process (the log writer is a process of its own);
- scheduling: CPU affinity, locked memory and (with ``--rt``) SCHED_FIFO when the OS permits;
  the run summary says which were in force.

The clock is injected, so tests use :class:`FakeClock` and never sleep.

As fast as possible on a fake clock, a replay and a run on the simulated rig go in blocks of
ticks, each block one C++ call of the fused tick with the driver's read and write (and, on the
simulated rig, the simulator's compiled step) inside it: the same rows and state as tick by
tick (:meth:`Runtime._blocks` says when; :attr:`RunStats.blocks` which ran).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import math
import os
import signal
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from hopper_rt.control.controller import Phase
from hopper_rt.control.estimator import HeightEstimator, LegKinematics
from hopper_rt.core.clock import Clock, FakeClock, MonotonicClock
from hopper_rt.core.sim import Simulator
from hopper_rt.core.types import Command, Measurement
from hopper_rt.drivers.base import Driver
from hopper_rt.drivers.replay import ReplayDriver
from hopper_rt.drivers.sim import PlantChannels, SimDriver
from hopper_rt.logs.store import LOG_COLUMNS, LogSink
from hopper_rt.runtime.tick import fused_tick, replaced_methods
from hopper_rt.safety.supervisor import Supervisor

__all__ = ["Clock", "MonotonicClock", "FakeClock", "Runtime", "RunStats", "LOG_COLUMNS",
           "TickController", "Extras", "WARMUP_TICKS", "next_slot", "realtime_setup",
           "rt_throttled"]

WARMUP_TICKS = 20
"""Ticks at zero torque before the controller starts, in real time (a process's first ticks
take ~1.3 ms: Python's specialising interpreter and the first Pinocchio calls warm up)."""

STOP_SIGNALS = ("SIGINT", "SIGTERM", "SIGHUP")
"""Signals that end a run like its end (zero torque, disable, log closed, summary)."""


class TickController(Protocol):
    """What the runtime needs of a controller.

    The phase controller of chapter 4, the bring-up position pattern, the bench zeroing's
    torque program.

    Attributes:
        state: has ``phase`` (a :class:`~hopper_rt.control.controller.Phase`) and
            ``target_m`` (logged).

    """

    state: Any

    def kinematics(self, q: np.ndarray, dq: np.ndarray) -> LegKinematics:
        """Return this tick's leg kinematics (also fed to the estimator)."""
        ...

    def update(self, t_s: float, q: np.ndarray, dq: np.ndarray, contact: bool,
               est: Any, kin: LegKinematics | None = None) -> np.ndarray:
        """Return the hip and knee torque commands [N m]."""
        ...

    def force_safe(self, t_s: float) -> None:
        """Zero torque from now on (the supervisor latched)."""
        ...

    def reset(self, phase: Phase, t_s: float = 0.0) -> None:
        """Start in ``phase``."""
        ...


class Extras(Protocol):
    """More channels for each log row, read after the tick's write.

    E.g. the simulated plant's applied torque and ground force, a bring-up stage's step.
    """

    columns: list[str]

    def values(self) -> Sequence[float]:
        """Return this tick's values, in :attr:`columns` order."""
        ...


LOG_CHECK_TICKS = 1000
"""The loop asks the log writer whether it still records this often (a system call)."""


@dataclass
class RunStats:
    """What a run measured."""

    ticks: int = 0
    overruns: int = 0
    lateness_us: np.ndarray = field(default_factory=lambda: np.zeros(0))
    compute_us: np.ndarray = field(default_factory=lambda: np.zeros(0))
    driver_us: np.ndarray = field(default_factory=lambda: np.zeros(0))
    interrupted: bool = False
    realtime: dict[str, bool] = field(default_factory=dict)
    error: str = ""
    log_error: str = ""
    """Why the log stopped recording during the run (disk full, writer gone); the run goes on."""
    warmup_ticks: int = 0
    """The first ticks, at zero torque before the controller started (real time)."""
    warmup_overruns: int = 0
    """Slots missed during the warm-up (not counted as overruns)."""
    tick: str = ""
    """Which tick ran: ``C++`` (the fused tick, :mod:`hopper_rt.runtime.tick`) or
    ``Python (why)``."""
    slots: int = 0
    """Control periods the run spanned (ticks plus missed slots)."""
    stop_signal: str = ""
    """The signal that stopped the run ("" if none)."""
    zero_torque_written: bool = False
    """The final zero-torque command reached the driver."""
    blocks: str = ""
    """The loop in blocks of ticks that ran (``replay``, ``sim``; "": tick by tick; see
    :meth:`Runtime._blocks`)."""

    def timing(self) -> dict[str, float]:
        """Percentiles of the tick timing [us]."""
        c = self.compute_us[: self.ticks]
        late = self.lateness_us[: self.ticks]
        if c.size == 0:
            return {}
        return {
            "tick_compute_p50_us": round(float(np.percentile(c, 50)), 2),
            "tick_compute_p99_us": round(float(np.percentile(c, 99)), 2),
            "tick_compute_p999_us": round(float(np.percentile(c, 99.9)), 2),
            "tick_compute_max_us": round(float(np.max(c)), 2),
            "lateness_p50_us": round(float(np.percentile(late, 50)), 2),
            "lateness_p99_us": round(float(np.percentile(late, 99)), 2),
            "driver_p50_us": round(float(np.percentile(self.driver_us[: self.ticks], 50)), 2),
            "missed_deadlines": int(self.overruns),
            "missed_per_10k": round(1e4 * self.overruns / max(self.ticks + self.overruns, 1), 3),
        }


def next_slot(deadline_ns: int, now_ns: int, period_ns: int) -> tuple[int, int]:
    """Return the next deadline on the grid still ahead of ``now_ns`` and the slots missed.

    An overrun resynchronises; it never bursts.
    """
    nxt = deadline_ns + period_ns
    if now_ns <= nxt:
        return nxt, 0
    missed = (now_ns - nxt) // period_ns + 1
    return nxt + missed * period_ns, int(missed)


def rt_throttled() -> bool:
    """Tell whether Linux caps real-time tasks (``sched_rt_runtime_us`` < period).

    A SCHED_FIFO loop that busy-waits would be stopped for the rest of every second (50 ms of
    1 s by default).
    """
    try:
        runtime = int(open("/proc/sys/kernel/sched_rt_runtime_us").read())  # noqa: SIM115
        period = int(open("/proc/sys/kernel/sched_rt_period_us").read())  # noqa: SIM115
    except (OSError, ValueError):
        return False
    return 0 <= runtime < period


def realtime_setup(rt_priority: int | None = None, cpu: int | None = None) -> dict[str, bool]:
    """Apply what the OS permits; returns which measures are in force.

    Args:
        rt_priority: SCHED_FIFO priority (None: leave the scheduler alone).
        cpu: pin the process to this CPU (None: the last one, when there are several).

    """
    state = {"sched_fifo": False, "cpu_affinity": False, "mlockall": False, "gc_frozen": True}
    try:
        cpus = sorted(os.sched_getaffinity(0))
        target = cpu if cpu is not None else cpus[-1]
        if len(cpus) > 1 or cpu is not None:
            os.sched_setaffinity(0, {target})
            state["cpu_affinity"] = True
    except (AttributeError, OSError):
        pass
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        mcl_current, mcl_future = 1, 2
        state["mlockall"] = libc.mlockall(mcl_current | mcl_future) == 0
    except OSError:
        pass
    if rt_priority is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt_priority))
            state["sched_fifo"] = True
        except (AttributeError, OSError, PermissionError):
            pass
    return state


class Runtime:
    """The tick pipeline.

    Args:
        driver: an opened driver.
        controller: the controller.
        estimator: the height estimator.
        supervisor: the safety supervisor.
        writer: where the rows go (:data:`LOG_COLUMNS`, then the extras' columns), or None.
        clock: time source (default :class:`MonotonicClock`); also the driver's.
        period_s: control period.
        realtime: wait for each deadline (False: as fast as possible, e.g. replay).
        target: apex target as a function of time (default: the controller's).
        truth: (q_rail, dq_rail) of the plant at the tick's read, for logs of simulated runs
            (default: the driver's :meth:`~hopper_rt.drivers.base.Driver.truth`).
        extras: more channels per row.
        warmup_ticks: ticks at zero torque before the controller starts (overruns are not
            counted during them); a replay of a run repeats that run's warm-up.
        handle_signals: SIGINT, SIGTERM and SIGHUP stop the loop cleanly (the main thread
            only; the previous handlers are restored after the run).

    The estimator, the controller and the supervisor run as one C++ call a tick when they
    have compiled twins (:func:`~hopper_rt.runtime.tick.fused_tick`; :attr:`tick` says which
    path runs); their Python objects keep the state between runs either way.

    """

    def __init__(self, driver: Driver, controller: TickController, estimator: HeightEstimator,
                 supervisor: Supervisor, writer: LogSink | None = None,
                 clock: Clock | None = None, period_s: float = 1e-3, realtime: bool = True,
                 target: Callable[[float], float] | None = None,
                 truth: Callable[[], tuple[float, float]] | None = None,
                 extras: Extras | None = None, warmup_ticks: int = 0,
                 handle_signals: bool = False) -> None:
        self.driver = driver
        self.controller = controller
        self.estimator = estimator
        self.supervisor = supervisor
        self.writer = writer
        self.clock = clock or MonotonicClock()
        self.period_ns = int(round(period_s * 1e9))
        self.period_s = period_s
        self.realtime = realtime
        self.target = target
        self.truth = truth or driver.truth
        self.extras = extras
        self.warmup_ticks = warmup_ticks
        self.handle_signals = handle_signals
        self.command = Command()
        self.stop_requested = False
        self.stop_signal = ""
        self.start_phase: Phase | None = None
        self._warmed = warmup_ticks == 0
        self.fused, why = fused_tick(controller, estimator, supervisor)
        self.tick = "C++" if self.fused is not None else f"Python ({why})"
        """Which tick runs: ``C++`` (fused) or ``Python (why)``."""
        if writer is not None:
            want = LOG_COLUMNS + (extras.columns if extras is not None else [])
            if writer.columns != want:
                raise ValueError("the runtime's log must have LOG_COLUMNS and then the extras' "
                                 f"columns, not {writer.columns}")

    def start(self, phase: Phase | None = None, height_m: float | None = None) -> Measurement:
        """Read a first measurement and start the estimator and the controller from it.

        Args:
            phase: the controller's first phase (default: lift-off on the ground, else flight).
            height_m: the estimator's start height (default: the plant's true rail height, or
                the hip height the joint angles give with the foot on the ground).

        """
        drv, ctl = self.driver, self.controller
        drv.use_clock(self.clock)
        m = drv.read()
        if height_m is None:
            rail = self.truth()[0]
            if math.isfinite(rail):
                height_m = rail
            else:
                height_m = ctl.kinematics(m.q, m.dq).height_m
        self.estimator.reset(float(height_m), m.contact)
        self.start_phase = phase if phase is not None else (
            Phase.LIFTOFF if m.contact else Phase.FLIGHT)
        ctl.reset(self.start_phase, m.t_s)
        drv.reset_sequence()
        return m

    def _on_signal(self, signum: int, _frame: object) -> None:
        self.stop_requested = True
        self.stop_signal = signal.Signals(signum).name

    def run(self, duration_s: float | None = None, ticks: int | None = None,
            progress: Callable[[float], None] | None = None,
            rt: dict[str, bool] | None = None,
            until: Callable[[], bool] | None = None) -> RunStats:
        """Run until ``duration_s``/``ticks``, ``until()`` or :attr:`stop_requested`."""
        if ticks is None:
            ticks = int(round((duration_s or 0.0) * 1e9 / self.period_ns))
        fused = self.fused
        if fused is not None:  # asked again: a method may have been replaced since
            why = replaced_methods(self.controller, self.estimator, self.supervisor)
            fused = None if why else fused
            self.tick = f"Python ({why})" if why else "C++"
        stats = RunStats(lateness_us=np.zeros(ticks), compute_us=np.zeros(ticks),
                         driver_us=np.zeros(ticks), realtime=dict(rt or {}), tick=self.tick)
        w = self.writer
        extras = self.extras
        ctl, est, sup, drv = self.controller, self.estimator, self.supervisor, self.driver
        cmd = self.command
        clock = self.clock
        drv.use_clock(clock)
        truth = self.truth
        period = self.period_ns
        realtime = self.realtime
        virtual = clock.virtual  # as fast as possible on a fake clock: one period a tick
        warmup = 0 if self._warmed else self.warmup_ticks  # once, on the first run
        stats.warmup_ticks = min(warmup, ticks)
        every = max(1, ticks // 100)
        previous = self._install_signals()
        if realtime:  # a full collection first (0.1-0.2 s with scipy loaded): deadlines follow
            gc.collect()
        gc.freeze()
        gc_was_enabled = gc.isenabled()
        gc.disable()
        drv.arm()
        drv.reset_sequence()
        if warmup:
            sup.hold()
        if fused is not None:
            fused.load()
            fused_tick, result = fused.tick, fused.result
            sup_core, ctl_core = fused.supervisor_core, fused.controller_core
            load_setpoints = fused.load_setpoints
        next_deadline = clock.now_ns()
        prev_t0 = next_deadline
        k = 0
        slot = 0
        last_overrun = False
        t_start = float(drv.measurement.t_s)
        stopped = False  # by until()
        try:
            blocks = stats.blocks = self._blocks(until) if fused is not None else ""
            if blocks:
                k, stopped = self._run_blocks(ticks, warmup, stats, progress, every, t_start,
                                              until)
                slot = k
                if k:
                    clock.sleep_until(next_deadline + (k - 1) * period)  # as tick by tick
                    next_deadline += k * period
            while k < ticks and not (self.stop_requested or stopped):
                if realtime or virtual:
                    clock.sleep_until(next_deadline)
                t0 = clock.now_ns()
                lateness = t0 - next_deadline if realtime else 0
                stall = (t0 - prev_t0 - period) * 1e-9 if realtime and k > warmup else 0.0
                prev_t0 = t0
                try:
                    meas = drv.read()
                except Exception as err:  # noqa: BLE001 - any driver failure trips the latch
                    meas = drv.measurement
                    meas.fault = f"read failed: {err}"
                rail, drail = truth()
                t1 = clock.now_ns()
                warming = k < warmup
                if fused is not None:
                    if self.target is not None:
                        ctl.state.target_m = self.target(meas.t_s)  # it may move set-points
                        load_setpoints(ctl)
                    fused_tick(meas, drv.last_gap, drv.repeats, drv.went_back,
                               last_overrun and not warming, lateness * 1e-9,
                               stall if stall > 0 else 0.0)
                    (o0, o1, c0, c1, phase, y, dy, var_y, target_m, latched, code, var_dy,
                     friction, _) = result.tolist()
                    if latched and not sup.latched:
                        fused.store()  # the trip: the Python parts see it at once
                else:
                    kin = ctl.kinematics(meas.q, meas.dq)
                    e = est.update(meas.t_s, meas.contact, kin)
                    if self.target is not None:
                        ctl.state.target_m = self.target(meas.t_s)
                    if sup.latched and ctl.state.phase != Phase.SAFE:
                        ctl.force_safe(meas.t_s)
                    tau = ctl.update(meas.t_s, meas.q, meas.dq, meas.contact, e, kin)
                    out = sup.check(meas, tau, missed_frames=drv.last_gap,
                                    stale_ticks=drv.repeats, out_of_order=drv.went_back,
                                    overrun=last_overrun and not warming,
                                    lateness_s=lateness * 1e-9,
                                    stall_s=stall if stall > 0 else 0.0)
                    o0, o1, c0, c1 = out[0], out[1], tau[0], tau[1]
                    phase, target_m = int(ctl.state.phase), ctl.state.target_m
                    y, dy, var_y, var_dy, friction = (e.y_m, e.dy_m_s, e.var_y, e.var_dy,
                                                      e.rail_friction_n_s_m)
                    latched = 1.0 if sup.latched else 0.0
                    ff = sup.first_fault
                    code = int(ff.code) if ff is not None else 0
                cmd.tau_nm[0] = o0
                cmd.tau_nm[1] = o1
                t2 = clock.now_ns()
                try:
                    drv.write(cmd)
                except Exception as err:  # noqa: BLE001 - a failed write trips on this tick
                    meas.fault = f"write failed: {err}"
                    if fused is not None:
                        sup_core.report_driver_fault(meas.fault, meas.t_s)
                        fused.store()
                    else:
                        sup.report_driver_fault(meas.fault, meas.t_s)
                    o0 = o1 = 0.0  # this tick's row: what the trip made of it
                    latched = 1.0
                    ff = sup.first_fault
                    code = int(ff.code) if ff is not None else 0
                    stats.error = meas.fault
                    cmd.tau_nm[:] = 0.0  # and zero torque is tried at once
                    try:
                        drv.write(cmd)
                    except Exception:  # noqa: BLE001, S110 - it has tripped already
                        pass
                t3 = clock.now_ns()
                if w is not None:
                    # one row in LOG_COLUMNS order, written with a single slice assignment
                    q, dq, tm = meas.q, meas.dq, meas.tau_nm
                    row = w.row()
                    row[:28] = (
                        t_start + slot * period * 1e-9, meas.t_s, rail, q[0], q[1], drail,
                        dq[0], dq[1], tm[0], tm[1], c0, c1,
                        1.0 if meas.contact else 0.0, o0, o1, phase, y, dy, var_y, target_m,
                        latched, code, meas.seq, lateness * 1e-3, (t2 - t1) * 1e-3,
                        (t1 - t0 + t3 - t2) * 1e-3, var_dy, friction)
                    if extras is not None:
                        row[28:] = extras.values()
                    w.commit()
                    if k % LOG_CHECK_TICKS == 0 and not stats.log_error:
                        stats.log_error = w.failure()
                t4 = clock.now_ns()
                compute = (t2 - t1) + (t4 - t3)
                stats.lateness_us[k] = lateness * 1e-3
                stats.compute_us[k] = compute * 1e-3
                stats.driver_us[k] = (t1 - t0 + t3 - t2) * 1e-3
                k += 1
                slot += 1
                if warmup and k == warmup:  # warm: the controller starts now
                    self._warmed = True
                    if fused is not None:
                        sup_core.enable()
                        if self.start_phase is not None and not sup.latched:
                            ctl_core.reset(int(self.start_phase), meas.t_s)
                    else:
                        sup.enable()
                        if self.start_phase is not None and not sup.latched:
                            ctl.reset(self.start_phase, meas.t_s)
                last_overrun = False
                if not realtime:
                    next_deadline += period
                else:
                    next_deadline, missed = next_slot(next_deadline, clock.now_ns(), period)
                    if missed:
                        slot += missed
                        if k > warmup:
                            stats.overruns += missed
                            last_overrun = True
                        else:
                            stats.warmup_overruns += missed
                if progress is not None and k % every == 0:
                    progress(k / ticks)
                if until is not None and until():
                    break
        finally:
            if fused is not None:
                fused.store()
            # zero torque out, whatever happened
            cmd.tau_nm[:] = 0.0
            try:
                drv.write(cmd)
                stats.zero_torque_written = True
            except Exception as err:  # noqa: BLE001 - the driver may be the thing that broke
                stats.error = f"zero-torque write failed: {err}"
            finally:
                if w is not None:
                    w.flush()
                    stats.log_error = stats.log_error or w.failure()
                if gc_was_enabled:
                    gc.enable()
                gc.unfreeze()
                self._restore_signals(previous)
        stats.ticks = k
        stats.slots = slot
        stats.interrupted = self.stop_requested
        stats.stop_signal = self.stop_signal
        return stats

    def _blocks(self, until: Callable[[], bool] | None) -> str:
        """Which loop in blocks of ticks :meth:`run` may take ("" : tick by tick).

        As fast as possible on a fake clock, with a target that is a function of the time alone
        and no driver calibration, and nothing else called per tick but the parts themselves:

        - ``replay``: a replay driver's rows (``TickCore.replay``), with no stop condition, no
          extras and the driver's own truth;
        - ``sim``: the simulated rig (``TickCore.simulate`` over the simulator's compiled step,
          when :meth:`~hopper_rt.core.sim.Simulator.block_ready`), with the driver's truth or a
          study's :class:`~hopper_rt.drivers.sim.PlantChannels` as truth and extras, and a stop
          condition that only a trip or a period on the simulator's Python path can make true
          (``until.after_python_steps``; e.g. a study's knee-contact stop).
        """
        drv, w, ex = self.driver, self.writer, self.extras
        if (self.realtime or not self.clock.virtual or drv.calibration is not None
                or not (self.target is None or getattr(self.target, "pure_of_time", False))):
            return ""
        if (type(drv) is ReplayDriver and ex is None and until is None
                and self.truth == drv.truth and (w is None or w.columns == LOG_COLUMNS)):
            return "replay"
        if type(drv) is SimDriver and type(drv.sim) is Simulator and not drv.sim.block_ready():
            channels = (type(ex) is PlantChannels and ex.plant is drv.sim
                        and self.truth == ex.truth)
            own = ex is None and self.truth == drv.truth
            columns = LOG_COLUMNS + (ex.columns if channels and ex is not None else [])
            if ((channels or own) and (w is None or w.columns == columns)
                    and (until is None or getattr(until, "after_python_steps", False))):
                return "sim"
        return ""

    def _run_blocks(self, ticks: int, warmup: int, stats: RunStats,
                    progress: Callable[[float], None] | None, every: int, t_start: float,
                    until: Callable[[], bool] | None) -> tuple[int, bool]:
        """:meth:`run`'s loop in blocks of ticks, each one C++ call (see :meth:`_blocks`).

        Over the replay driver's rows or the simulated rig, whichever the driver is. The same
        reads, ticks, writes, log rows, progress, warm-up, trip hand-over and stop condition as
        the loop tick by tick (tests/test_tick_fused.py and tests/test_sim_blocks.py compare
        both); returns the ticks run and whether ``until()`` stopped the run.
        """
        drv = self.driver
        assert self.fused is not None
        fused, w, sup = self.fused, self.writer, self.supervisor
        core = fused.core
        width = len(w.columns) if w is not None else len(LOG_COLUMNS) + (
            len(self.extras.columns) if self.extras is not None else 0)
        block = np.empty((min(max(ticks, 1), LOG_CHECK_TICKS), width))
        seq: dict[str, Any] = {"last_seq": drv._last_seq, "repeats": drv.repeats,
                               "missed_frames": drv.missed_frames,
                               "out_of_order": drv.out_of_order}
        replay = drv if isinstance(drv, ReplayDriver) else None
        sim = drv if isinstance(drv, SimDriver) else None
        if replay is not None:
            rows, commands = replay._rows, replay.commands
            nrows = len(rows)
            no_targets = np.empty(0)
            seq.update(i=replay.i, estop=bool(drv.measurement.estop))
        else:
            assert sim is not None and isinstance(sim.sim, Simulator)
            plant = sim.sim.plant_period()
        commit_rows = getattr(w, "commit_rows", None)
        m = drv.measurement
        k = 0
        stopped = False
        raised: BaseException | None = None
        while k < ticks and not (self.stop_requested or stopped):
            # blocks end where the tick-by-tick loop reports progress, checks the log and
            # ends the warm-up
            n = min(ticks - k, every - k % every, LOG_CHECK_TICKS - k % LOG_CHECK_TICKS)
            if k < warmup:
                n = min(n, warmup - k)
            check_log = k % LOG_CHECK_TICKS == 0
            if replay is not None:
                targets = no_targets
                if self.target is not None:
                    i0 = replay.i
                    ts = rows[i0:i0 + n, 0].tolist()
                    ts += [float(rows[nrows - 1, 0])] * (n - len(ts))
                    values = getattr(self.target, "values", None)
                    targets = (values(ts) if values is not None
                               else np.array([self.target(t) for t in ts]))
                done = core.replay(rows, commands, targets, block, n, k, self.period_ns,
                                   t_start, seq)
                replay.i = seq["i"]
            else:
                try:
                    done = core.simulate(plant, self.target, until, block, n, k,
                                         self.period_ns, t_start, seq)
                except BaseException as err:  # (re-raised below, once its rows are kept)
                    done, raised = core.done, err
                stopped = core.stopped
            drv._last_seq, drv.repeats = seq["last_seq"], seq["repeats"]
            drv.missed_frames, drv.out_of_order = seq["missed_frames"], seq["out_of_order"]
            drv.last_gap, drv.went_back = seq["last_gap"], seq["went_back"]
            if done:
                last = block[done - 1].tolist()
                m.t_s, m.seq, m.q_rail_m, m.contact, m.fault = (last[1], int(last[22]), last[2],
                                                               last[12] > 0.5, "")
                m.q[0], m.q[1], m.dq[0], m.dq[1] = last[3], last[4], last[6], last[7]
                m.tau_nm[0], m.tau_nm[1] = last[8], last[9]
                if sim is not None:
                    m.q_rail_m = math.nan
                    sim._truth = (last[2], last[5])
                if w is not None:
                    if commit_rows is not None:
                        commit_rows(block[:done])
                    else:
                        for r in block[:done]:
                            w.row()[:] = r
                            w.commit()
                    if check_log and not stats.log_error:
                        stats.log_error = w.failure()
            k += done
            if raised is not None:  # a Python error inside the block (the target, until()...)
                raise raised
            if core.failed:  # where the Python estimator raises: its error
                core.raise_estimator_error(core.failed)
            if sim is not None and core.write_error:
                m.fault = stats.error = core.write_error
            if sup.latched != bool(fused.result[9]):
                fused.store()  # the trip: the Python parts see it at once
            if warmup and k == warmup:  # warm: the controller starts now
                self._warmed = True
                fused.supervisor_core.enable()
                if self.start_phase is not None and not sup.latched:
                    fused.controller_core.reset(int(self.start_phase), m.t_s)
            if progress is not None and k % every == 0:
                progress(k / ticks)
            if until is not None and not stopped and until():
                stopped = True
        return k, stopped

    def _install_signals(self) -> dict[int, Any]:
        previous: dict[int, Any] = {}
        if not self.handle_signals or threading.current_thread() is not threading.main_thread():
            return previous
        for name in STOP_SIGNALS:
            sig = getattr(signal, name, None)
            if sig is not None:
                previous[sig] = signal.signal(sig, self._on_signal)
        return previous

    @staticmethod
    def _restore_signals(previous: dict[int, Any]) -> None:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
