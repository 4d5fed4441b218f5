"""Beckhoff TwinCAT PLC over ADS (``pyads``): the Ghent rig.

Per tick the driver writes the packed command struct and reads the packed state struct, both by
handle (two ADS round trips; the test server does not offer the combined sum read-write).
Layouts come from :mod:`drivers.ads_layout`; the PLC side (``drivers/plc/``) converts between
its motor-side axes and the actuator output, so no gear ratio appears here. The PLC keeps its
own 1 kHz task, clamps the torque and runs the heartbeat watchdog; :meth:`AdsDriver.drain_ring`
reads its per-cycle ring buffer so a log can be lossless even when a PC tick is late.

Connection handling: the ADS timeout is always set (never pyads's blocking default); ADS error
codes become clear driver errors; a lost connection is a driver fault (the supervisor trips) and
the driver reconnects with back-off, re-acquiring the handles (also after a symbol-version
change, i.e. an online change on the PLC).
"""

from __future__ import annotations

import argparse
import ctypes
import time
from typing import TYPE_CHECKING, Any

from hopper_rt.core.names import ADS_TCP_PORT
from hopper_rt.core.types import Command, Measurement
from hopper_rt.drivers.ads_layout import CMD, GVL, RING_SIZE, SAMPLE, STATE
from hopper_rt.drivers.base import Driver, DriverError, DriverTimeout

if TYPE_CHECKING:
    import numpy as np

__all__ = ["AdsDriver", "ads_error", "ADS_TCP_PORT"]


def _pyads() -> Any:
    """pyads, imported on first use (so the command line does not load it)."""
    import pyads

    return pyads

_ADS_ERRORS = {
    6: "target port not found (is the PLC runtime on AMS port {port} running?)",
    7: "target machine not found (no ADS route to {net_id}; add a route on the PLC)",
    1792: "ADS device error",
    1808: "symbol not found (is the PLC program with {gvl} downloaded?)",
    1809: "symbol version changed (online change on the PLC): handles re-acquired",
    1861: "timeout: no answer within {timeout_ms} ms",
    1864: "ADS port not opened",
    1873: "no route / connection closed",
}


def ads_error(err: Exception, **ctx: Any) -> DriverError:
    """Return a DriverError naming the ADS error (DriverTimeout for timeouts)."""
    code = getattr(err, "err_code", None)
    text = _ADS_ERRORS.get(code, "ADS error").format(**ctx) if code is not None else str(err)
    msg = f"ADS error {code}: {text}" if code is not None else f"ADS: {text}"
    if code == 1861:
        return DriverTimeout(msg)
    return DriverError(msg)


class AdsDriver(Driver):
    """The Ghent rig's PLC.

    Args:
        net_id: AMS net id of the PLC.
        ip: its IP address.
        port: AMS port of the PLC runtime (851 for TwinCAT 3).
        timeout_ms: ADS timeout.
        torque_limit_nm: the PLC-side clamp sent with every command.
        tcp_port: the ADS/TCP port of the PLC's router (48898; an emulated PLC may serve on
            another, e.g. an ephemeral one).
        arm_timeout_s: how long :meth:`arm` tries to arm the PLC watchdog.

    """

    name = "ads"

    def __init__(self, net_id: str = "127.0.0.1.1.1", ip: str = "127.0.0.1", port: int = 851,
                 timeout_ms: int = 50, torque_limit_nm: float = 270.0,
                 tcp_port: int = ADS_TCP_PORT, arm_timeout_s: float = 1.0) -> None:
        super().__init__()
        self.arm_timeout_s = arm_timeout_s
        self.net_id, self.ip, self.port = net_id, ip, port
        self.tcp_port = tcp_port
        self.timeout_ms = timeout_ms
        self.torque_limit_nm = torque_limit_nm
        self.conn: Any = None
        """The ``pyads.Connection`` while connected."""
        self._ADSError: type[Exception] = DriverError  # pyads.ADSError once connected
        self._VALBYHND = 0
        self.heartbeat = 0
        self._enable_sent = False
        self._backoff_s = 0.1
        self._next_retry = 0.0
        self._ring_read = 0
        self._state_t = ctypes.c_ubyte * STATE.size
        self._cmd_t = ctypes.c_ubyte * CMD.size
        self._ring_t = ctypes.c_ubyte * (SAMPLE.size * RING_SIZE)
        self.handles: dict[str, int] = {}
        self.fault = ""

    @classmethod
    def add_args(cls, parser: argparse.ArgumentParser | Any) -> None:
        """Return the PLC's address and the ADS timeout."""
        g = parser.add_argument_group("ADS (Beckhoff PLC, --driver ads)")
        g.add_argument("--ams-net-id", default="127.0.0.1.1.1",
                       help="AMS net id of the PLC (default %(default)s: the emulated PLC)")
        g.add_argument("--ads-ip", default="127.0.0.1", help="IP address of the PLC")
        g.add_argument("--ads-port", type=int, default=851, help="AMS port (TwinCAT 3: 851)")
        g.add_argument("--ads-tcp-port", type=int, default=ADS_TCP_PORT, metavar="PORT",
                       help=f"ADS/TCP port of the PLC's router (default {ADS_TCP_PORT})")
        g.add_argument("--ads-timeout-ms", type=int, default=50, metavar="MS",
                       help="ADS timeout [ms] (always set; default %(default)s)")

    @classmethod
    def from_args(cls, args: argparse.Namespace, robot_file: Any, limits: Any) -> AdsDriver:
        """Return the PLC driver; the PLC clamps to the stage's torque limit."""
        return cls(net_id=args.ams_net_id, ip=args.ads_ip, port=args.ads_port,
                   timeout_ms=args.ads_timeout_ms, torque_limit_nm=limits.torque_limit_nm,
                   tcp_port=args.ads_tcp_port)

    def _ctx(self) -> dict[str, Any]:
        return {"port": self.port, "net_id": self.net_id, "gvl": GVL,
                "timeout_ms": self.timeout_ms}

    def _connect(self) -> None:
        pyads = _pyads()
        self._ADSError = pyads.ADSError
        self._VALBYHND = pyads.constants.ADSIGRP_SYM_VALBYHND
        host = self.ip if self.tcp_port == ADS_TCP_PORT else f"{self.ip}:{self.tcp_port}"
        self.conn = pyads.Connection(self.net_id, self.port, host)
        try:
            self.conn.open()
            self.conn.set_timeout(self.timeout_ms)
            self._acquire_handles()
        except self._ADSError as err:
            self._drop_connection()
            raise ads_error(err, **self._ctx()) from err

    def _drop_connection(self) -> None:
        try:
            if self.conn is not None:
                self.conn.close()
        except Exception:  # noqa: BLE001 - already broken
            pass
        self.conn = None

    def _acquire_handles(self) -> None:
        assert self.conn is not None
        self.handles = {k: self.conn.get_handle(f"{GVL}.{k}") for k in ("stCmd", "stState",
                                                                         "aRing")}

    def _open(self) -> None:
        self._connect()

    def arm(self) -> None:
        """Right before the loop: arm the PLC watchdog (see :meth:`_enable_handshake`)."""
        if self.conn is not None:
            self._enable_handshake(self.arm_timeout_s)

    def _enable_handshake(self, timeout_s: float) -> None:
        """Send zero torque with a live heartbeat until the PLC watchdog is armed.

        The PLC starts tripped and re-arms only on a rising enable with a live heartbeat.
        """
        off, on = Command(enable=False), Command(enable=True)
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            # a falling then a rising enable edge, each seen by at least one PLC cycle; repeated
            # if a stall of the PC re-tripped the watchdog in between
            self._write(off)
            time.sleep(0.003)
            for _ in range(10):
                self._write(on)
                time.sleep(0.002)
                if self.conn is None:
                    return  # the connection broke: read() reports it as a fault
                try:
                    raw = self.conn.read(self._VALBYHND, self.handles["stState"],
                                         self._state_t, return_ctypes=True)
                except self._ADSError as err:
                    self._lost(err)
                    return
                if not STATE.struct.unpack(bytes(raw))[10]:  # bWatchdogTripped
                    self._enable_sent = True
                    return
        raise DriverError(f"the PLC watchdog did not arm within {timeout_s:g} s (is the PLC "
                          "program running and the heartbeat reaching it?)")

    def _close(self) -> None:
        if self.conn is not None:
            try:
                for h in self.handles.values():
                    self.conn.release_handle(h)
            except self._ADSError:
                pass
            self.conn.close()
            self.conn = None

    def _lost(self, err: Exception) -> None:
        self.fault = str(ads_error(err, **self._ctx()) if isinstance(err, self._ADSError)
                         else err)
        self._drop_connection()
        self._next_retry = time.monotonic() + self._backoff_s
        self._backoff_s = min(2.0, self._backoff_s * 2)

    def _read_into(self, m: Measurement) -> Measurement:
        if self.conn is None:
            if time.monotonic() >= self._next_retry:
                try:
                    self._connect()
                    self._backoff_s = 0.1
                except DriverError as err:
                    self._lost(err)
            if self.conn is None:
                m.fault = f"connection lost: {self.fault}"
                return m
        try:
            raw = self.conn.read(self._VALBYHND, self.handles["stState"],
                                 self._state_t, return_ctypes=True)
        except self._ADSError as err:
            if getattr(err, "err_code", None) == 1809:  # online change: new handles
                self._acquire_handles()
                raw = self.conn.read(self._VALBYHND, self.handles["stState"],
                                     self._state_t, return_ctypes=True)
            else:
                self._lost(err)
                m.fault = f"connection lost: {self.fault}"
                return m
        s = STATE.struct.unpack(bytes(raw))
        (cycle, _echo, qh, qk, vh, vk, th, tk, contact, estop, wd, st_h, st_k, _ring) = s
        m.seq = int(cycle)
        m.t_s = cycle * 1e-3
        m.q[0], m.q[1] = qh, qk
        m.dq[0], m.dq[1] = vh, vk
        m.tau_nm[0], m.tau_nm[1] = th, tk
        m.contact = bool(contact)
        m.estop = bool(estop)
        m.q_rail_m = float("nan")
        faults = []
        if wd and self._enable_sent:
            faults.append("PLC heartbeat watchdog tripped")
        if st_h or st_k:
            faults.append(f"drive status hip {st_h:#x} knee {st_k:#x}")
        m.fault = "; ".join(faults)
        return m

    def _write(self, command: Command) -> None:
        if self.conn is None:
            return
        self.heartbeat = (self.heartbeat + 1) & 0xFFFFFFFF
        enable = bool(command.enable)
        data = CMD.struct.pack(self.heartbeat, enable, 0, float(command.tau_nm[0]),
                               float(command.tau_nm[1]), 0.0, 0.0, self.torque_limit_nm)
        try:
            self.conn.write(self._VALBYHND, self.handles["stCmd"],
                            self._cmd_t.from_buffer_copy(data), self._cmd_t)
            self._enable_sent = self._enable_sent or enable
        except self._ADSError as err:
            self._lost(err)

    def drain_ring(self) -> np.ndarray:
        """Return the PLC ring's samples since the last drain, oldest first (N, 8)."""
        import numpy as np

        if self.conn is None:
            return np.zeros((0, len(SAMPLE.fields)))
        # the write index first, then the ring: every slot below the index is then complete
        state = STATE.struct.unpack(bytes(self.conn.read(
            self._VALBYHND, self.handles["stState"], self._state_t,
            return_ctypes=True)))
        raw = bytes(self.conn.read(self._VALBYHND, self.handles["aRing"],
                                   self._ring_t, return_ctypes=True))
        written = int(state[-1])
        start = max(self._ring_read, written - RING_SIZE)
        rows = [SAMPLE.struct.unpack_from(raw, (k % RING_SIZE) * SAMPLE.size)
                for k in range(start, written)]
        self._ring_read = written
        return np.array(rows, dtype=float).reshape(-1, len(SAMPLE.fields))
