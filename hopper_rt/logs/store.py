"""Run logs and the interchange CSV.

A log is a folder: ``meta.json`` (robot file text, controller parameters, driver, software
version, start time, the column list; written before the first sample), ``log.bin`` (the
crash-safe recording, see :class:`LogWriter`), and after a clean stop ``log.csv`` (what
PlotJuggler and spreadsheets open directly), ``summary.json`` and ``plot.png``. After a crash,
``hopper log export LOG --to csv|parquet`` recovers everything up to the last flushed block.

The **interchange CSV** (read by replay and calibration; our ``log.csv`` is a superset):

====================  ======  ==========================================================
column                unit    notes
====================  ======  ==========================================================
t                     s       required, strictly increasing
q_rail                m       optional (no rail encoder); constant = hanging test
q_hip, q_knee         rad     required
dq_rail, dq_hip,      m/s,    optional: differentiated from the positions when absent
dq_knee               rad/s
tau_hip, tau_knee     N m     required, measured at the actuator output
tau_cmd_hip,          N m     optional
tau_cmd_knee
contact               0/1     optional
====================  ======  ==========================================================

Bad files raise :class:`~hopper_rt.core.errors.LogFormatError` naming file, row (the file's line
number) and column; a file that is not text is one too, never a decoding traceback. A column
the format does not know (a typo such as ``tau_cmd_hipp``) is warned about
(:class:`~hopper_rt.core.errors.LogFormatWarning`), naming the closest known column. NaN and inf
*values* pass through: they are measurements, and the safety layer must see them; a velocity
differentiated from the positions is NaN only at the NaN itself (each finite stretch is
differentiated on its own). What feeds a tick pipeline must be sampled at the control period
(:func:`check_sample_times`: gaps, uneven steps, another rate, time in milliseconds are errors),
or be resampled onto it explicitly (:func:`resample_log`).
"""

from __future__ import annotations

import csv
import difflib
import functools
import json
import math
import os
import signal
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from hopper_rt.core.errors import LogFormatError, LogFormatWarning

__all__ = ["LogWriter", "LogData", "LogSink", "MemoryLog", "read_log", "INTERCHANGE_REQUIRED",
           "INTERCHANGE_OPTIONAL", "LOG_COLUMNS", "KNOWN_COLUMNS", "write_interchange_csv",
           "csv_rows", "check_sample_times", "resample_log", "TRIP_DUMP_TICKS"]

INTERCHANGE_REQUIRED = ("t", "q_hip", "q_knee", "tau_hip", "tau_knee")
INTERCHANGE_OPTIONAL = ("q_rail", "dq_rail", "dq_hip", "dq_knee", "tau_cmd_hip", "tau_cmd_knee",
                        "contact")
LOG_COLUMNS = [
    "t", "t_meas", "q_rail", "q_hip", "q_knee", "dq_rail", "dq_hip", "dq_knee", "tau_hip",
    "tau_knee", "tau_cmd_hip", "tau_cmd_knee", "contact", "tau_out_hip", "tau_out_knee", "phase",
    "y_est", "dy_est", "var_y", "target", "safety_latched", "trip_code", "seq", "lateness_us",
    "compute_us", "driver_us", "var_dy", "b_rail_est",
]
"""Channels of a runtime log (the interchange CSV columns first). ``t`` is the tick's slot on
the control period's grid: a missed slot shows as a gap; ``t_meas`` is the sample's own time."""
KNOWN_COLUMNS = frozenset((*INTERCHANGE_REQUIRED, *INTERCHANGE_OPTIONAL, *LOG_COLUMNS,
                           "tau_applied_hip", "tau_applied_knee", "grf_x", "grf_y",
                           "true_q_hip", "true_q_knee", "true_dq_hip", "true_dq_knee",
                           "step", "pull_hip", "pull_knee", "trip_threshold"))
"""Every column a log of ours or an interchange CSV may have (others are warned about)."""
_ANGLE_COLUMNS = ("q_hip", "q_knee")
_MAX_PLAUSIBLE_RAD = 2 * math.pi
STEP_TOLERANCE = 0.1
"""A sample step may differ from the control period by this fraction of it."""

TRIP_DUMP_TICKS = 200
"""Rows before (and including) a trip that the log writer dumps to ``trip_<n>_tick<k>.csv``."""
TRIP_DUMP_COLUMNS = (("t", "t", 1.0), ("q_hip", "q_hip", 1.0), ("q_knee", "q_knee", 1.0),
                     ("dq_hip", "dq_hip", 1.0), ("dq_knee", "dq_knee", 1.0),
                     ("tau_hip", "tau_hip", 1.0), ("tau_knee", "tau_knee", 1.0),
                     ("cmd_hip", "tau_cmd_hip", 1.0), ("cmd_knee", "tau_cmd_knee", 1.0),
                     ("out_hip", "tau_out_hip", 1.0), ("out_knee", "tau_out_knee", 1.0),
                     ("lateness_s", "lateness_us", 1e-6), ("trip_code", "trip_code", 1.0))
"""Dump column <- log column, scale."""


class LogSink(Protocol):
    """Where the runtime puts its rows: :class:`LogWriter` (a log folder) or :class:`MemoryLog`."""

    columns: list[str]

    def row(self) -> np.ndarray:
        """Return the next row, to be filled in place."""
        ...

    def commit(self) -> None:
        """Publish the row just filled."""
        ...

    def failure(self) -> str:
        """Why the log stopped recording ("" while it records)."""
        ...

    def flush(self) -> None:
        """Hand what was committed to the operating system (where that applies)."""
        ...


class MemoryLog:
    """Rows kept in memory, for the offline studies (the same ``row``/``commit`` as a log).

    Args:
        columns: channel names, in order.
        capacity: rows at most.

    """

    def __init__(self, columns: list[str], capacity: int) -> None:
        self.columns = list(columns)
        self.index = {c: i for i, c in enumerate(self.columns)}
        self.data = np.full((capacity, len(self.columns)), np.nan)
        self.n = 0

    def row(self) -> np.ndarray:
        """Return the next row (IndexError beyond the capacity)."""
        return self.data[self.n]

    def commit(self) -> None:
        """Count the row just filled."""
        self.n += 1

    def commit_rows(self, rows: np.ndarray) -> None:
        """Append filled rows at once (IndexError beyond the capacity)."""
        k = len(rows)
        if self.n + k > len(self.data):
            raise IndexError(f"MemoryLog: {self.n + k} rows, capacity {len(self.data)}")
        self.data[self.n:self.n + k] = rows
        self.n += k

    def failure(self) -> str:
        """Memory does not fail: always ""."""
        return ""

    def flush(self) -> None:
        """Nothing to flush."""

    def column(self, name: str) -> np.ndarray:
        """Return the committed values of channel ``name``."""
        return self.data[: self.n, self.index[name]]


class _TripDumper:
    """Writes the rows around every trip (a rising edge of ``safety_latched``) next to the log.

    The last :data:`TRIP_DUMP_TICKS` rows up to the trip. Runs where the rows are written (the
    writer process), so the dump exists even when the loop's process is killed right after.
    """

    def __init__(self, folder: Path, columns: list[str]) -> None:
        self.folder = folder
        self.latch = columns.index("safety_latched")
        self.pick = [columns.index(src) for _, src, _ in TRIP_DUMP_COLUMNS]
        self.scale = np.array([k for _, _, k in TRIP_DUMP_COLUMNS])
        self.header = ",".join(name for name, _, _ in TRIP_DUMP_COLUMNS)
        self.tail = np.zeros((0, len(columns)))
        self.latched = False
        self.rows = 0
        self.count = 0

    def feed(self, block: np.ndarray) -> None:
        """Look at the next rows (in order)."""
        latched = block[:, self.latch] > 0.5
        prev = np.concatenate(([self.latched], latched[:-1]))
        for e in np.flatnonzero(latched & ~prev):
            rows = np.concatenate((self.tail, block[: e + 1]))[-TRIP_DUMP_TICKS:]
            path = self.folder / f"trip_{self.count}_tick{self.rows + int(e)}.csv"
            try:
                np.savetxt(path, rows[:, self.pick] * self.scale, delimiter=",", fmt="%.9g",
                           comments="", header=self.header)
            except OSError:
                pass  # a full disk: log.bin is the record, and it says so
            self.count += 1
        if len(block):
            self.latched = bool(latched[-1])
        self.tail = np.concatenate((self.tail, block))[-TRIP_DUMP_TICKS:]
        self.rows += len(block)


class LogWriter:
    """Crash-safe log writer; the 1 kHz loop never touches the disk.

    The loop fills rows in place (:meth:`row`, :meth:`commit`). With ``background=True`` (the
    runtime's default) the rows go into a shared-memory ring buffer and a separate *process*
    appends them to ``log.bin`` every ``flush_s`` and flushes them to the operating system: no
    system call, no lock and no thread in the loop's process. If the loop's process dies (even by
    ``kill -9``) the writer notices its parent is gone, drains the ring and exits, so everything
    committed is on disk. With ``background=False`` blocks of ``block_rows`` rows are written by
    the caller itself (simple, for offline use). :func:`read_log` reads ``log.bin`` when no
    ``log.csv`` exists. ``log.csv`` (for PlotJuggler and spreadsheets) is written by the writer
    process as the blocks arrive, on its own CPU, and published at :meth:`close`; inline, it is
    written at :meth:`close`.

    Args:
        folder: the log folder (created).
        columns: channel names, in order.
        meta: metadata written to ``meta.json`` before the first sample.
        block_rows: rows per block (inline mode) and the ring's slack granularity.
        background: use the writer process.
        ring_rows: capacity of the ring buffer (rows); if the writer falls this far behind, rows
            are dropped and counted (the loop never blocks).
        flush_s: the writer process's period.
        csv: write ``log.csv`` (False: ``log.bin`` only, for long runs or timing benchmarks;
            ``hopper log export`` makes the CSV later).
        start_method: how the writer process starts (``multiprocessing``'s ``fork`` or
            ``spawn``; default fork where the OS has it, else spawn).
        trip_dumps: write ``trip_<n>_tick<k>.csv`` (the rows before every trip) where the rows
            are written; needs the runtime's columns (:data:`LOG_COLUMNS`).

    The writer process ignores SIGINT, SIGTERM and SIGHUP: a Ctrl-C or a stop request reaches
    the loop's process, which stops and closes the log; the writer ends when told, or when its
    parent is gone (after draining the ring).

    """

    def __init__(self, folder: str | Path, columns: list[str], meta: dict[str, Any],
                 block_rows: int = 100, background: bool = False, ring_rows: int = 16384,
                 flush_s: float = 0.05, csv: bool = True, start_method: str | None = None,
                 trip_dumps: bool = False) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.columns = list(columns)
        self.index = {c: i for i, c in enumerate(self.columns)}
        meta = {**meta, "columns": self.columns, "binary": "float64 little-endian rows"}
        (self.folder / "meta.json").write_text(json.dumps(meta, indent=2, default=str))
        for stale in ("log.csv", "log.csv.part", "log.bin"):
            (self.folder / stale).unlink(missing_ok=True)
        self.path = self.folder / "log.bin"
        self.background = background
        self.flush_s = flush_s
        self.n = 0
        self.rows_written = 0
        self.closed = False
        self.csv = csv
        self.failed = ""
        """After :meth:`close`: why the log stopped recording early ("" if it did not)."""
        ncol = len(self.columns)
        if background:
            import multiprocessing as mp
            from multiprocessing import shared_memory

            self._shm = shared_memory.SharedMemory(create=True,
                                                   size=8 * (ring_rows * ncol + _CTL_SLOTS))
            buf = np.ndarray((ring_rows * ncol + _CTL_SLOTS,), dtype="<f8", buffer=self._shm.buf)
            buf[:] = 0.0
            self._ctl = buf[:_CTL_SLOTS]  # see _CTL_SLOTS
            self.ring = buf[_CTL_SLOTS:].reshape(ring_rows, ncol)
            self.ring_rows = ring_rows
            self.committed = 0
            # fork where the OS has it (no re-import: the writer is up at once); spawn on
            # Windows (the writer is a module-level function with plain arguments)
            ctx = mp.get_context(start_method or (
                "fork" if "fork" in mp.get_all_start_methods() else "spawn"))
            # typeshed types get_context(str) as BaseContext, which lacks the Process that
            # every start method's context has
            self._wake = ctx.Event()
            """Set by close and commit_rows: the writer's wait between passes ends at once."""
            self._proc = ctx.Process(target=_writer_process, daemon=False,  # type: ignore[attr-defined]
                                     args=(self._shm.name, ring_rows, self.columns,
                                           str(self.path), flush_s, os.getpid(), csv,
                                           trip_dumps, self._wake))
            self._proc.start()
            self.block = self.ring  # rows are views into the ring
        else:
            self._file = open(self.path, "wb")  # noqa: SIM115 - closed in close()
            self.block = np.zeros((block_rows, ncol), dtype="<f8")
            self._dumper = _TripDumper(self.folder, self.columns) if trip_dumps else None

    def row(self) -> np.ndarray:
        """Return the next row, to be filled in place (no allocation)."""
        if self.background:
            return self.ring[self.committed % self.ring_rows]
        r = self.block[self.n]
        self.n += 1
        return r

    def commit(self) -> None:
        """Call after filling a row (background: publishes it; inline: writes full blocks)."""
        if self.background:
            self.committed += 1
            self._ctl[0] = self.committed
        elif self.n == self.block.shape[0]:
            self.flush()

    def commit_rows(self, rows: np.ndarray) -> None:
        """Publish several filled rows at once (a loop that runs as fast as possible).

        Unlike :meth:`commit` this waits while the writer process is a whole ring behind, so
        a replay faster than the disk loses no row (it never waits on a failed or ended
        writer: those rows are dropped and :meth:`failure` says why).
        """
        k = len(rows)
        if not self.background:
            done = 0
            while done < k:
                take = min(k - done, self.block.shape[0] - self.n)
                self.block[self.n:self.n + take] = rows[done:done + take]
                self.n += take
                done += take
                if self.n == self.block.shape[0]:
                    self.flush()
            return
        import time

        ring_rows = self.ring_rows
        if k > ring_rows:
            raise ValueError(f"commit_rows: {k} rows, the ring holds {ring_rows}")
        # the writer takes the slot the loop fills next as in use (commit's one row of slack)
        while (self.committed + k - int(self._ctl[3]) >= ring_rows and self._ctl[2] == 0.0
               and self._proc.is_alive()):
            time.sleep(self.flush_s / 4)
        a = self.committed % ring_rows
        first = min(k, ring_rows - a)
        self.ring[a:a + first] = rows[:first]
        self.ring[:k - first] = rows[first:]
        self.committed += k
        self._ctl[0] = self.committed
        self._wake.set()  # the writer starts on them now, not after its flush_s

    def _reported_failure(self) -> str:
        """Return the failure the writer process flagged (also after it ended), or ""."""
        if self._ctl[2] != 0.0:
            err = Path(str(self.path) + ".error")
            return err.read_text().strip() if err.exists() else "the log writer could not write"
        return ""

    def failure(self) -> str:
        """Tell why the log stopped recording ("" while it records).

        The writer process could not write (disk full, file too large) or is gone. Cheap enough
        to poll every second.
        """
        if not self.background or self.closed:
            return ""
        failed = self._reported_failure()
        if failed:
            return failed
        if not self._proc.is_alive():
            return f"the log writer process ended (exit code {self._proc.exitcode})"
        return ""

    def flush(self) -> None:
        """Inline mode: append the rows collected so far and flush them to the OS."""
        if not self.background and self.n and not self.closed:
            self._file.write(self.block[: self.n].tobytes())
            self._file.flush()
            if self._dumper is not None:
                self._dumper.feed(self.block[: self.n])
            self.rows_written += self.n
            self.n = 0

    def close(self, csv: bool = True) -> None:
        """Drain, close, and write ``log.csv`` (idempotent)."""
        if self.closed:
            return
        csv = csv and self.csv
        streamed = False
        if self.background:
            self.failed = self.failure()
            # the writer process has been writing log.csv block by block: it only finishes it
            self._ctl[1] = _CLOSE_WITH_CSV if csv else _CLOSE_WITHOUT_CSV
            self._wake.set()
            self._proc.join(timeout=60)
            self.failed = self.failed or self._reported_failure()
            dropped = Path(str(self.path) + ".dropped")
            if dropped.exists() and not self.failed:  # the writer fell a whole ring behind
                self.failed = (f"{dropped.read_text().strip()} rows dropped: the log writer "
                               "fell a whole ring behind the loop")
            if self.failed:
                csv = False  # the disk that refused log.bin would refuse log.csv too
            self.rows_written = self.committed
            del self._ctl, self.ring, self.block
            self._shm.close()
            self._shm.unlink()
            streamed = (self.folder / "log.csv").exists()
        else:
            self.flush()
            self._file.close()
        self.closed = True
        if csv and not streamed:
            try:
                _csv_from_bin(self.path, self.columns, self.folder / "log.csv")
            except OSError as err:  # log.bin is the record; `hopper log export` can retry
                self.failed = self.failed or f"log.csv: {err}"
                (self.folder / "log.csv.tmp").unlink(missing_ok=True)

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


_CLOSE_WITH_CSV, _CLOSE_WITHOUT_CSV = 1.0, 2.0
"""Values of the ring's closing flag: the loop's process asks the writer to stop."""

_CTL_SLOTS = 4
"""Control words before the ring: rows committed, closing flag, writer failed, rows the writer
has taken from the ring (written or dropped)."""


class _CsvStream:
    """``log.csv`` written block by block as rows arrive, in the writer process.

    The CSV leaves out channels that were never measured (all NaN, e.g. ``q_rail`` without a
    rail encoder). Which ones those are is decided on the first block; should a left-out channel
    turn finite later, :meth:`finish` rewrites the file from ``log.bin``. Until a clean close the
    rows go to ``log.csv.part``: after a crash, ``log.bin`` is the record.
    """

    def __init__(self, path: Path, columns: list[str], enabled: bool = True) -> None:
        self.enabled = enabled
        """False: not wanted, or stopped after a failed write (never started again)."""
        self.path = path
        self.part = path.with_name(path.name + ".part")
        self.columns = columns
        self.t_col = columns.index("t") if "t" in columns else 0
        self.present: np.ndarray | None = None
        self.seen = np.zeros(len(columns), dtype=bool)
        self.file: Any = None

    def write(self, block: np.ndarray) -> None:
        """Append rows (n, ncol); a failed write drops the CSV (``log.bin`` goes on)."""
        if not self.enabled or not len(block):
            return
        try:
            self._append(block)
        except OSError:
            self.abandon()

    def _append(self, block: np.ndarray) -> None:
        finite = np.isfinite(block).any(axis=0)
        if self.present is None:
            self.present = finite.copy()
            self.present[self.t_col] = True
            self.file = open(self.part, "w", encoding="ascii", newline="")  # noqa: SIM115
            self.file.write(",".join(c for c, keep in zip(self.columns, self.present,
                                                            strict=True) if keep) + "\n")
        self.seen |= finite
        _write_csv_rows(self.file, block[:, self.present])

    def finish(self, bin_path: Path) -> None:
        """Close and publish ``log.csv`` (rewritten from ``log.bin`` if a channel came late)."""
        if self.file is None or self.present is None:
            return
        try:
            self.file.close()
            if (self.seen & ~self.present).any():
                self.part.unlink()
                _csv_from_bin(bin_path, self.columns, self.path)
            else:
                os.replace(self.part, self.path)
        except OSError:  # a full disk at the end: log.bin is the record
            self.file = None
            self.part.unlink(missing_ok=True)
            self.path.with_name(self.path.name + ".tmp").unlink(missing_ok=True)

    def abandon(self) -> None:
        """Close and delete the partial CSV (not wanted, or it could not be written)."""
        self.enabled = False
        if self.file is not None:
            try:
                self.file.close()
            except OSError:
                pass
            self.file = None
            self.part.unlink(missing_ok=True)


def _writer_process(shm_name: str, ring_rows: int, columns: list[str], path: str,
                    flush_s: float, parent_pid: int, stream_csv: bool,
                    trip_dumps: bool, wake: Any) -> None:
    """Run the log writer process: ring buffer -> log.bin, log.csv and the trip dumps.

    Until closed or orphaned.
    """
    from multiprocessing import shared_memory

    for sig in ("SIGINT", "SIGTERM", "SIGHUP"):  # the loop's process decides when to stop
        if hasattr(signal, sig):
            signal.signal(getattr(signal, sig), signal.SIG_IGN)
    dumper = _TripDumper(Path(path).parent, columns) if trip_dumps else None
    try:  # stay off the loop's CPU (the fork inherited its affinity)
        all_cpus = set(range(os.cpu_count() or 1))
        mine = os.sched_getaffinity(0)
        if len(all_cpus) > 1 and len(mine) == 1:
            os.sched_setaffinity(0, all_cpus - mine)
    except (AttributeError, OSError):
        pass
    ncol = len(columns)
    shm = shared_memory.SharedMemory(name=shm_name)
    buf = np.ndarray((ring_rows * ncol + _CTL_SLOTS,), dtype="<f8", buffer=shm.buf)
    ctl, ring = buf[:_CTL_SLOTS], buf[_CTL_SLOTS:].reshape(ring_rows, ncol)
    csv = _CsvStream(Path(path).with_name("log.csv"), columns, enabled=stream_csv)
    done = 0
    dropped = 0
    orphaned = False
    failed = False
    f = open(path, "ab")  # noqa: SIM115 - closed below, also after a failed write
    while True:
        orphaned = os.getppid() != parent_pid
        closing = ctl[1] != 0.0 or orphaned
        committed = int(ctl[0])
        if committed - done > ring_rows:  # overrun: the oldest rows were overwritten
            dropped += committed - done - ring_rows
            done = committed - ring_rows
        while not failed and done < committed:
            a = done % ring_rows
            b = min(ring_rows, a + (committed - done))
            chunk = ring[a:b].copy()
            # the loop never waits: while this copy was taken it may have lapped the ring.
            # Rows before the oldest one it cannot have touched since are dropped, not torn
            # (until it closes it may be filling row `now`, the slot of row now - ring_rows).
            # The close flag is read again first: set before `now` was read, `now` is final.
            ended = closing or ctl[1] != 0.0
            now = int(ctl[0])
            lapped = now - ring_rows + (0 if ended else 1) - done
            if lapped > 0:
                dropped += min(lapped, committed - done)
                done = min(committed, done + lapped)
                if lapped >= b - a:
                    continue
                chunk, a = chunk[lapped:], a + lapped
            try:
                f.write(chunk.tobytes())
                f.flush()  # the binary record first: it is what survives a crash
            except OSError as err:
                # disk full, file too large: say so (the loop polls the flag) and stop; what
                # reached log.bin stays readable
                failed = True
                ctl[2] = 1.0
                try:
                    with open(path + ".error", "w") as g:
                        g.write(f"log writer: {err}; log.bin holds the first {done} rows\n")
                except OSError:
                    pass
                break
            done += b - a
            ctl[3] = done
            if dumper is not None:
                dumper.feed(chunk)
            csv.write(chunk)  # a convenience: a failed CSV write drops only the CSV
        if closing:
            break
        wake.wait(flush_s)  # close and commit_rows set it
        wake.clear()  # (a close after this still ends the loop: ctl[1] is read first)
    try:
        f.close()
    except OSError:
        pass
    if failed:
        csv.abandon()
    elif ctl[1] == _CLOSE_WITH_CSV and not orphaned:
        csv.finish(Path(path))
    elif not orphaned:
        csv.abandon()
    elif csv.file is not None:
        csv.file.close()  # log.csv.part stays next to log.bin, as far as it got
    if dropped:
        try:
            with open(path + ".dropped", "w") as g:
                g.write(f"{dropped}\n")
        except OSError:
            pass
    del ctl, ring, buf
    shm.close()


def _present_columns(cols: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Drop channels that were never measured (all NaN), e.g. q_rail without a rail encoder."""
    return {k: v for k, v in cols.items() if k == "t" or np.any(np.isfinite(v))}


def _read_bin(path: Path, ncols: int) -> np.ndarray:
    raw = np.fromfile(path, dtype="<f8")
    rows = raw.size // ncols  # a partial row at a crash is dropped
    return raw[: rows * ncols].reshape(rows, ncols)


def _bin_columns(bin_path: Path, columns: list[str]) -> dict[str, np.ndarray]:
    """Return the measured channels of ``log.bin`` (those never measured left out)."""
    data = _read_bin(bin_path, len(columns))
    return _present_columns({c: data[:, i] for i, c in enumerate(columns)})


def _csv_from_bin(bin_path: Path, columns: list[str], csv_path: Path) -> None:
    """``log.csv`` from ``log.bin``."""
    write_interchange_csv(csv_path, _bin_columns(bin_path, columns))


@dataclass
class LogData:
    """A log or interchange CSV in memory (SI units).

    Attributes:
        path: where it came from.
        t: times (N,).
        q: positions (N, 3) with q_rail NaN when not logged.
        dq: velocities (N, 3) (differentiated when not logged; dq_rail NaN without q_rail).
        tau: measured hip/knee torques (N, 2).
        tau_cmd: commanded torques (N, 2) or None.
        contact: contact flags (N,) or None.
        columns: every column by name (N,).
        meta: ``meta.json`` content when the log is one of ours.
        differentiated: names of velocity columns computed here.

    """

    path: str
    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    tau: np.ndarray
    tau_cmd: np.ndarray | None
    contact: np.ndarray | None
    columns: dict[str, np.ndarray]
    meta: dict[str, Any] = field(default_factory=dict)
    differentiated: list[str] = field(default_factory=list)

    @property
    def has_rail(self) -> bool:
        """The log has a rail height channel."""
        return bool(np.any(np.isfinite(self.q[:, 0])))

    @property
    def hanging(self) -> bool:
        """The base was clamped (q_rail logged and constant)."""
        if not self.has_rail:
            return False
        r = self.q[:, 0][np.isfinite(self.q[:, 0])]
        return bool(np.ptp(r) < 1e-6)

    def __len__(self) -> int:
        return int(self.t.shape[0])


def _resolve(path: str | Path) -> tuple[Path, dict[str, Any]]:
    p = Path(path)
    meta: dict[str, Any] = {}
    if p.is_dir():
        if (p / "meta.json").exists():
            meta = _read_meta(p / "meta.json")
        if (p / "log.bin").exists() and meta.get("columns"):
            return p / "log.bin", meta  # the exact values (log.csv is a copy for viewers)
        p = p / "log.csv"
    elif (p.parent / "meta.json").exists() and p.name == "log.csv":
        meta = _read_meta(p.parent / "meta.json")
    if not p.exists():
        raise FileNotFoundError(f"{path}: no such log")
    return p, meta


def _read_meta(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise LogFormatError(str(path), f"not a readable meta.json ({err})") from None


def _differentiate(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Differentiate x(t), each finite stretch on its own.

    NaN only where x is NaN (and on stretches of one sample), not spread to the whole column or
    to the neighbours.
    """
    ok = np.isfinite(x)
    if ok.all():
        return np.gradient(x, t)
    out = np.full_like(x, np.nan)
    edges = np.flatnonzero(np.diff(np.concatenate(([False], ok, [False])).astype(int)))
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        if b - a >= 2:
            out[a:b] = np.gradient(x[a:b], t[a:b])
    return out


def read_log(path: str | Path) -> LogData:
    """Read one of our logs (folder or ``log.csv``) or an interchange CSV, validated.

    Raises:
        LogFormatError: missing column, an all-empty/NaN column, a non-numeric cell,
            non-increasing time, or angles that look like degrees.

    """
    p, meta = _resolve(path)
    name = str(p)
    if p.suffix == ".bin":
        cols_meta = meta.get("columns")
        if not cols_meta:
            raise LogFormatError(name, "binary log without a column list in meta.json")
        return _from_columns(name, _bin_columns(p, cols_meta), meta)
    raw = p.read_bytes()
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        bad = raw[err.start:err.start + 1]
        raise LogFormatError(name, f"not a text CSV: byte {err.start} ({bad!r}) "
                                   "is not UTF-8 (a binary file? a log is a folder with log.bin, "
                                   "or a CSV with a header row)") from None
    if "\x00" in text:
        raise LogFormatError(name, "not a text CSV: it contains NUL bytes (a binary file? a log "
                                   "is a folder with log.bin, or a CSV with a header row)")
    reader = csv.reader(text.splitlines())
    try:
        header = [h.strip() for h in next(reader)]
    except StopIteration:
        raise LogFormatError(name, "empty file (no header row)", row=1) from None
    rows = list(reader)
    if len(set(header)) != len(header):
        dup = sorted({h for h in header if header.count(h) > 1})
        raise LogFormatError(name, f"duplicate columns {dup}", row=1)
    for col in INTERCHANGE_REQUIRED:
        if col not in header:
            raise LogFormatError(name, f"missing required column; the header has {header}",
                                 row=1, column=col)
    if not rows:
        raise LogFormatError(name, "no data rows", row=2)
    try:  # fast path: a clean rectangular file (numpy parses the cells)
        data = np.array(rows, dtype=float)
        if data.ndim != 2 or data.shape[1] != len(header):
            raise ValueError("ragged")
    except ValueError:
        data = _parse_cells(name, header, rows)
    cols = {h: data[:, j] for j, h in enumerate(header)}
    if not meta:
        _warn_unknown_columns(name, header)
    return _from_columns(name, cols, meta)


def _warn_unknown_columns(name: str, header: list[str]) -> None:
    for h in header:
        if h not in KNOWN_COLUMNS:
            near = difflib.get_close_matches(h, sorted(KNOWN_COLUMNS), n=1)
            hint = f" (did you mean '{near[0]}'?)" if near else ""
            warnings.warn(LogFormatWarning(f"{name}, column '{h}': not an interchange or log "
                                           f"column; it is ignored{hint}"), stacklevel=3)


def _parse_cells(name: str, header: list[str], rows: list[list[str]]) -> np.ndarray:
    """Cell by cell (empty cells are NaN), naming the row and column of the first bad cell."""
    data = np.full((len(rows), len(header)), np.nan)
    for i, r in enumerate(rows):
        line = i + 2
        if len(r) != len(header):
            raise LogFormatError(name, f"{len(r)} cells, the header has {len(header)}", row=line)
        for j, cell in enumerate(r):
            cell = cell.strip()
            if cell == "":
                continue
            try:
                data[i, j] = float(cell)
            except ValueError:
                raise LogFormatError(name, f"not a number: {cell!r}", row=line,
                                     column=header[j]) from None
    return data


def _from_columns(name: str, cols: dict[str, np.ndarray], meta: dict[str, Any]) -> LogData:
    for col in INTERCHANGE_REQUIRED:
        if col not in cols:
            raise LogFormatError(name, f"missing required column; the file has {list(cols)}",
                                 row=1, column=col)
    if len(cols["t"]) == 0:
        raise LogFormatError(name, "no data rows", row=2)
    for h, x in cols.items():
        if (h in INTERCHANGE_REQUIRED or h in INTERCHANGE_OPTIONAL) and not np.any(np.isfinite(x)):
            raise LogFormatError(name, "column is entirely empty or NaN", column=h)
    t = cols["t"]
    bad_t = np.flatnonzero(~np.isfinite(t))
    if bad_t.size:
        raise LogFormatError(name, "time is empty or not finite", row=int(bad_t[0]) + 2,
                             column="t")
    dt = np.diff(t)
    nonmono = np.flatnonzero(dt <= 0)
    if nonmono.size:
        k = int(nonmono[0]) + 1
        raise LogFormatError(name, f"time is not increasing ({t[k - 1]:.6g} s then {t[k]:.6g} s)",
                             row=k + 2, column="t")
    for h in _ANGLE_COLUMNS:
        x = cols[h]
        finite = x[np.isfinite(x)]
        if finite.size and np.max(np.abs(finite)) > _MAX_PLAUSIBLE_RAD:
            k = int(np.flatnonzero(np.abs(x) > _MAX_PLAUSIBLE_RAD)[0])
            raise LogFormatError(
                name, f"value {x[k]:.4g} is beyond 2 pi: this column looks like degrees, "
                      "the interchange CSV is in radians", row=k + 2, column=h)
    n = len(t)
    q = np.full((n, 3), np.nan)
    q[:, 1] = cols["q_hip"]
    q[:, 2] = cols["q_knee"]
    if "q_rail" in cols:
        q[:, 0] = cols["q_rail"]
    dq = np.full((n, 3), np.nan)
    differentiated = []
    for k, nm in enumerate(("dq_rail", "dq_hip", "dq_knee")):
        if nm in cols:
            dq[:, k] = cols[nm]
        elif np.any(np.isfinite(q[:, k])):
            dq[:, k] = _differentiate(t, q[:, k])
            differentiated.append(nm)
    tau = np.column_stack((cols["tau_hip"], cols["tau_knee"]))
    tau_cmd = None
    if "tau_cmd_hip" in cols and "tau_cmd_knee" in cols:
        tau_cmd = np.column_stack((cols["tau_cmd_hip"], cols["tau_cmd_knee"]))
    contact = cols.get("contact")
    return LogData(path=name, t=t, q=q, dq=dq, tau=tau, tau_cmd=tau_cmd, contact=contact,
                   columns=cols, meta=meta, differentiated=differentiated)


def write_interchange_csv(path: str | Path, columns: dict[str, np.ndarray]) -> Path:
    """Write columns (name -> (N,) array) as an interchange CSV."""
    p = Path(path)
    names = list(columns)
    data = np.column_stack([np.asarray(columns[k], dtype=float) for k in names])
    tmp = p.with_suffix(p.suffix + ".tmp")
    with open(tmp, "w", encoding="ascii", newline="") as f:
        f.write(",".join(names) + "\n")
        _write_csv_rows(f, data)
    os.replace(tmp, p)
    return p


def _write_csv_rows(f: Any, data: np.ndarray) -> None:
    """Rows of a 2-D table, as :func:`csv_rows` formats them."""
    f.write(csv_rows(data))


def csv_rows(data: np.ndarray, compiled: bool | None = None) -> str:
    """The CSV text of a 2-D table's rows: each value as ``repr(float)`` writes it.

    That is the shortest text that reads back as the same double. The compiled formatter
    (``csv_rows`` in the C++ terms' extension) writes the same text ~10x faster, so the log
    writer keeps up with a replay.

    Args:
        data: the rows (n, columns), converted to float64.
        compiled: None, whichever is built; True, the compiled one (``RuntimeError`` if it is
            not built); False, the Python path.

    """
    fmt = _csv_formatter() if compiled is not False else None
    if fmt is not None:
        return fmt(np.asarray(data, dtype="<f8"))
    if compiled:
        raise RuntimeError("the compiled CSV formatter is not built (the C++ terms' extension)")
    return "".join(",".join(map(repr, row)) + "\n" for row in np.asarray(data, float).tolist())


@functools.cache
def _csv_formatter() -> Callable[[np.ndarray], str] | None:
    """The compiled CSV formatter, or None (not built, or the Python path was asked for)."""
    from hopper_rt.core.compiled import terms_core

    mod, _ = terms_core()
    return getattr(mod, "csv_rows", None)


def check_sample_times(log: LogData, period_s: float) -> None:
    """Refuse a log that is not sampled at the control period, naming file and row.

    A replay feeds one row per tick: a gap, uneven steps or another sample rate would run the
    controller and the supervisor on a time that is not the rig's. Our own logs are exempt
    (their ``t`` shows missed slots as gaps on purpose).

    Raises:
        LogFormatError: time in milliseconds, another sample rate, a gap over 1.5 periods, or a
            step off the period by more than :data:`STEP_TOLERANCE` of it.

    """
    t = log.t
    if len(t) < 2:
        return
    dt = np.diff(t)
    ms = period_s * 1e3
    med = float(np.median(dt))
    if abs(med - period_s) > STEP_TOLERANCE * period_s:
        if abs(med * 1e-3 - period_s) <= STEP_TOLERANCE * period_s:
            raise LogFormatError(log.path, f"time steps of {med:g} look like milliseconds; the "
                                           "interchange CSV's t is in seconds", row=3, column="t")
        raise LogFormatError(log.path, f"sampled every {med * 1e3:.4g} ms, the control period is "
                                       f"{ms:g} ms: resample it onto the period (hopper replay "
                                       "--resample) or record at the control period",
                             row=3, column="t")
    bad = np.flatnonzero(np.abs(dt - period_s) > STEP_TOLERANCE * period_s)
    if bad.size:
        k = int(bad[0])
        step = float(dt[k])
        if step > 1.5 * period_s:
            what = (f"a gap of {step * 1e3:.4g} ms ({round(step / period_s) - 1} missing "
                    f"samples) between t = {t[k]:.6g} s and {t[k + 1]:.6g} s")
        else:
            what = f"an uneven time step of {step * 1e3:.4g} ms"
        raise LogFormatError(log.path, f"{what}; the control period is {ms:g} ms (resample "
                                       "with hopper replay --resample if that is intended)",
                             row=k + 3, column="t")


def resample_log(log: LogData, period_s: float) -> LogData:
    """Interpolate the log linearly onto the control period's grid.

    The contact is held from the previous sample; only the interchange columns are kept.
    """
    t = log.t
    grid = t[0] + period_s * np.arange(int(math.floor((t[-1] - t[0]) / period_s + 1e-9)) + 1)
    prev = np.clip(np.searchsorted(t, grid, side="right") - 1, 0, len(t) - 1)
    cols: dict[str, np.ndarray] = {"t": grid}
    for name in (*INTERCHANGE_REQUIRED, *INTERCHANGE_OPTIONAL):
        if name == "t" or name not in log.columns:
            continue
        x = log.columns[name]
        cols[name] = x[prev] if name == "contact" else np.interp(grid, t, x)
    return _from_columns(f"{log.path} (resampled to {period_s * 1e3:g} ms)", cols, {})
