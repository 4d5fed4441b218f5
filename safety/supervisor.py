"""The safety supervisor: runs every tick between the controller and the driver.

Fixed order every tick:

1. finite-value check of measurements and commands;
2. position/velocity envelope: near a position limit the allowed speed towards it falls to zero
   (braking envelope); torque pushing outward at a limit is removed, also from what the rate
   limit lets through (at once: this zero is not rate-limited);
3. torque clamp;
4. torque-rate limit;
5. trip checks: measured torque above the threshold, position or velocity beyond the hard
   limits, encoder jump, frozen encoder under torque, stale or out-of-order data (missed
   frames), consecutive deadline overruns, a stall longer than the stall limit, e-stop, driver
   fault, watchdog.

A trip latches. With ``trip_action = "zero"`` both joints get 0 N m from the same tick on (thesis
6.1). With ``"damp"`` a joint is damped (``-damp_nm_s_rad * dq``) only while its velocity is
still trusted: finite, from a fresh frame, consistent with the velocity its positions show, not
jumping or frozen, and not the signal that tripped; a joint that loses that trust gets 0 N m for
good. The damping torque never adds energy (its sign is checked against the velocity from the
positions), never exceeds the damping budget ``damp_max_nm`` nor the torque the joint had before
the trip, falls linearly to zero over ``damp_s``, and never steps away from zero faster than the
rate limit.

The first fault is recorded (code, joint, value, limit, tick); later faults are appended. Only
:meth:`Supervisor.request_reset` (an operator's rising edge) clears the latch, and only with zero
commands, low speeds, fresh data and the e-stop released; the controller then needs a fresh
enable. Every clamp is counted and recorded. Nothing that leaves :meth:`Supervisor.check` is
non-finite, outside the limits, or (after a latch) anything but zero or that bounded damping.

Each check sits between ``# check: NAME`` and ``# end check: NAME`` comments: the mutation test
removes them one at a time and requires the tests to notice.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

import numpy as np

from hopper_rt.core.types import Measurement, float_view
from hopper_rt.safety.config import StageLimits

__all__ = ["TripCode", "Detail", "Fault", "Clamp", "Supervisor", "RING_TICKS", "CLAMP_KINDS",
           "fault_detail", "summarize_faults"]

JOINTS = ("hip", "knee")
RING_TICKS = 200

JointIndex = int
"""A joint's index in :data:`JOINTS` (an alias: ``supervisor.pxd`` makes it a C int)."""
Count = int
"""A count of frames or ticks (an alias: ``supervisor.pxd`` makes it a C integer)."""

TRUST_TOLERANCE_RAD_S = 0.5
"""The reported velocity of a joint is trusted for damping only while it agrees with the
velocity its positions show (finite difference over one period) within this plus
:data:`TRUST_TOLERANCE_REL` of it (encoder quantization, drive filtering, the difference between
a sample and a one-period average)."""
TRUST_TOLERANCE_REL = 0.25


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


class Detail(IntEnum):
    """Which words a fault's ``detail`` has (:func:`fault_detail`).

    The compiled twin records this and the numbers; :meth:`Supervisor.import_state` words them.
    """

    NONE = 0
    NON_FINITE_Q = 1
    NON_FINITE_DQ = 2
    NON_FINITE_TAU = 3
    NON_FINITE_COMMAND = 4
    FROZEN = 5
    MISSED_FRAMES = 6
    STREAM_STALLED = 7
    BACKWARDS = 8
    OVERRUNS = 9
    STALL = 10
    TEXT = 11
    """A text given by the caller (a driver's fault text)."""


_DETAIL_FORMATS = (
    "",
    "q is {0}", "dq is {0}", "tau is {0}", "command is {0}",
    "reported speed {0:.3f} rad/s, torque {1:.1f} N m",
    "missed frames",
    "the same frame again: stream stalled",
    "sequence went backwards",
    "{0} consecutive ticks over {1:g} ms",
    "the loop stalled {0:.1f} ms (stall limit {1:g} ms): the last command was held that long",
)
"""The words of each :class:`Detail` (the one place that defines them)."""


def fault_detail(kind: int, a: float = 0.0, b: float = 0.0, text: str = "") -> str:
    """Return a fault's detail in words.

    Args:
        kind: a :class:`Detail`.
        a: its first number: the non-finite value; the reported speed [rad/s] (frozen); the
            count of consecutive overruns; the stall [ms].
        b: its second number: the torque [N m] (frozen); the period [ms] (overruns); the stall
            limit [ms].
        text: the text of :attr:`Detail.TEXT`.

    """
    if kind == Detail.TEXT:
        return text
    if kind == Detail.OVERRUNS:  # a count (not re-assigned to a: compiled, it is a C double)
        return _DETAIL_FORMATS[kind].format(int(a), b)
    return _DETAIL_FORMATS[kind].format(a, b)


CLAMP_KINDS = ("envelope", "torque", "rate")
"""The clamp stages, as :attr:`Supervisor.clamp_counts` keys them (the compiled twin numbers
them in this order)."""

_UNTRUST_JOINT = (TripCode.NON_FINITE, TripCode.VELOCITY, TripCode.ENCODER_JUMP,
                  TripCode.ENCODER_FROZEN)
"""A fault of these codes makes its joint's velocity untrusted (no damping from it)."""
_UNTRUST_ALL = (TripCode.STALE_DATA, TripCode.DRIVER, TripCode.WATCHDOG)
"""A fault of these codes makes the whole frame untrusted."""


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

    def describe(self) -> str:
        """Return the cause in words, e.g. ``OVERRUN, 5 consecutive ticks over 1 ms``."""
        template = _DESCRIPTIONS.get(self.code, "{detail}")
        text = template.format(j=self.joint, v=self.value, lim=self.limit, detail=self.detail)
        return f"{self.code.name}, {text or f'value {self.value:g}, limit {self.limit:g}'}"


_DESCRIPTIONS = {
    TripCode.NON_FINITE: "{j} {detail}",
    TripCode.TORQUE: "measured {j} torque {v:.1f} N m beyond {lim:g} N m",
    TripCode.POSITION: "{j} at {v:.3f} rad, beyond its limit {lim:g} rad (and the braking "
                       "distance)",
    TripCode.VELOCITY: "{j} velocity {v:.2f} rad/s beyond {lim:g} rad/s",
    TripCode.ENCODER_JUMP: "{j} encoder jumped {v:.3f} rad in one tick (limit {lim:g} rad)",
    TripCode.ENCODER_FROZEN: "{j} encoder frozen for {v:.0f} ticks ({detail})",
    TripCode.ESTOP: "e-stop pressed",
    TripCode.WATCHDOG: "external watchdog not alive",
    TripCode.DRIVER: "driver fault: {detail}",
}
"""How :meth:`Fault.describe` words each code (the others: their detail)."""


def summarize_faults(faults: list[Fault]) -> dict[str, int]:
    """How many faults of each code (a flood of one code collapses to one count)."""
    return dict(Counter(f.code.name for f in faults))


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
        period_s: control period (for the rate limit, the damping time and the velocity from
            positions).
        max_records: clamps kept in memory (all are counted).

    """

    def __init__(self, limits: StageLimits, period_s: float = 1e-3,
                 max_records: int = 10000) -> None:
        self.limits = limits
        self.period_s = period_s
        self.max_records = max_records
        self.out = np.zeros(2)
        self._out_v = float_view(self.out)
        """Element access to :attr:`out` (a typed memoryview in the compiled core)."""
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
        self._trusted = [True, True]
        """Per joint: its velocity is still trusted for damping (after a trip)."""
        self._pre_trip = [0.0, 0.0]
        """|torque| of each joint on the tick before the trip."""
        self.ring = np.zeros((RING_TICKS, 12))
        """Last ticks: t, q(2), dq(2), tau_meas(2), cmd(2), out(2), lateness."""
        self._ring_v = float_view(self.ring)
        self.ring_pos = 0
        self.dumps: list[np.ndarray] = []
        # This tick's values per joint (filled at the start of every check; C arrays in the
        # compiled core, so always index them through self: a local alias would be a copy there)
        self._q = [0.0, 0.0]
        self._v = [0.0, 0.0]
        self._m = [0.0, 0.0]
        self._outs = [0.0, 0.0]
        """The command per joint as the checks limit it."""
        self._block = [0, 0]
        """Per joint: +1 positive torque blocked by the envelope, -1 negative, 0 none."""
        self._v_pos = [math.nan, math.nan]
        """Velocity from the positions over the last period (for the damping's trust)."""

    # --- latch ----------------------------------------------------------------------------------
    def trip(self, code: TripCode, joint: str, value: float, limit: float, t_s: float,
             detail: str = "", tick: int | None = None) -> None:
        """Record a fault and latch (the first fault is kept first)."""
        tick = self.tick if tick is None else tick
        self.faults.append(Fault(code, joint, float(value), float(limit), tick, t_s, detail))
        if code in _UNTRUST_ALL:
            self._trusted[0] = self._trusted[1] = False
        elif code in _UNTRUST_JOINT and joint in JOINTS:
            self._trusted[JOINTS.index(joint)] = False
        if not self.latched:
            self.latched = True
            self.latch_tick = tick
            self._pre_trip[0] = abs(self._prev_out[0])
            self._pre_trip[1] = abs(self._prev_out[1])
            self.dumps.append(self.ring_snapshot())

    def report_driver_fault(self, detail: str, t_s: float) -> None:
        """Trip on a driver failure found after this tick's :meth:`check` (a failed write).

        It trips on the tick it happened, not when the next read comes back, and this tick's
        output becomes 0 N m (what the caller should try to send instead).
        """
        self.trip(TripCode.DRIVER, "-", 1, 0, t_s, detail, tick=max(self.tick - 1, 0))
        self.out[:] = 0.0
        self._prev_out[0] = self._prev_out[1] = 0.0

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
        ok = (bool(np.all(np.abs(command) == 0.0))
              and bool(np.all(np.abs(meas.dq) < self.limits.reset_speed_rad_s))
              and data_fresh and not meas.estop and not meas.fault)
        if ok:
            self.latched = False
            self.faults.clear()
            self.needs_enable = True
            self._overruns = 0
            self._frozen = [0, 0]
            self._prev_out[0] = self._prev_out[1] = 0.0
            self._trusted = [True, True]
        return ok

    def hold(self) -> None:
        """Zero torque until :meth:`enable` (the runtime's warm-up ticks)."""
        self.needs_enable = True

    def enable(self) -> None:
        """Return the fresh enable that must follow a reset (or a warm-up)."""
        if not self.latched:
            self.needs_enable = False

    def ring_snapshot(self) -> np.ndarray:
        """Return the ring buffer in time order (oldest first)."""
        n = min(self.tick, RING_TICKS)
        if n < RING_TICKS:
            return self.ring[:n].copy()
        return np.roll(self.ring, -self.ring_pos, axis=0).copy()

    # --- state of the compiled twin (hopper_rt.core._modelcore.SupervisorCore) ----------------
    def export_state(self) -> dict[str, Any]:
        """Return the state a compiled twin takes over (its ``load``).

        Keys: ``prev_out``, ``prev_q``, ``frozen``, ``frozen_tau``, ``trusted``, ``pre_trip``
        (per joint), ``overruns``, ``reset_prev``, ``latched``, ``latch_tick``, ``tick``,
        ``needs_enable``, ``ring_pos``, ``ring`` (the array itself), ``out``,
        ``clamp_counts`` (in :data:`CLAMP_KINDS` order), ``n_clamps`` (records kept),
        ``first_code`` (of :attr:`first_fault`, 0 without one). The per-tick scratch values
        (``_q`` ... ``_v_pos``) are not state: every check sets them before reading them.
        """
        return {
            "prev_out": (self._prev_out[0], self._prev_out[1]),
            "prev_q": (self._prev_q[0], self._prev_q[1]),
            "frozen": (self._frozen[0], self._frozen[1]),
            "frozen_tau": (self._frozen_tau[0], self._frozen_tau[1]),
            "trusted": (bool(self._trusted[0]), bool(self._trusted[1])),
            "pre_trip": (self._pre_trip[0], self._pre_trip[1]),
            "overruns": self._overruns, "reset_prev": bool(self._reset_prev),
            "latched": bool(self.latched), "latch_tick": self.latch_tick, "tick": self.tick,
            "needs_enable": bool(self.needs_enable), "ring_pos": self.ring_pos,
            "ring": self.ring, "out": self.out,
            "clamp_counts": tuple(self.clamp_counts[k] for k in CLAMP_KINDS),
            "n_clamps": len(self.clamps),
            "first_code": int(self.faults[0].code) if self.faults else 0,
        }

    def import_state(self, state: dict[str, Any], faults: Sequence[tuple] = (),
                     clamps: Sequence[tuple] = (), dumps: Sequence[np.ndarray] = ()) -> None:
        """Take back the state of a compiled twin (its ``store``), and its new records.

        Args:
            state: what :meth:`export_state` returns (``ring`` and ``out`` are copied into
                this supervisor's arrays; ``n_clamps`` and ``first_code`` are ignored).
            faults: new faults to append, each ``(code, joint index or -1, value, limit,
                tick, t_s, detail kind, a, b, text)`` (see :func:`fault_detail`).
            clamps: new clamp records, each ``(tick, kind index, joint index, value, limit)``.
            dumps: new ring-buffer dumps.

        """
        # element by element: these are C arrays in the compiled core (no getattr there)
        a, b = state["prev_out"]
        self._prev_out[0], self._prev_out[1] = float(a), float(b)
        a, b = state["prev_q"]
        self._prev_q[0], self._prev_q[1] = float(a), float(b)
        a, b = state["frozen_tau"]
        self._frozen_tau[0], self._frozen_tau[1] = float(a), float(b)
        a, b = state["pre_trip"]
        self._pre_trip[0], self._pre_trip[1] = float(a), float(b)
        a, b = state["frozen"]
        self._frozen[0], self._frozen[1] = int(a), int(b)
        a, b = state["trusted"]
        self._trusted[0], self._trusted[1] = bool(a), bool(b)
        self._overruns = int(state["overruns"])
        self._reset_prev = bool(state["reset_prev"])
        self.latched = bool(state["latched"])
        self.latch_tick = int(state["latch_tick"])
        self.tick = int(state["tick"])
        self.needs_enable = bool(state["needs_enable"])
        self.ring_pos = int(state["ring_pos"])
        self.ring[...] = state["ring"]
        self.out[...] = state["out"]
        for kind, n in zip(CLAMP_KINDS, state["clamp_counts"], strict=True):
            self.clamp_counts[kind] = int(n)
        for code, j, value, limit, tick, t_s, kind, a, b, text in faults:
            self.faults.append(Fault(TripCode(code), JOINTS[j] if j >= 0 else "-", value, limit,
                                     tick, t_s, fault_detail(kind, a, b, text)))
        for tick, kind, j, value, limit in clamps:
            self.clamps.append(Clamp(tick, CLAMP_KINDS[kind], JOINTS[j], value, limit))
        self.dumps.extend(dumps)

    def _clamp(self, kind: str, j: JointIndex, value: float, limit: float) -> None:
        self.clamp_counts[kind] += 1
        if len(self.clamps) < self.max_records:
            self.clamps.append(Clamp(self.tick, kind, JOINTS[j], value, limit))

    # --- per tick -------------------------------------------------------------------------------
    def check(self, meas: Measurement, command: np.ndarray, *, missed_frames: int = 0,
              stale_ticks: int = 0, out_of_order: bool = False, overrun: bool = False,
              lateness_s: float = 0.0, watchdog_ok: bool = True,
              stall_s: float = 0.0) -> np.ndarray:
        """Supervise one tick; returns the torque to send (preallocated array).

        Args:
            meas: this tick's measurement.
            command: the controller's hip/knee torques.
            missed_frames: frames missed before this measurement.
            stale_ticks: consecutive ticks that saw the same frame (one now and then is normal
                with asynchronous PLC and PC clocks; more than ``max_missed_frames`` is a
                stalled stream).
            out_of_order: the sequence number went backwards.
            overrun: the previous tick missed its deadline.
            lateness_s: start lateness of this tick (logged in the ring buffer).
            watchdog_ok: the external watchdog (e.g. PLC heartbeat echo) is alive.
            stall_s: how much later than one period after the previous tick this one started
                [s] (the loop stalled, or the previous tick took that long).

        """
        q0, q1 = meas.q.tolist()
        v0, v1 = meas.dq.tolist()
        m0, m1 = meas.tau_nm.tolist()
        return self._check(meas, q0, q1, v0, v1, m0, m1, float(command[0]), float(command[1]),
                           missed_frames, stale_ticks, out_of_order, overrun, lateness_s,
                           watchdog_ok, stall_s)

    def _check(self, meas: Measurement, q0: float, q1: float, v0: float, v1: float, m0: float,
               m1: float, c0: float, c1: float, missed_frames: Count, stale_ticks: Count,
               out_of_order: bool, overrun: bool, lateness_s: float, watchdog_ok: bool,
               stall_s: float) -> np.ndarray:
        """:meth:`check` on plain floats: positions, velocities, measured torques, commands.

        The compiled core types its locals (``supervisor.pxd``: C doubles and ints); in Python
        plain floats beat per-element numpy access.
        """
        lim = self.limits
        t = meas.t_s
        dt = self.period_s
        finite = True
        cmd0, cmd1 = c0, c1
        # 1. finite values (one sum is finite only if every term is)
        # check: finite
        if not math.isfinite(q0 + q1 + v0 + v1 + m0 + m1 + c0 + c1):
            for j, values in ((0, (q0, v0, m0, c0)), (1, (q1, v1, m1, c1))):
                for i, x in enumerate(values):
                    if not math.isfinite(x):
                        self.trip(TripCode.NON_FINITE, JOINTS[j], x, 0.0, t,
                                  fault_detail(Detail.NON_FINITE_Q + i, x))
                        finite = False
        cmd0 = c0 if math.isfinite(c0) else 0.0
        cmd1 = c1 if math.isfinite(c1) else 0.0
        # end check: finite
        self._q[0], self._q[1] = q0, q1
        self._v[0], self._v[1] = v0, v1
        self._m[0], self._m[1] = m0, m1
        self._outs[0], self._outs[1] = cmd0, cmd1
        self._block[0] = self._block[1] = 0
        # 2. envelope: torque towards a limit is blocked at the limit, and inside the braking
        # distance once the speed towards it exceeds what the remaining room allows
        if finite:
            d = lim.brake_distance_rad
            vmax = lim.velocity_limit_rad_s
            for j in range(2):
                lo, hi = lim.hip_rad if j == 0 else lim.knee_rad
                x, v = self._q[j], self._v[j]
                # check: envelope_limit
                if x >= hi:
                    self._block[j] = 1
                elif x <= lo:
                    self._block[j] = -1
                # end check: envelope_limit
                # check: envelope_brake
                if d > 0.0 and not self._block[j]:
                    # allowed speed towards a limit falls linearly to zero at it
                    room_hi, room_lo = hi - x, x - lo
                    if v > 0.0 and room_hi < d and v > vmax * room_hi / d:
                        self._block[j] = 1
                    elif v < 0.0 and room_lo < d and -v > vmax * room_lo / d:
                        self._block[j] = -1
                # end check: envelope_brake
                if self._block[j] and self._outs[j] * self._block[j] > 0.0:
                    self._clamp("envelope", j, self._outs[j], 0.0)
                    self._outs[j] = 0.0
        # 3. torque clamp
        tl = lim.torque_limit_nm
        # check: torque_clamp
        for j in range(2):
            u = self._outs[j]
            if u > tl or u < -tl:
                self._clamp("torque", j, u, tl)
                self._outs[j] = tl if u > 0 else -tl
        # end check: torque_clamp
        # 4. rate limit; then the envelope again on what it let through (its zero is never
        # rate-limited: 0 N m is always safe)
        step = lim.rate_limit_nm_s * dt
        # check: rate_limit
        for j in range(2):
            p = self._prev_out[j]
            d = self._outs[j] - p
            if d > step or d < -step:
                self._clamp("rate", j, self._outs[j], step)
                self._outs[j] = p + (step if d > 0 else -step)
        # end check: rate_limit
        for j in range(2):
            if self._block[j] and self._outs[j] * self._block[j] > 0.0:
                self._outs[j] = 0.0
        # 5. trips
        self._v_pos[0] = self._v_pos[1] = math.nan
        fresh = stale_ticks == 0 and missed_frames == 0 and not out_of_order
        if finite:
            for j in range(2):
                x, v, tau = self._q[j], self._v[j], self._m[j]
                lo, hi = lim.hip_rad if j == 0 else lim.knee_rad
                # check: trip_torque
                if abs(tau) > lim.trip_torque_nm:
                    self.trip(TripCode.TORQUE, JOINTS[j], tau, lim.trip_torque_nm, t)
                # end check: trip_torque
                # check: trip_position
                if x > hi + lim.brake_distance_rad or x < lo - lim.brake_distance_rad:
                    self.trip(TripCode.POSITION, JOINTS[j], x, hi if x > hi else lo, t)
                # end check: trip_position
                # check: trip_velocity
                if abs(v) > lim.velocity_limit_rad_s:
                    self.trip(TripCode.VELOCITY, JOINTS[j], v, lim.velocity_limit_rad_s, t)
                # end check: trip_velocity
                prev = self._prev_q[j]
                if math.isfinite(prev):
                    step_q = abs(x - prev)
                    if fresh:
                        self._v_pos[j] = (x - prev) / dt
                    bound = lim.encoder_jump_rad * (1 + max(missed_frames, 0))  # per frame
                    # check: trip_encoder_jump
                    if step_q > bound:
                        self.trip(TripCode.ENCODER_JUMP, JOINTS[j], step_q, bound, t)
                    # end check: trip_encoder_jump
                    # Frozen: the count does not move although the drive reports speed, or the
                    # torque swings (a static hold under load is not frozen: quantized
                    # encoders repeat there too).
                    if x == prev:
                        if self._frozen[j] == 0:
                            self._frozen_tau[j] = tau
                        self._frozen[j] += 1
                        inconsistent = (abs(v) > lim.frozen_speed_rad_s
                                        or abs(tau - self._frozen_tau[j]) > lim.frozen_torque_nm)
                        # check: trip_frozen
                        if self._frozen[j] >= lim.frozen_ticks and inconsistent:
                            self.trip(TripCode.ENCODER_FROZEN, JOINTS[j], self._frozen[j],
                                      lim.frozen_ticks, t, fault_detail(Detail.FROZEN, v, tau))
                        # end check: trip_frozen
                    else:
                        self._frozen[j] = 0
                self._prev_q[j] = x
        else:
            for j in range(2):  # a non-finite position has no successor to compare with
                x = self._q[j]
                self._prev_q[j] = x if math.isfinite(x) else math.nan
        # check: trip_missed_frames
        if missed_frames > lim.max_missed_frames:
            self.trip(TripCode.STALE_DATA, "-", missed_frames, lim.max_missed_frames, t,
                      fault_detail(Detail.MISSED_FRAMES))
        # end check: trip_missed_frames
        # check: trip_stale
        if stale_ticks > lim.max_missed_frames:
            self.trip(TripCode.STALE_DATA, "-", stale_ticks, lim.max_missed_frames, t,
                      fault_detail(Detail.STREAM_STALLED))
        # end check: trip_stale
        # check: trip_out_of_order
        if out_of_order:
            self.trip(TripCode.STALE_DATA, "-", meas.seq, 0, t, fault_detail(Detail.BACKWARDS))
        # end check: trip_out_of_order
        self._overruns = self._overruns + 1 if overrun else 0
        # check: trip_overrun
        if self._overruns >= lim.overrun_trip_ticks:
            self.trip(TripCode.OVERRUN, "-", self._overruns, lim.overrun_trip_ticks, t,
                      fault_detail(Detail.OVERRUNS, self._overruns, dt * 1e3))
        # end check: trip_overrun
        # check: trip_stall
        if stall_s > lim.stall_limit_s:
            self.trip(TripCode.OVERRUN, "-", stall_s, lim.stall_limit_s, t,
                      fault_detail(Detail.STALL, stall_s * 1e3, lim.stall_limit_s * 1e3))
        # end check: trip_stall
        # check: trip_estop
        if meas.estop:
            self.trip(TripCode.ESTOP, "-", 1, 0, t)
        # end check: trip_estop
        # check: trip_driver
        if meas.fault:
            self.trip(TripCode.DRIVER, "-", 1, 0, t, meas.fault)
        # end check: trip_driver
        # check: trip_watchdog
        if not watchdog_ok:
            self.trip(TripCode.WATCHDOG, "-", 1, 0, t)
        # end check: trip_watchdog
        # latch action
        o0, o1 = self._outs[0], self._outs[1]
        if self.latched:
            o0 = o1 = 0.0
            # check: latch_damp
            since = (self.tick - self.latch_tick) * dt
            if lim.trip_action == "damp" and since < lim.damp_s:
                decay = 1.0 - since / lim.damp_s
                trusted = fresh and watchdog_ok and not meas.fault
                o0 = self._damp(0, q0, v0, self._v_pos[0], trusted, decay, step)
                o1 = self._damp(1, q1, v1, self._v_pos[1], trusted, decay, step)
            # end check: latch_damp
        elif self.needs_enable:
            # check: needs_enable
            o0 = o1 = 0.0
            # end check: needs_enable
        self._prev_out[0] = o0
        self._prev_out[1] = o1
        out = self._out_v
        out[0] = o0
        out[1] = o1
        # ring buffer: t, q(2), dq(2), tau_meas(2), cmd(2), out(2), lateness
        ring, k = self._ring_v, self.ring_pos
        ring[k, 0], ring[k, 1], ring[k, 2], ring[k, 3], ring[k, 4] = t, q0, q1, v0, v1
        ring[k, 5], ring[k, 6], ring[k, 7], ring[k, 8] = m0, m1, cmd0, cmd1
        ring[k, 9], ring[k, 10], ring[k, 11] = o0, o1, lateness_s
        self.ring_pos = (k + 1) % RING_TICKS
        self.tick += 1
        return self.out

    def _damp(self, j: JointIndex, x: float, v: float, v_pos: float, fresh: bool, decay: float,
              step: float) -> float:
        """Return the damping torque of joint ``j`` after a trip (see the module docstring)."""
        lim = self.limits
        # check: damp_trust
        tol = TRUST_TOLERANCE_RAD_S + TRUST_TOLERANCE_REL * abs(v)
        if not (fresh and math.isfinite(x) and math.isfinite(v) and math.isfinite(v_pos)
                and abs(v - v_pos) <= tol):
            self._trusted[j] = False
        if not self._trusted[j]:
            return 0.0
        # end check: damp_trust
        u = -lim.damp_nm_s_rad * v
        # check: damp_energy
        if u * v_pos > 0.0 or v * v_pos <= 0.0:
            return 0.0  # it would push along the motion the positions show
        # end check: damp_energy
        # check: damp_bound
        bound = min(lim.damp_max_nm, self._pre_trip[j]) * decay
        u = max(-bound, min(bound, u))
        # end check: damp_bound
        p = self._prev_out[j]
        # check: damp_rate
        towards_zero = u * p >= 0.0 and abs(u) <= abs(p)
        if not towards_zero:
            u = max(p - step, min(p + step, u))
        # end check: damp_rate
        return u
