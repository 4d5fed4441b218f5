"""Fault injection around any driver: the outside world misbehaving, on purpose.

``FaultInjector(inner, faults)`` passes everything through except what the active
:class:`FaultSpec` changes: dropped frames (a sequence gap), delayed frames (the previous sample
again), the stream stopping, NaN/inf values, an encoder jump, a frozen encoder, a replayed
sequence, slow ticks or one long stall (the injected clock advances), driver exceptions on
read and failed writes.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

from hopper_rt.core.clock import Clock, FakeClock
from hopper_rt.core.errors import OptionError
from hopper_rt.core.types import Command, Measurement
from hopper_rt.drivers.base import Driver, DriverError

__all__ = ["FaultSpec", "FaultInjector", "FAULT_KINDS"]

FAULT_KINDS = ("drop", "delay", "stream_stop", "nan", "inf", "encoder_jump", "frozen_encoder",
               "sequence_replay", "slow_tick", "exception", "write_exception", "estop")


@dataclass(frozen=True)
class FaultSpec:
    """One injected fault.

    Attributes:
        kind: one of :data:`FAULT_KINDS`.
        tick: first tick it acts on.
        ticks: how many ticks it lasts (stream_stop, frozen_encoder, slow_tick, delay).
        joint: 0 (hip) or 1 (knee) where it matters.
        value: size (frames dropped, jump in rad, slow-tick length in s: one tick of 2 s is a
            stall).

    """

    kind: str
    tick: int
    ticks: int = 1
    joint: int = 0
    value: float = 0.0

    def active(self, k: int) -> bool:
        """Return the fault acts on tick ``k``."""
        return self.tick <= k < self.tick + self.ticks


class FaultInjector(Driver):
    """Wraps ``inner`` and applies ``faults``; ``clock`` (a FakeClock) is advanced by slow ticks."""

    def __init__(self, inner: Driver, faults: list[FaultSpec],
                 clock: FakeClock | None = None) -> None:
        super().__init__()
        for f in faults:
            if f.kind not in FAULT_KINDS:
                raise OptionError(f"unknown fault kind '{f.kind}'; kinds are {list(FAULT_KINDS)}")
        self.name = f"faults({inner.name})"
        self.inner = inner
        self.faults = faults
        self.fake_clock = clock
        self.k = 0
        self._prev: Measurement | None = None
        self._frozen_q: tuple[float, float] | None = None
        self._seq_offset = 0

    def use_clock(self, clock: Clock) -> None:
        """Return the inner driver stamps with the runtime's clock too."""
        super().use_clock(clock)
        self.inner.use_clock(clock)

    def truth(self) -> tuple[float, float]:
        """Return the inner driver's plant state."""
        return self.inner.truth()

    def ticks_available(self) -> int | None:
        """Return the inner driver's."""
        return self.inner.ticks_available()

    def _open(self) -> None:
        self.inner.open()

    def _close(self) -> None:
        self.inner.close()

    def _read_into(self, m: Measurement) -> Measurement:
        src = self.inner.read()
        k = self.k
        active = [f for f in self.faults if f.active(k)]
        for f in active:
            if f.kind == "exception":
                raise DriverError(f"injected driver exception at tick {k}")
        if any(f.kind in ("delay", "stream_stop") for f in active) and self._prev is not None:
            src = self._prev  # the previous frame again (same sequence number)
        m.t_s, m.seq = src.t_s, src.seq + self._seq_offset
        m.q[:] = src.q
        m.dq[:] = src.dq
        m.tau_nm[:] = src.tau_nm
        m.contact, m.estop, m.q_rail_m, m.fault = src.contact, src.estop, src.q_rail_m, src.fault
        for f in active:
            if f.kind == "drop" and f.tick == k:
                self._seq_offset += int(f.value or 3)
                m.seq += int(f.value or 3)
            elif f.kind == "nan":
                m.q[f.joint] = math.nan
            elif f.kind == "inf":
                m.tau_nm[f.joint] = math.inf
            elif f.kind == "encoder_jump" and f.tick == k:
                self._seq_offset += 0
                m.q[f.joint] += f.value or 0.5
            elif f.kind == "frozen_encoder":
                if self._frozen_q is None:
                    self._frozen_q = (float(m.q[0]), float(m.q[1]))
                m.q[0], m.q[1] = self._frozen_q
            elif f.kind == "sequence_replay" and f.tick == k:
                m.seq -= 5
            elif f.kind == "estop":
                m.estop = True
        if not any(f.kind in ("delay", "stream_stop") for f in active):
            self._prev = copy.deepcopy(src)
        return m

    def _write(self, command: Command) -> None:
        k = self.k
        self.k += 1
        if any(f.kind == "write_exception" and f.active(k) for f in self.faults):
            raise DriverError(f"injected write failure at tick {k}")
        self.inner.write(command)
        for f in self.faults:
            if f.kind == "slow_tick" and f.active(k) and self.fake_clock is not None:
                self.fake_clock.advance(int((f.value or 3e-3) * 1e9))
