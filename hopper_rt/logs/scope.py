"""TwinCAT Scope CSV exports as logs (read with ``pytcs``), for replay and calibration.

``hopper log import-scope SCOPE.csv --map q_hip=fPosHip,q_knee=fPosKnee,... -o log.csv``
maps Scope channels onto interchange-CSV columns (``--scale`` multiplies, e.g. a motor-side
channel by 1/19), puts them on the first mapped channel's time base and writes an interchange
CSV, validated by the same reader as every other log.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hopper_rt.core.errors import LogFormatError, MissingDependencyError, UsageError
from hopper_rt.logs.store import read_log, write_interchange_csv

__all__ = ["import_scope", "DEFAULT_MAP", "parse_pairs"]

DEFAULT_MAP = {"q_hip": "fPosHip", "q_knee": "fPosKnee", "dq_hip": "fVelHip",
               "dq_knee": "fVelKnee", "tau_hip": "fTauHip", "tau_knee": "fTauKnee",
               "contact": "nContact"}
"""Channel names of the PLC reference program (``ST_HopperState``)."""


def parse_pairs(text: str | None, what: str) -> dict[str, str]:
    """``a=b,c=d`` -> {a: b, c: d}."""
    out: dict[str, str] = {}
    for item in filter(None, (x.strip() for x in (text or "").split(","))):
        k, eq, v = item.partition("=")
        if not eq:
            raise UsageError(f"--{what}: expected column=value, got {item!r}")
        out[k.strip()] = v.strip()
    return out


def import_scope(path: str | Path, out: str | Path, mapping: dict[str, str] | None = None,
                 scales: dict[str, float] | None = None,
                 hanging_height_m: float | None = None) -> Path:
    """Convert a Scope export to an interchange CSV; returns the written path.

    Args:
        path: the Scope View CSV export.
        out: the interchange CSV to write.
        mapping: interchange column -> Scope channel (default :data:`DEFAULT_MAP`).
        scales: factors per interchange column (e.g. 1/19 for a motor-side channel).
        hanging_height_m: the base was clamped at this height (a hanging test): a constant
            ``q_rail`` is written, which is how the interchange CSV says "hanging" [m].

    """
    try:
        import pytcs
    except ModuleNotFoundError as err:
        raise MissingDependencyError(
            "TwinCAT Scope import needs pytcs: pip install 'hopper_rt[scope]'") from err
    mapping = dict(DEFAULT_MAP if mapping is None else mapping)
    if not Path(path).is_file():
        raise FileNotFoundError(f"{path}: no such file")
    try:
        sf = pytcs.ScopeFile(str(path))
        names = dict(sf.items())
    except (IndexError, ValueError, KeyError, UnicodeDecodeError) as err:
        with open(path, encoding="utf-8", errors="replace") as f:
            first = f.readline().strip()
        hint = (" (it looks like an interchange CSV already: replay and calibration read it "
                "as it is)" if first.startswith("t,") else "")
        raise LogFormatError(str(path), "not a TwinCAT Scope CSV export: its header has no "
                             f"'Name', 'StartTime', channel and 'SampleTime' rows{hint} "
                             f"(pytcs: {type(err).__name__}: {err})", row=1) from err
    present = {col: ch for col, ch in mapping.items() if ch in names}
    for col in ("q_hip", "q_knee", "tau_hip", "tau_knee"):
        if col not in present:
            raise LogFormatError(str(path), f"no Scope channel for required column '{col}' "
                                 f"(looked for {mapping.get(col)!r}; channels: {sorted(names)})",
                                 column=col)
    df = sf.as_pandas()
    t_index = df.index
    t = (t_index - t_index[0]).total_seconds().to_numpy()
    cols: dict[str, np.ndarray] = {"t": t}
    for col, ch in present.items():
        x = df[ch].to_numpy(dtype=float)
        cols[col] = x * float((scales or {}).get(col, 1.0))
    if "contact" in cols:
        cols["contact"] = (cols["contact"] != 0).astype(float)
    if hanging_height_m is not None:
        cols["q_rail"] = np.full(len(t), float(hanging_height_m))
    written = write_interchange_csv(out, cols)
    read_log(written)  # the same validation as every log (units, time, empty columns)
    return written
