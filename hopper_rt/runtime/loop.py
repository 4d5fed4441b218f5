"""The fixed-rate runtime: driver read -> estimator -> controller -> safety -> driver write -> log.

One tick per control period on absolute deadlines of a monotonic clock (``next += period``, no
drift). The loop busy-waits to each deadline (or, with ``wait="sleep"``, sleeps until shortly
before it and then spins). A tick that ends after the next deadline is an overrun: it is
counted and the loop resynchronises to the next future slot of the grid (it never bursts to
catch up). Start lateness and compute time of every tick go into the log.

Python hazards and what is done about them:

- garbage collection: ``gc.collect(); gc.freeze(); gc.disable()`` for the duration of the loop;
- per-tick allocation: measurements, estimates, commands and the log ring are preallocated and
  filled in place; what a tick still creates are short-lived float tuples and lists (the
  controller's and the supervisor's scalar algebra), freed by reference counting as the tick
  ends, with the garbage collector off: cheaper than numpy's per-element access (measured: the
  supervisor went from 10 to 5.5 us);
- timing: ``compute_us`` in the log is estimator + controller + safety of that tick; the run
  statistics add the log write of the tick; ``driver_us`` is read + write (for the simulated rig
  the write includes the physics step, which on the rig is the PLC's job);
- threads: none in the loop's process (the log writer formats its block in the tick that fills
  it, every 100 ms, and its cost is measured by ``hopper bench``);
- scheduling: CPU affinity, locked memory and (with ``--rt``) SCHED_FIFO when the OS permits;
  the run summary says which were in force.

The clock is injected, so tests use :class:`FakeClock` and never sleep.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from hopper_rt.control.controller import Controller, Phase
from hopper_rt.control.estimator import HeightEstimator
from hopper_rt.core.types import Command
from hopper_rt.logs.store import LogWriter

__all__ = ["Clock", "MonotonicClock", "FakeClock", "Runtime", "RunStats", "LOG_COLUMNS",
           "next_slot", "realtime_setup", "rt_throttled"]


class Clock(Protocol):
    """Time source of the loop (nanoseconds, monotonic)."""

    def now_ns(self) -> int:
        """Current time [ns]."""
        ...

    def sleep_until(self, deadline_ns: int) -> None:
        """Return at (or just after) ``deadline_ns``."""
        ...


class MonotonicClock:
    """``time.perf_counter_ns``; waits by spinning, or by sleeping and then spinning.

    Args:
        wait: ``"spin"`` busy-waits to every deadline: the loop's CPU never goes idle. On this
            2-core VM that halves the compute tail and removes most missed deadlines (a vCPU
            that halts between ticks wakes up late and runs the next tick cold; ``hopper bench``
            measures both). It costs one core at 100 %, which the loop owns anyway (pinned).
            ``"sleep"`` sleeps to ``spin_ns`` before the deadline, then spins (saves the core).
        spin_ns: with ``wait="sleep"``, spin this long before the deadline (OS sleep jitter).
    """

    def __init__(self, wait: str = "spin", spin_ns: int = 200_000) -> None:
        if wait not in ("spin", "sleep"):
            raise ValueError(f"wait must be 'spin' or 'sleep', not {wait!r}")
        self.wait = wait
        self.spin_ns = spin_ns

    def now_ns(self) -> int:
        """Current time [ns]."""
        return time.perf_counter_ns()

    def sleep_until(self, deadline_ns: int) -> None:
        """Return at ``deadline_ns`` (spinning; with ``wait="sleep"``, sleeping first)."""
        now = time.perf_counter_ns
        if self.wait == "sleep":
            remaining = deadline_ns - now() - self.spin_ns
            if remaining > 0:
                time.sleep(remaining * 1e-9)
        while now() < deadline_ns:
            pass


class FakeClock:
    """A clock for tests: time advances only by sleeping or by :meth:`advance`."""

    def __init__(self, start_ns: int = 0) -> None:
        self.t = start_ns

    def now_ns(self) -> int:
        """Current fake time [ns]."""
        return self.t

    def sleep_until(self, deadline_ns: int) -> None:
        """Jump to the deadline (if in the future)."""
        self.t = max(self.t, deadline_ns)

    def advance(self, dt_ns: int) -> None:
        """Let time pass (simulated work)."""
        self.t += dt_ns


LOG_COLUMNS = [
    "t", "t_meas", "q_rail", "q_hip", "q_knee", "dq_rail", "dq_hip", "dq_knee", "tau_hip",
    "tau_knee", "tau_cmd_hip", "tau_cmd_knee", "contact", "tau_out_hip", "tau_out_knee", "phase",
    "y_est", "dy_est", "var_y", "target", "safety_latched", "trip_code", "seq", "lateness_us",
    "compute_us", "driver_us", "var_dy", "b_rail_est",
]
"""Channels of a runtime log (the interchange CSV columns first)."""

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
            "missed_per_10k": round(1e4 * self.overruns / max(self.ticks, 1), 3),
        }


def next_slot(deadline_ns: int, now_ns: int, period_ns: int) -> tuple[int, int]:
    """The deadline after ``deadline_ns`` on its grid that is still ahead of ``now_ns``, and how
    many slots were missed on the way (an overrun resynchronises; it never bursts)."""
    nxt = deadline_ns + period_ns
    if now_ns <= nxt:
        return nxt, 0
    missed = (now_ns - nxt) // period_ns + 1
    return nxt + missed * period_ns, int(missed)


def rt_throttled() -> bool:
    """Linux caps real-time tasks (``sched_rt_runtime_us`` < period): a SCHED_FIFO loop that
    busy-waits would be stopped for the rest of every second (50 ms of 1 s by default)."""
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
        driver: an opened :class:`drivers.Driver`.
        controller: the phase controller.
        estimator: the height estimator.
        supervisor: the safety supervisor.
        writer: log writer with :data:`LOG_COLUMNS` (or None).
        clock: time source (default :class:`MonotonicClock`).
        period_s: control period.
        realtime: wait for each deadline (False: as fast as possible, e.g. replay).
        target: apex target as a function of time (default: the controller's).
        truth: callable returning (q_rail, dq_rail) of the plant, for logs of simulated runs.
    """

    def __init__(self, driver: Any, controller: Controller, estimator: HeightEstimator,
                 supervisor: Any, writer: LogWriter | None = None, clock: Clock | None = None,
                 period_s: float = 1e-3, realtime: bool = True,
                 target: Callable[[float], float] | None = None,
                 truth: Callable[[], tuple[float, float]] | None = None) -> None:
        self.driver = driver
        self.controller = controller
        self.estimator = estimator
        self.supervisor = supervisor
        self.writer = writer
        self.clock = clock or MonotonicClock()
        self.period_ns = int(round(period_s * 1e9))
        self.realtime = realtime
        self.target = target
        self.truth = truth
        self.command = Command()
        self.stop_requested = False

    def run(self, duration_s: float | None = None, ticks: int | None = None,
            progress: Callable[[float], None] | None = None,
            rt: dict[str, bool] | None = None) -> RunStats:
        """Run until ``duration_s``/``ticks`` or :attr:`stop_requested` (Ctrl-C stops cleanly)."""
        if ticks is None:
            ticks = int(round((duration_s or 0.0) * 1e9 / self.period_ns))
        stats = RunStats(lateness_us=np.zeros(ticks), compute_us=np.zeros(ticks),
                         driver_us=np.zeros(ticks), realtime=dict(rt or {}))
        w = self.writer
        if w is not None and w.columns != LOG_COLUMNS:
            raise ValueError("the runtime's log writer must have LOG_COLUMNS")
        ctl, est, sup, drv = self.controller, self.estimator, self.supervisor, self.driver
        cmd = self.command
        clock = self.clock
        period = self.period_ns
        every = max(1, ticks // 100)
        gc.collect()
        gc.freeze()
        gc_was_enabled = gc.isenabled()
        gc.disable()
        arm = getattr(drv, "arm", None)
        if arm is not None:
            arm()
            if hasattr(drv, "reset_sequence"):
                drv.reset_sequence()
        next_deadline = clock.now_ns()
        k = 0
        last_overrun = False
        t_start = float(drv.measurement.t_s) if hasattr(drv, "measurement") else 0.0
        try:
            while k < ticks and not self.stop_requested:
                if self.realtime:
                    clock.sleep_until(next_deadline)
                t0 = clock.now_ns()
                lateness = t0 - next_deadline if self.realtime else 0
                try:
                    meas = drv.read()
                except Exception as err:  # noqa: BLE001 - any driver failure trips the latch
                    meas = drv.measurement
                    meas.fault = f"read failed: {err}"
                t1 = clock.now_ns()
                kin = ctl.kinematics(meas.q, meas.dq)
                e = est.update(meas.t_s, meas.contact, kin)
                if self.target is not None:
                    ctl.state.target_m = self.target(meas.t_s)
                if sup.latched and ctl.state.phase != Phase.SAFE:
                    ctl.force_safe(meas.t_s)
                tau = ctl.update(meas.t_s, meas.q, meas.dq, meas.contact, e, kin)
                overrun_prev = last_overrun
                out = sup.check(meas, tau, missed_frames=drv.last_gap, stale_ticks=drv.repeats,
                                out_of_order=drv.went_back, overrun=overrun_prev,
                                lateness_s=lateness * 1e-9)
                cmd.tau_nm[0] = out[0]
                cmd.tau_nm[1] = out[1]
                t2 = clock.now_ns()
                try:
                    drv.write(cmd)
                except Exception as err:  # noqa: BLE001
                    meas.fault = f"write failed: {err}"
                    stats.error = meas.fault
                t3 = clock.now_ns()
                if w is not None:
                    # one row in LOG_COLUMNS order, written with a single slice assignment
                    if self.truth is not None:
                        rail, drail = self.truth()
                    else:
                        rail, drail = meas.q_rail_m, math.nan
                    ff = sup.first_fault
                    q, dq, tm = meas.q, meas.dq, meas.tau_nm
                    w.row()[:] = (
                        t_start + k * period * 1e-9, meas.t_s, rail, q[0], q[1], drail, dq[0],
                        dq[1], tm[0], tm[1], tau[0], tau[1], 1.0 if meas.contact else 0.0,
                        out[0], out[1], int(ctl.state.phase), e.y_m, e.dy_m_s, e.var_y,
                        ctl.state.target_m, 1.0 if sup.latched else 0.0,
                        int(ff.code) if ff is not None else 0, meas.seq, lateness * 1e-3,
                        (t2 - t1) * 1e-3, (t1 - t0 + t3 - t2) * 1e-3, e.var_dy,
                        e.rail_friction_n_s_m)
                    w.commit()
                    if k % LOG_CHECK_TICKS == 0 and not stats.log_error:
                        stats.log_error = w.failure()
                t4 = clock.now_ns()
                compute = (t2 - t1) + (t4 - t3)
                stats.lateness_us[k] = lateness * 1e-3
                stats.compute_us[k] = compute * 1e-3
                stats.driver_us[k] = (t1 - t0 + t3 - t2) * 1e-3
                k += 1
                last_overrun = False
                if self.realtime:
                    next_deadline, missed = next_slot(next_deadline, clock.now_ns(), period)
                    if missed:
                        stats.overruns += missed
                        last_overrun = True
                if progress is not None and k % every == 0:
                    progress(k / ticks)
        except KeyboardInterrupt:
            stats.interrupted = True
        finally:
            # zero torque out, whatever happened
            cmd.tau_nm[:] = 0.0
            try:
                drv.write(cmd)
            except Exception as err:  # noqa: BLE001 - the driver may be the thing that broke
                stats.error = f"zero-torque write failed: {err}"
            if w is not None:
                w.flush()
                stats.log_error = stats.log_error or w.failure()
                try:
                    self._write_trip_dumps(w.folder)
                except OSError as err:
                    stats.log_error = stats.log_error or f"trip dumps: {err}"
            if gc_was_enabled:
                gc.enable()
            gc.unfreeze()
        stats.ticks = k
        return stats

    def _write_trip_dumps(self, folder: Any) -> None:
        """The supervisor's ring buffer (last 200 ticks) at every trip, next to the log."""
        import numpy as np

        for i, dump in enumerate(getattr(self.supervisor, "dumps", [])):
            faults = self.supervisor.faults
            tick = faults[0].tick if faults else i
            path = folder / f"trip_{i}_tick{tick}.csv"
            if not path.exists():
                np.savetxt(path, dump, delimiter=",", fmt="%.9g", comments="",
                           header="t,q_hip,q_knee,dq_hip,dq_knee,tau_hip,tau_knee,cmd_hip,"
                                  "cmd_knee,out_hip,out_knee,lateness_s")
