"""The safety supervisor: runs every tick between the controller and the driver.

Fixed order every tick:

1. finite-value check of measurements and commands;
2. position/velocity envelope: near a position limit the allowed speed towards it falls to zero
   (braking envelope); torque pushing outward at a limit is removed;
3. torque clamp;
4. torque-rate limit;
5. trip checks: measured torque above the threshold, position or velocity beyond the hard
   limits, encoder jump, frozen encoder under torque, stale or out-of-order data (missed
   frames), consecutive deadline overruns, e-stop, driver fault, watchdog.

A trip latches: from the same tick on, both joints get 0 N m (or, with ``trip_action = damp``,
joint damping for ``damp_s`` then 0 N m). The first fault is recorded (code, joint, value, limit,
tick); later faults are appended. Only :meth:`Supervisor.request_reset` (an operator's rising
edge) clears the latch, and only with zero commands, low speeds, fresh data and the e-stop
released; the controller then needs a fresh enable. Every clamp is counted and recorded.
Nothing that leaves :meth:`Supervisor.check` is non-finite, outside the limits, or non-zero
after a latch (except the bounded damping of the ``damp`` action).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import numpy as np
from hopper_rt.safety.config import StageLimits

from hopper_rt.core.types import Measurement

__all__ = ["TripCode", "Fault", "Clamp", "Supervisor", "RING_TICKS"]

JOINTS = ("hip", "knee")
RING_TICKS = 200


class TripCode(IntEnum):
    """Why the latch tripped."""

    NONE = 0
    NON_FINITE = 1
    TORQUE = 2
    POSITION = 3
    VELOCITY = 4
    ENCODER_JUMP = 5
    ENCODER_FROZEN = 6
    STALE_DATA = 7
    OVERRUN = 8
    ESTOP = 9
    DRIVER = 10
    WATCHDOG = 11


@dataclass(frozen=True)
class Fault:
    """One trip cause."""

    code: TripCode
    joint: str
    value: float
    limit: float
    tick: int
    t_s: float
    detail: str = ""

    def as_dict(self) -> dict[str, object]:
        """JSON form."""
        return {"code": self.code.name, "joint": self.joint, "value": self.value,
                "limit": self.limit, "tick": self.tick, "t": self.t_s, "detail": self.detail}


@dataclass(frozen=True)
class Clamp:
    """One clamp of a command (never silent)."""

    tick: int
    stage: str
    joint: str
    value: float
    limit: float


class Supervisor:
    """The layered software safety limits.

    Args:
        limits: the stage's limits.
        period_s: control period (for the rate limit and damping time).
        max_records: clamps kept in memory (all are counted).
    """

    def __init__(self, limits: StageLimits, period_s: float = 1e-3,
                 max_records: int = 10000) -> None:
        self.limits = limits
        self.period_s = period_s
        self.max_records = max_records
        self.out = np.zeros(2)
        self._prev_out = [0.0, 0.0]
        self._prev_q = [math.nan, math.nan]
        self._frozen = [0, 0]
        self._frozen_tau = [0.0, 0.0]
        self.faults: list[Fault] = []
        self.clamps: list[Clamp] = []
        self.clamp_counts = {"envelope": 0, "torque": 0, "rate": 0}
        self.latched = False
        self.latch_tick = -1
        self.tick = 0
        self._overruns = 0
        self._reset_prev = False
        self.needs_enable = False
        self.ring = np.zeros((RING_TICKS, 12))
        """Last ticks: t, q(2), dq(2), tau_meas(2), cmd(2), out(2), lateness."""
        self.ring_pos = 0
        self.dumps: list[np.ndarray] = []

    # --- latch ----------------------------------------------------------------------------------
    def trip(self, code: TripCode, joint: str, value: float, limit: float, t_s: float,
             detail: str = "") -> None:
        """Record a fault and latch (the first fault is kept first)."""
        self.faults.append(Fault(code, joint, float(value), float(limit), self.tick, t_s, detail))
        if not self.latched:
            self.latched = True
            self.latch_tick = self.tick
            self.dumps.append(self.ring_snapshot())

    @property
    def first_fault(self) -> Fault | None:
        """The fault that tripped the latch."""
        return self.faults[0] if self.faults else None

    def request_reset(self, pressed: bool, meas: Measurement, command: np.ndarray,
                      data_fresh: bool = True) -> bool:
        """Operator reset input; acts on the rising edge only.

        Returns:
            True if the latch was cleared. Conditions: commands zero, joint speeds below
            ``reset_speed_rad_s``, fresh data, e-stop released.
        """
        edge = pressed and not self._reset_prev
        self._reset_prev = pressed
        if not (edge and self.latched):
            return False
        ok = (np.all(np.abs(command) == 0.0)
              and bool(np.all(np.abs(meas.dq) < self.limits.reset_speed_rad_s))
              and data_fresh and not meas.estop and not meas.fault)
        if ok:
            self.latched = False
            self.faults.clear()
            self.needs_enable = True
            self._overruns = 0
            self._frozen = [0, 0]
            self._prev_out[0] = self._prev_out[1] = 0.0
        return ok

    def ring_snapshot(self) -> np.ndarray:
        """The ring buffer in time order (oldest first)."""
        n = min(self.tick, RING_TICKS)
        if n < RING_TICKS:
            return self.ring[:n].copy()
        return np.roll(self.ring, -self.ring_pos, axis=0).copy()

    def _clamp(self, kind: str, j: int, value: float, limit: float) -> None:
        self.clamp_counts[kind] += 1
        if len(self.clamps) < self.max_records:
            self.clamps.append(Clamp(self.tick, kind, JOINTS[j], value, limit))

    # --- per tick -------------------------------------------------------------------------------
    def check(self, meas: Measurement, command: np.ndarray, *, missed_frames: int = 0,
              stale_ticks: int = 0, out_of_order: bool = False, overrun: bool = False,
              lateness_s: float = 0.0, watchdog_ok: bool = True) -> np.ndarray:
        """Supervise one tick; returns the torque to send (preallocated array).

        Args:
            meas: this tick's measurement.
            command: the controller's hip/knee torques.
            missed_frames: frames missed before this measurement.
            stale_ticks: consecutive ticks that saw the same frame (one now and then is normal
                with asynchronous PLC and PC clocks; more than ``max_missed_frames`` is a
                stalled stream).
            out_of_order: the sequence number went backwards.
            overrun: this tick missed its deadline.
            lateness_s: start lateness of this tick (logged in the ring buffer).
            watchdog_ok: the external watchdog (e.g. PLC heartbeat echo) is alive.
        """
        lim = self.limits
        t = meas.t_s
        # Plain floats from here on: per-element numpy access costs more than these checks.
        q0, q1 = meas.q.tolist()
        v0, v1 = meas.dq.tolist()
        m0, m1 = meas.tau_nm.tolist()
        c0, c1 = float(command[0]), float(command[1])
        # 1. finite values (one sum is finite only if every term is)
        finite = True
        if not math.isfinite(q0 + q1 + v0 + v1 + m0 + m1 + c0 + c1):
            for j, values in ((0, (q0, v0, m0, c0)), (1, (q1, v1, m1, c1))):
                for name, x in zip(("q", "dq", "tau", "command"), values, strict=True):
                    if not math.isfinite(x):
                        self.trip(TripCode.NON_FINITE, JOINTS[j], x, 0.0, t, f"{name} is {x}")
                        finite = False
        cmd0 = c0 if math.isfinite(c0) else 0.0
        cmd1 = c1 if math.isfinite(c1) else 0.0
        qs, vs, ms, outs = (q0, q1), (v0, v1), (m0, m1), [cmd0, cmd1]
        # 2. envelope
        lims = (lim.hip_rad, lim.knee_rad)
        if finite:
            d = lim.brake_distance_rad
            vmax = lim.velocity_limit_rad_s
            for j in (0, 1):
                lo, hi = lims[j]
                x, v, u = qs[j], vs[j], outs[j]
                if x >= hi and u > 0.0 or x <= lo and u < 0.0:
                    self._clamp("envelope", j, u, 0.0)
                    outs[j] = 0.0
                elif d > 0.0:
                    # allowed speed towards a limit falls linearly to zero at it
                    room_hi, room_lo = hi - x, x - lo
                    if v > 0.0 and room_hi < d and v > vmax * room_hi / d and u > 0.0:
                        self._clamp("envelope", j, u, 0.0)
                        outs[j] = 0.0
                    elif v < 0.0 and room_lo < d and -v > vmax * room_lo / d and u < 0.0:
                        self._clamp("envelope", j, u, 0.0)
                        outs[j] = 0.0
        # 3. torque clamp
        tl = lim.torque_limit_nm
        for j in (0, 1):
            u = outs[j]
            if u > tl or u < -tl:
                self._clamp("torque", j, u, tl)
                outs[j] = tl if u > 0 else -tl
        # 4. rate limit
        step = lim.rate_limit_nm_s * self.period_s
        prev_out = self._prev_out
        for j in (0, 1):
            p = prev_out[j]
            d = outs[j] - p
            if d > step or d < -step:
                self._clamp("rate", j, outs[j], step)
                outs[j] = p + (step if d > 0 else -step)
        # 5. trips
        if finite:
            for j in (0, 1):
                x, v, tau = qs[j], vs[j], ms[j]
                lo, hi = lims[j]
                if abs(tau) > lim.trip_torque_nm:
                    self.trip(TripCode.TORQUE, JOINTS[j], tau, lim.trip_torque_nm, t)
                if x > hi + lim.brake_distance_rad or x < lo - lim.brake_distance_rad:
                    self.trip(TripCode.POSITION, JOINTS[j], x, hi if x > hi else lo, t)
                if abs(v) > lim.velocity_limit_rad_s:
                    self.trip(TripCode.VELOCITY, JOINTS[j], v, lim.velocity_limit_rad_s, t)
                prev = self._prev_q[j]
                if math.isfinite(prev):
                    step_q = abs(x - prev)
                    bound = lim.encoder_jump_rad * (1 + max(missed_frames, 0))  # per frame
                    if step_q > bound:
                        self.trip(TripCode.ENCODER_JUMP, JOINTS[j], step_q, bound, t)
                    # Frozen: the count does not move although the drive reports speed, or the
                    # torque swings (a static hold under load is not frozen: quantized
                    # encoders repeat there too).
                    if x == prev:
                        if self._frozen[j] == 0:
                            self._frozen_tau[j] = tau
                        self._frozen[j] += 1
                        inconsistent = (abs(v) > lim.frozen_speed_rad_s
                                        or abs(tau - self._frozen_tau[j]) > lim.frozen_torque_nm)
                        if self._frozen[j] >= lim.frozen_ticks and inconsistent:
                            self.trip(TripCode.ENCODER_FROZEN, JOINTS[j], self._frozen[j],
                                      lim.frozen_ticks, t,
                                      f"reported speed {v:.3f} rad/s, torque {tau:.1f} N m")
                    else:
                        self._frozen[j] = 0
                self._prev_q[j] = x
        if missed_frames > lim.max_missed_frames:
            self.trip(TripCode.STALE_DATA, "-", missed_frames, lim.max_missed_frames, t,
                      "missed frames")
        if stale_ticks > lim.max_missed_frames:
            self.trip(TripCode.STALE_DATA, "-", stale_ticks, lim.max_missed_frames, t,
                      "the same frame again: stream stalled")
        if out_of_order:
            self.trip(TripCode.STALE_DATA, "-", meas.seq, 0, t, "sequence went backwards")
        self._overruns = self._overruns + 1 if overrun else 0
        if self._overruns >= lim.overrun_trip_ticks:
            self.trip(TripCode.OVERRUN, "-", self._overruns, lim.overrun_trip_ticks, t)
        if meas.estop:
            self.trip(TripCode.ESTOP, "-", 1, 0, t)
        if meas.fault:
            self.trip(TripCode.DRIVER, "-", 1, 0, t, meas.fault)
        if not watchdog_ok:
            self.trip(TripCode.WATCHDOG, "-", 1, 0, t)
        # latch action
        o0, o1 = outs
        if self.latched:
            since = (self.tick - self.latch_tick) * self.period_s
            if (lim.trip_action == "damp" and since < lim.damp_s and finite):
                o0 = max(-tl, min(tl, -lim.damp_nm_s_rad * v0))
                o1 = max(-tl, min(tl, -lim.damp_nm_s_rad * v1))
            else:
                o0 = o1 = 0.0
        elif self.needs_enable:
            o0 = o1 = 0.0
        prev_out[0] = o0
        prev_out[1] = o1
        out = self.out
        out[0] = o0
        out[1] = o1
        # ring buffer
        self.ring[self.ring_pos] = (t, q0, q1, v0, v1, m0, m1, cmd0, cmd1, o0, o1, lateness_s)
        self.ring_pos = (self.ring_pos + 1) % RING_TICKS
        self.tick += 1
        return out

    def enable(self) -> None:
        """The fresh enable that must follow a reset."""
        if not self.latched:
            self.needs_enable = False
