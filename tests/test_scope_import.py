import numpy as np
import pytest

from hopper_rt.core.errors import LogFormatError
from hopper_rt.logs.scope import import_scope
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
