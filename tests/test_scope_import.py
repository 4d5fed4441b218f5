import os
from pathlib import Path

import numpy as np
import pytest

from hopper_rt.core.errors import LogFormatError
from hopper_rt.logs.scope import DEFAULT_MAP, import_scope
from hopper_rt.logs.store import read_log

HEADER = ["Name\tHopperScope", "File\tC:\\scope\\hopper.tcscopex",
          "StartTime\t133795000000000000", "EndTime\t133795000100000000", ""]


def _scope(tmp_path, channels, n=200):
    names = "\t".join(f"Name\t{c}" for c in channels)
    sym = "\t".join(f"SymbolName\tGVL_Hopper.stState.{c}" for c in channels)
    dtype = "\t".join("Data-Type\tREAL64" for _ in channels)
    st = "\t".join("SampleTime[ms]\t1" for _ in channels)
    lines = HEADER + [names, sym, dtype, st, ""]
    for i in range(n):
        vals = []
        for k, _ in enumerate(channels):
            vals += [f"{i}", f"{0.001 * i * (k + 1):.6f}"]
        lines.append("\t".join(vals))
    p = tmp_path / "scope.csv"
    p.write_text("\n".join(lines) + "\n")
    return p


def test_scope_export_becomes_an_interchange_log(tmp_path):
    p = _scope(tmp_path, ["fPosHip", "fPosKnee", "fTauHip", "fTauKnee", "nContact"])
    out = import_scope(p, tmp_path / "log.csv", scales={"q_hip": 0.5})
    log = read_log(out)
    assert len(log) == 200
    np.testing.assert_allclose(np.diff(log.t), 1e-3, atol=1e-9)
    assert log.q[10, 1] == pytest.approx(0.5 * 0.010)  # scaled
    assert log.tau[10, 1] == pytest.approx(0.040)


def test_missing_channel_is_named(tmp_path):
    p = _scope(tmp_path, ["fPosHip", "fPosKnee", "fTauHip"])
    with pytest.raises(LogFormatError, match="tau_knee.*fTauKnee"):
        import_scope(p, tmp_path / "log.csv")


# --- the sample export shipped in tests/data (the README's import-scope line uses it) -----------
SAMPLE = Path(__file__).parent / "data" / "twincat_scope_hanging.csv"
SAMPLE_HIDDEN = {"joint_coulomb": {"hip": 3.0, "knee": 7.0}}
SAMPLE_STEP_MS = 2


def write_scope_sample(path):
    """A TwinCAT Scope View CSV export of the hanging leg (4 s, every 2 ms) with a hidden joint
    Coulomb friction, on the channel names of the PLC reference program (``ST_HopperState``):
    the file a user gets from the rig's Scope, to rehearse import-scope -> compare."""
    from hopper_rt.calib.synth import synthesize
    from hopper_rt.robots import load_robot

    rf = load_robot("ghent")
    cols = synthesize(rf.robot, rf.controller, "hanging", 4.0, 7, SAMPLE_HIDDEN,
                      limits=rf.safety.stage("ground"))
    take = slice(None, None, SAMPLE_STEP_MS)  # the simulator steps at 1 ms
    channels = [(DEFAULT_MAP[c], cols[c][take]) for c in DEFAULT_MAP if c in cols]
    n = len(channels[0][1])
    lines = ["Name\tHopperScope", "File\tC:\\TwinCAT\\Scope\\hopper_hanging.tcscopex",
             "StartTime\t133795000000000000", f"EndTime\t{133795000000000000 + n * 20000}", ""]
    for key, fmt in (("Name", "{c}"), ("SymbolName", "GVL_Hopper.stState.{c}"),
                     ("Data-Type", "{d}"), ("SampleTime[ms]", f"{SAMPLE_STEP_MS}")):
        lines.append("\t".join(f"{key}\t" + fmt.format(c=c, d="UINT8" if c[0] == "n" else "REAL64")
                               for c, _ in channels))
    lines.append("")
    for i in range(n):
        cells = []
        for c, x in channels:
            cells += [f"{i * SAMPLE_STEP_MS}", f"{x[i]:.0f}" if c[0] == "n" else f"{x[i]:.7g}"]
        lines.append("\t".join(cells))
    Path(path).write_text("\n".join(lines) + "\n")
    return Path(path)


def test_default_channel_names_are_the_plc_reference_program_s():
    from hopper_rt.drivers.ads_layout import STATE

    assert set(DEFAULT_MAP.values()) <= set(STATE.names())


def test_sample_scope_export_is_current_and_imports(tmp_path):
    fresh = write_scope_sample(tmp_path / "scope.csv")
    if os.environ.get("HOPPER_REGENERATE_DATA"):
        SAMPLE.write_text(fresh.read_text())
    shipped = read_log(import_scope(SAMPLE, tmp_path / "shipped.csv"))
    again = read_log(import_scope(fresh, tmp_path / "fresh.csv"))
    assert len(shipped) == 4000 // SAMPLE_STEP_MS
    np.testing.assert_allclose(np.diff(shipped.t), SAMPLE_STEP_MS * 1e-3, rtol=1e-9)
    for col in ("q_hip", "q_knee", "dq_hip", "dq_knee", "tau_hip", "tau_knee"):
        np.testing.assert_allclose(shipped.columns[col], again.columns[col], rtol=1e-5,
                                   atol=1e-6, err_msg=f"{col}: regenerate with "
                                   "HOPPER_REGENERATE_DATA=1 python -m pytest "
                                   "tests/test_scope_import.py")
    # a hanging log: the leg swings, the measured torque carries the hidden friction
    assert np.ptp(shipped.q[:, 1]) > 0.2 and np.ptp(shipped.tau[:, 1]) > 5.0
