"""Export a log to MCAP for Foxglove (``hopper log export LOG --to mcap``).

MCAP is Foxglove's native container; the file is written with the ``mcap`` library (Foxglove's
own). Each tick becomes one JSON message per topic, described by a JSON Schema, so Foxglove's
Plot, Raw Messages and State Transitions panels read it without a plug-in:

=====================  ==========================================================================
topic                  fields
=====================  ==========================================================================
``/hopper/joints``     q, dq, measured torque, commanded torque before and after the safety layer
``/hopper/rail``       rail height and speed (simulator truth or encoder), contact
``/hopper/estimator``  height, velocity, their variances, the Kalman filter's rail friction
``/hopper/controller`` phase (number and name), apex target
``/hopper/safety``     latch and trip code (number and name)
``/hopper/timing``     sample time stamp and sequence, lateness, compute and driver time
``/hopper/other``      any other channel of the log
=====================  ==========================================================================

Message times are the log's start time (``meta.json``) plus ``t``; logs without a start time
(an interchange CSV) start at 0. Missing values (NaN) are written as ``null``. The log's metadata
(robot, driver, software version, robot file) is an MCAP metadata record named ``hopper``.
"""

from __future__ import annotations

import datetime as dt
import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from hopper_rt.core.errors import MissingDependencyError

__all__ = ["TOPICS", "write_mcap"]

TOPICS: dict[str, tuple[str, ...]] = {
    "/hopper/joints": ("q_hip", "q_knee", "dq_hip", "dq_knee", "tau_hip", "tau_knee",
                       "tau_cmd_hip", "tau_cmd_knee", "tau_out_hip", "tau_out_knee"),
    "/hopper/rail": ("q_rail", "dq_rail", "contact"),
    "/hopper/estimator": ("y_est", "dy_est", "var_y", "var_dy", "b_rail_est"),
    "/hopper/controller": ("phase", "target"),
    "/hopper/safety": ("safety_latched", "trip_code"),
    "/hopper/timing": ("t_meas", "seq", "lateness_us", "compute_us", "driver_us"),
}
"""Which log channels go to which topic (channels the log lacks are left out)."""

_NAMED = {"phase": "phase_name", "trip_code": "trip_name"}
"""Integer channels that also get their name as a string field."""


def _names() -> dict[str, dict[int, str]]:
    from hopper_rt.control.controller import Phase
    from hopper_rt.safety import TripCode

    return {"phase": {int(p): p.name for p in Phase},
            "trip_code": {int(c): c.name for c in TripCode}}


def _start_ns(meta: dict[str, Any]) -> int:
    text = meta.get("start_time")
    if not text:
        return 0
    try:
        start = dt.datetime.fromisoformat(str(text))
    except ValueError:
        return 0
    if start.tzinfo is None:
        start = start.replace(tzinfo=dt.timezone.utc)
    epoch = dt.datetime(1970, 1, 1, tzinfo=dt.timezone.utc)
    return (start - epoch) // dt.timedelta(microseconds=1) * 1000


def _schema(topic: str, fields: list[str]) -> bytes:
    props: dict[str, Any] = {}
    for f in fields:
        props[f] = {"type": ["number", "null"]}
        if f in _NAMED:
            props[_NAMED[f]] = {"type": ["string", "null"]}
    return json.dumps({"title": topic, "type": "object", "properties": props}).encode()


def write_mcap(target: str | Path, columns: dict[str, np.ndarray], meta: dict[str, Any],
               progress: Callable[[float], None] | None = None) -> Path:
    """Write ``columns`` (name -> (N,) array, ``t`` [s] among them) to ``target``."""
    try:
        from mcap.writer import Writer
    except ModuleNotFoundError as err:
        raise MissingDependencyError("MCAP export needs the mcap package: pip install mcap"
                                     ) from err
    target = Path(target)
    t = np.asarray(columns["t"], dtype=float)
    # integer nanoseconds: an epoch time in float64 would round to 256 ns
    stamps = (_start_ns(meta) + np.round(t * 1e9).astype(np.int64)).tolist()
    taken = {f for fields in TOPICS.values() for f in fields}
    other = tuple(k for k in columns if k != "t" and k not in taken)
    topics = {**TOPICS, "/hopper/other": other}
    names = _names()
    tmp = target.with_name(target.name + ".tmp")
    with open(tmp, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="hopper_rt")
        plan = []
        for topic, wanted in topics.items():
            fields = [c for c in wanted if c in columns]
            if not fields:
                continue
            sid = w.register_schema(name=topic, encoding="jsonschema",
                                    data=_schema(topic, fields))
            cid = w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
            # plain floats, NaN -> None (JSON has no NaN)
            data = [[None if not math.isfinite(x) else x
                     for x in np.asarray(columns[c], dtype=float).tolist()] for c in fields]
            plan.append((cid, fields, data))
        n = len(stamps)
        every = max(1, n // 100)
        for i, stamp in enumerate(stamps):
            for cid, fields, data in plan:
                msg = {}
                for c, values in zip(fields, data, strict=True):
                    x = values[i]
                    msg[c] = x
                    if c in _NAMED:
                        msg[_NAMED[c]] = None if x is None else names[c].get(int(x), str(x))
                w.add_message(channel_id=cid, log_time=stamp, publish_time=stamp, sequence=i,
                              data=json.dumps(msg, allow_nan=False).encode())
            if progress is not None and i % every == 0:
                progress(i / n)
        w.add_metadata("hopper", {k: v if isinstance(v, str) else json.dumps(v, default=str)
                                  for k, v in meta.items()})
        w.finish()
    tmp.replace(target)
    return target
