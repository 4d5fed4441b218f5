"""An emulated Beckhoff PLC: pyads's ADS test server + the MAIN program + a simulated plant.

``hopper plc-sim`` (or ``python -m hopper_rt.drivers.plc_emulator``) serves ``GVL_Hopper.stCmd``,
``GVL_Hopper.stState`` and ``GVL_Hopper.aRing`` over real ADS/TCP on 127.0.0.1 (TCP port 48898
by default, or any other, 0 for an ephemeral one; AMS net id 127.0.0.1.1.1, AMS port 851) and
runs what ``drivers/plc/MAIN.st`` does: cycle counter, heartbeat watchdog (latched until a
rising enable), torque clamp, the plant step, the state struct and the ring buffer. The plant is
the hopper simulator. The PLC task runs one cycle per command the PC writes (``clock="sync"``,
free-running again without commands; ``"lockstep"``, never free-running: deterministic, for
tests and as-fast-as-possible rehearsals) or on its own 1 kHz clock (``"free"``), see
:class:`PlcEmulator`. In a process of its own it is the real protocol peer of the ADS driver's
tests (it prints ``ready PORT`` once it accepts connections); :class:`EmulatedPlc` serves it
from threads of the calling process (``hopper run --driver ads --sim-plc``).
"""
from __future__ import annotations

import argparse
import os
import sys
import threading
import time
from typing import Any, TextIO

import numpy as np

from hopper_rt.core.errors import OptionError
from hopper_rt.core.names import ADS_TCP_PORT, PLC_CLOCKS, PLC_WATCHDOG_CYCLES
from hopper_rt.drivers.ads_layout import CMD, GVL, RING_SIZE, SAMPLE, STATE

__all__ = ["EmulatedPlc", "PlcEmulator", "keep_off_loop_cpu", "main", "serve", "CLOCKS"]

WATCHDOG_CYCLES = PLC_WATCHDOG_CYCLES
CLOCKS = PLC_CLOCKS


SYNC_FALLBACK_S = 0.005
"""``clock="sync"``: without a command for this long the task runs free (1 kHz) again."""


def _command_variable(*args: object, on_write: Any) -> Any:
    """Make ``stCmd``: a pyads test-server variable whose write from the PC runs a cycle.

    For the synchronous clocks; pyads is imported here, on first use.
    """
    from pyads.testserver import PLCVariable

    class _CommandVariable(PLCVariable):
        def write(self, value: bytes, request: object = None) -> None:
            super().write(value, request)
            on_write()

    return _CommandVariable(*args)


class PlcEmulator:
    """The emulated PLC program and its variables.

    Args:
        robot: the simulated plant: a built-in robot's name or a loaded robot file.
        start_angle_rad: the plant starts standing at this hip angle.
        clock: ``"free"``: the task runs on its own 1 kHz clock, as the PLC's does (this thread
            shares an interpreter with the ADS server, so on a busy machine it falls behind
            and catches up, and the PC sees missed frames a real PLC would not cause).
            ``"sync"``: one cycle per command the PC writes, run as the write is served (the
            PLC task synchronised to the PC, as with a distributed-clock master), free-running
            again after :data:`SYNC_FALLBACK_S` without a command, so a stalled PC still trips
            the watchdog. The rehearsal then shows the PC side's own timing. ``"lockstep"``:
            one cycle per command and none without (the watchdog then never trips on time:
            deterministic, for tests and as-fast-as-possible rehearsals).
        watchdog_cycles: heartbeat watchdog (cycles without a new heartbeat).

    """

    def __init__(self, robot: str | Any = "ghent", start_angle_rad: float | None = None,
                 clock: str = "sync", watchdog_cycles: int = WATCHDOG_CYCLES) -> None:
        if clock not in CLOCKS:
            raise OptionError(f"clock must be one of {CLOCKS}, not {clock!r}")
        self.watchdog_cycles = watchdog_cycles
        self.clock = clock
        self._lock = threading.Lock()
        self._last_write = time.monotonic()
        from hopper_rt.core.sim import SimOptions, Simulator
        from hopper_rt.robots import load_robot

        rf = load_robot(robot) if isinstance(robot, str) else robot
        self.sim = Simulator(rf.robot, SimOptions(actuator_limits="torque"))
        angle = start_angle_rad if start_angle_rad is not None else \
            rf.controller.touchdown.start_angle_rad
        self.sim.reset(self.sim.model.neutral(angle))
        from pyads import constants
        from pyads.testserver import AdvancedHandler, PLCVariable

        self.handler = AdvancedHandler()
        self.v_cmd = _command_variable(f"{GVL}.stCmd", bytes(CMD.size), constants.ADST_VOID,
                                       CMD.name, on_write=self._on_command)
        self.v_state = PLCVariable(f"{GVL}.stState", bytes(STATE.size), constants.ADST_VOID,
                                   STATE.name)
        self.v_ring = PLCVariable(f"{GVL}.aRing", bytes(SAMPLE.size * RING_SIZE),
                                  constants.ADST_VOID, f"ARRAY[0..{RING_SIZE - 1}] OF "
                                  f"{SAMPLE.name}")
        for v in (self.v_cmd, self.v_state, self.v_ring):
            self.handler.add_variable(v)
        # served from one buffer written in place, as the PLC's memory is (not a 120 kB copy
        # per cycle)
        self.ring = bytearray(SAMPLE.size * RING_SIZE)
        self.v_ring.value = self.ring
        self.cycle = 0
        self.ring_write = 0
        self.last_heartbeat = 0
        self.same_heartbeat = 0
        self.watchdog_tripped = True
        self.enable_prev = False
        self.estop = False
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._task, daemon=True)

    def cycle_once(self) -> None:
        """One PLC cycle (MAIN.st)."""
        cmd = dict(zip(CMD.names(), CMD.struct.unpack(self.v_cmd.value), strict=True))
        self.cycle += 1
        if cmd["nHeartbeat"] == self.last_heartbeat:
            self.same_heartbeat += 1
        else:
            self.same_heartbeat = 0
            self.last_heartbeat = cmd["nHeartbeat"]
        if self.same_heartbeat >= self.watchdog_cycles:
            self.watchdog_tripped = True
        if cmd["bEnable"] and not self.enable_prev and self.same_heartbeat == 0:
            self.watchdog_tripped = False
        self.enable_prev = bool(cmd["bEnable"])
        lim = max(float(cmd["fTorqueLimit"]), 0.0)
        tau = np.clip([cmd["fTauHip"], cmd["fTauKnee"]], -lim, lim)
        if self.watchdog_tripped or not cmd["bEnable"] or self.estop:
            tau = np.zeros(2)
        m = self.sim.step(tau)
        contact = 0b111 if m.contact else 0
        self.v_state.value = STATE.struct.pack(
            self.cycle, self.last_heartbeat, m.q[0], m.q[1], m.dq[0], m.dq[1], tau[0], tau[1],
            contact, self.estop, self.watchdog_tripped, 0, 0, self.ring_write + 1)
        k = self.ring_write % RING_SIZE
        SAMPLE.struct.pack_into(self.ring, k * SAMPLE.size, self.cycle, m.q[0], m.q[1], m.dq[0],
                                m.dq[1], tau[0], tau[1], contact)
        self.ring_write += 1

    def _on_command(self) -> None:
        if self.clock in ("sync", "lockstep"):
            with self._lock:
                self.cycle_once()
                self._last_write = time.monotonic()

    def _task(self) -> None:
        if self.clock == "sync":
            self._task_sync()
        elif self.clock == "free":
            self._task_free()

    def _task_sync(self) -> None:
        # the PC's writes run the cycles; this thread only keeps the PLC alive without them
        while not self._stop.is_set():
            idle = time.monotonic() - self._last_write
            if idle < SYNC_FALLBACK_S:
                time.sleep(SYNC_FALLBACK_S - idle)
                continue
            with self._lock:
                self.cycle_once()
            time.sleep(1e-3)

    def _task_free(self) -> None:
        # A real PLC task never falls behind; this thread shares an interpreter with the ADS
        # server, so it catches up on the cycles that are due (the cycle counter follows the
        # wall clock, as the PLC's would).
        period = 1_000_000
        t0 = time.perf_counter_ns()
        while not self._stop.is_set():
            due = (time.perf_counter_ns() - t0) // period
            while self.cycle < due:
                self.cycle_once()
            nxt = t0 + (self.cycle + 1) * period
            wait = nxt - time.perf_counter_ns()
            if wait > 0:
                time.sleep(wait * 1e-9)

    def start(self) -> None:
        """Start the 1 kHz task."""
        self.thread.start()

    def stop(self) -> None:
        """Stop the task."""
        self._stop.set()


def keep_off_loop_cpu() -> None:
    """Run this emulator process on the CPUs the runtime does not use.

    The runtime pins itself to the last CPU and busy-waits there; a peer sharing that CPU would
    get it only in scheduler slices of milliseconds.
    """
    cpus = list(range(os.cpu_count() or 1))  # not our affinity: a child inherits the pin
    if len(cpus) > 1:
        try:
            os.sched_setaffinity(0, set(cpus[:-1]))
        except (AttributeError, OSError):
            pass


class EmulatedPlc:
    """The emulated PLC served on 127.0.0.1 from threads of this process.

    ``hopper run --driver ads --sim-plc`` rehearses this way: the ADS server, the PLC program
    and the plant share the loop's CPU (no wake-up across CPUs), as ``--sim-servos`` does for
    CAN; ``hopper plc-sim`` is the same in a process of its own.
    """

    def __init__(self, robot: str | Any = "ghent", clock: str = "sync",
                 ip: str = "127.0.0.1", port: int = ADS_TCP_PORT,
                 watchdog_cycles: int = WATCHDOG_CYCLES) -> None:
        from pyads.testserver import AdsTestServer

        self.plc = PlcEmulator(robot, clock=clock, watchdog_cycles=watchdog_cycles)
        self.server = AdsTestServer(handler=self.plc.handler, ip_address=ip, port=port,
                                    logging=False)
        self.ip = ip
        self.port = int(self.server.server.getsockname()[1])
        """The TCP port it serves on (the ephemeral one the OS chose for ``port=0``)."""
        self._stop = threading.Event()
        self._janitor = threading.Thread(target=self._clear_history, daemon=True)

    def _clear_history(self) -> None:
        # the test server keeps every request it answered (~1 MB/s at 1 kHz): drop them
        while not self._stop.wait(0.05):
            self.server.request_history.clear()

    def start(self) -> EmulatedPlc:
        """Serve and run the PLC task (connections are accepted from this call on)."""
        self.server.server.listen(5)  # the server thread listens too; clients may queue now
        self.server.start()
        self.plc.start()
        self._janitor.start()
        return self

    def stop(self) -> None:
        """Stop serving."""
        self._stop.set()
        self.plc.stop()
        self.server.stop()
        self.server.close()


def serve(robot: str, duration_s: float, ip: str = "127.0.0.1", clock: str = "sync",
          port: int = ADS_TCP_PORT, watchdog_cycles: int = WATCHDOG_CYCLES,
          ready_to: TextIO | None = None) -> dict[str, Any]:
    """Serve the emulated PLC for ``duration_s`` (0: until interrupted).

    Args:
        robot: robot name or file of the plant.
        duration_s: how long [s]; 0 serves until Ctrl-C.
        ip: the address to serve on.
        clock: ``sync``, ``lockstep`` or ``free`` (see :class:`PlcEmulator`).
        port: the ADS/TCP port (0: an ephemeral one).
        watchdog_cycles: the heartbeat watchdog's cycles.
        ready_to: where ``ready PORT`` is printed once the server accepts connections
            (default stdout).

    Returns:
        What was served: ``served_s``, ``cycles``, ``watchdog_tripped``, ``clock``, ``ip``,
        ``port``, ``robot``.

    """
    keep_off_loop_cpu()
    emulated = EmulatedPlc(robot, clock=clock, ip=ip, port=port,
                           watchdog_cycles=watchdog_cycles).start()
    print(f"ready {emulated.port}", file=ready_to or sys.stdout, flush=True)
    t0 = time.monotonic()
    try:
        while duration_s <= 0 or time.monotonic() - t0 < duration_s:
            time.sleep(0.05)
    except KeyboardInterrupt:
        pass
    finally:
        emulated.stop()
    return {"served_s": round(time.monotonic() - t0, 3), "cycles": emulated.plc.cycle,
            "watchdog_tripped": bool(emulated.plc.watchdog_tripped), "clock": clock, "ip": ip,
            "port": emulated.port, "robot": robot}


def add_args(p: argparse.ArgumentParser) -> None:
    """Add the emulator's options (``python -m hopper_rt.drivers.plc_emulator``)."""
    p.add_argument("--clock", choices=CLOCKS, default="sync",
                   help="sync: one PLC cycle per PC command (free-running after 5 ms without "
                        "one); lockstep: one per command and none without; free: the PLC's own "
                        "1 kHz clock")
    p.add_argument("--tcp-port", type=int, default=ADS_TCP_PORT,
                   help=f"ADS/TCP port to serve on (default {ADS_TCP_PORT}; 0: an ephemeral "
                        "one, printed as 'ready PORT')")
    p.add_argument("--watchdog-cycles", type=int, default=WATCHDOG_CYCLES,
                   help=f"heartbeat watchdog: PLC cycles without a new heartbeat (default "
                        f"{WATCHDOG_CYCLES})")


def main(argv: list[str] | None = None) -> int:
    """``python -m hopper_rt.drivers.plc_emulator``."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robot", default="ghent")
    p.add_argument("--duration", type=float, default=0.0, help="seconds (0: until Ctrl-C)")
    add_args(p)
    args = p.parse_args(argv)
    serve(args.robot, args.duration, clock=args.clock, port=args.tcp_port,
          watchdog_cycles=args.watchdog_cycles)
    return 0


if __name__ == "__main__":
    sys.exit(main())
