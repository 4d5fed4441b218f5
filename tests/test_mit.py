import pytest

from hopper_rt.drivers.mit import (
    AK80_6,
    Ranges,
    Special,
    make_command,
    make_reply,
    make_special,
    parse_command,
    parse_reply,
)


def test_golden_bytes():
    # zero everything inside symmetric ranges: mid-scale codes
    assert make_command(0.0, 0.0, 0.0, 0.0, 0.0).hex() == "7fff7ff0000007ff"
    assert make_command(12.5, 50.0, 500.0, 5.0, 18.0).hex() == "ffffffffffffffff"
    assert make_command(-12.5, -50.0, 0.0, 0.0, -18.0).hex() == "0000000000000000"
    assert make_special(Special.ENTER_MOTOR_MODE).hex() == "fffffffffffffffc"
    assert make_reply(3, 0.0, 0.0, 0.0).hex() == "037fff7ff7ff"


@pytest.mark.parametrize("r", [Ranges(), AK80_6])
def test_round_trip_within_one_count(r):
    cmd = dict(p=1.234, v=-3.5, kp=20.0, kd=0.8, t=2.5)
    back = parse_command(make_command(**cmd, r=r), r)
    for k, v in cmd.items():
        lo, hi = getattr(r, k)
        bits = 16 if k == "p" else 12
        assert back[k] == pytest.approx(v, abs=(hi - lo) / ((1 << bits) - 1))
    rep = parse_reply(make_reply(2, 0.5, 1.0, -1.5, r), r)
    assert rep["id"] == 2 and rep["p"] == pytest.approx(0.5, abs=1e-3)
    assert rep["t"] == pytest.approx(-1.5, abs=(r.t[1] - r.t[0]) / 4095)


def test_saturation_and_malformed_frames():
    assert parse_command(make_command(99.0, 0, 0, 0, 0))["p"] == pytest.approx(12.5)
    with pytest.raises(ValueError, match="8 bytes"):
        parse_command(b"\x00\x01")
    with pytest.raises(ValueError, match="6 bytes"):
        parse_reply(b"\x01")
