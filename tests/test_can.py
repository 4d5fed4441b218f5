"""The CAN driver against simulated moteus servos on the python-can virtual bus; frames built
and parsed by the moteus package."""

import math
import time

import can
import numpy as np
import pytest
from moteus import protocol

from hopper_rt.core.clock import FakeClock
from hopper_rt.core.sim import SimOptions, Simulator
from hopper_rt.core.types import Command
from hopper_rt.drivers.can import CanDriver
from hopper_rt.drivers.can_sim import SimServos, make_reply
from hopper_rt.drivers.moteus_frames import MoteusProtocol
from hopper_rt.robots import load_robot

GOLDEN_POSITION_FRAME = ("01000a0c06200000c07f000000000000c03f0000000000000000000020410d27cd"
                         "cc4c3d11001f01130d")


def test_golden_bytes_of_the_command_frame():
    import moteus

    c = moteus.Controller(id=1)
    cmd = c.make_position(position=math.nan, velocity=0.0, feedforward_torque=1.5,
                          kp_scale=0.0, kd_scale=0.0, maximum_torque=10.0,
                          watchdog_timeout=0.05, query=True)
    assert cmd.data.hex() == GOLDEN_POSITION_FRAME
    assert MoteusProtocol.arbitration_id(cmd) == 0x8001  # reply requested, source 0, servo 1
    parsed = protocol.parse_registers(cmd.data).command
    assert parsed[protocol.Register.COMMAND_FEEDFORWARD_TORQUE] == 1.5


def test_reply_frames_parse_with_moteus():
    query = [(0, 0), (1, 3), (2, 3), (3, 3), (13, 0), (14, 0), (15, 0)]
    data = make_reply(query, {0: 10, 1: 0.25, 2: -0.5, 3: 1.5, 13: 24.0, 14: 30.0, 15: 0})
    assert data.hex() == "21000a2f010000803e000000bf0000c03f230d301e00"
    assert protocol.parse_registers(data).response[protocol.Register.POSITION] == 0.25


WATCHDOG_S = 0.25
"""The servo-side watchdog the test rig's driver asks for (the driver's default is 50 ms)."""


@pytest.fixture
def rig(request):
    channel = f"test-{request.node.name}"
    rf = load_robot("dfki")
    sim = Simulator(rf.robot, SimOptions(actuator_limits="torque", clamped=True))
    sim.reset(np.array([0.5, 0.4, -0.8]))
    servos = SimServos({"interface": "virtual", "channel": channel}, sim,
                       joint_ratio=(1.0, 2.0)).start()
    # generous reply window and servo watchdog: the simulated servos are a thread of this
    # process, on a machine whose 2 cores may be running 4 test processes and a compiler (a
    # 2000-tick run once lost a reply within 20 ms that way, on the pure Python path)
    drv = CanDriver(interface="virtual", channel=channel, joint_ratio=(1.0, 2.0),
                    reply_timeout_s=0.25, watchdog_timeout_s=WATCHDOG_S)
    drv.open()
    yield drv, servos, sim, rf
    drv.close()
    servos.stop()


def _ticks(drv, n, tau=(0.0, 0.0)):
    c = Command()
    c.tau_nm[:] = tau
    for _ in range(n):
        drv.read()
        drv.write(c)
    return drv.read()


def test_units_are_converted_at_the_driver_edge(rig):
    drv, servos, sim, _ = rig
    m = _ticks(drv, 20, tau=(0.02, -0.04))
    assert m.fault == ""
    # the knee servo turns twice per knee turn (belt): rad at the joint, N m at the joint
    # (a reply is the servo's state when it was asked: within one tick of the plant's)
    assert m.q[1] == pytest.approx(sim.q[2], abs=2e-3)
    assert m.q[0] == pytest.approx(sim.q[1], abs=2e-3)
    assert m.tau_nm[1] == pytest.approx(-0.04, abs=1e-6)
    assert servos.torque[1] == pytest.approx(-0.04)  # applied at the joint


@pytest.mark.parametrize("inject,words", [
    ("silent", "silent"), ("fault", "fault 33: motor driver fault"),
    ("malformed", "malformed reply"), ("timeout", "timeout mode"),
])
def test_servo_faults_become_named_driver_faults(rig, inject, words):
    drv, servos, _, _ = rig
    assert _ticks(drv, 5).fault == ""
    if inject == "silent":
        servos.silent.add(2)
    elif inject == "fault":
        servos.fault[2] = 33
    elif inject == "malformed":
        servos.malformed.add(2)
    else:
        time.sleep(WATCHDOG_S + 0.15)  # no command within the servo watchdog
    m = _ticks(drv, 2)
    assert words in m.fault and "servo 2" in m.fault


def test_samples_are_stamped_by_the_injected_clock(rig):
    # before: the CAN driver's clock was reads x 1 ms, whatever the period or a missed slot
    drv, _, _, _ = rig
    clock = FakeClock(5_000_000_000)
    drv.use_clock(clock)
    drv._t0_ns = None  # the first read after the clock change is t = 0
    c = Command()
    t = []
    for step_ns in (2_000_000, 2_000_000, 7_000_000):
        t.append(drv.read().t_s)
        drv.write(c)
        clock.advance(step_ns)
    t.append(drv.read().t_s)
    assert t == pytest.approx([0.0, 0.002, 0.004, 0.011])


def test_unknown_driver_options_are_an_error():
    # before: drivers swallowed unknown keyword arguments, so a misspelled option was ignored
    with pytest.raises(TypeError, match="reply_timout_s"):
        CanDriver(interface="virtual", channel="x", reply_timout_s=0.01)
    from hopper_rt.drivers import open_driver

    with pytest.raises(TypeError, match="timeout_msec"):
        open_driver("ads", timeout_msec=50)


def test_full_pipeline_trips_safely_on_a_fault(rig):
    import dataclasses

    from hopper_rt.control.controller import Phase
    from hopper_rt.runtime.loop import MonotonicClock
    from hopper_rt.runtime.pipeline import build_runtime

    drv, servos, sim, rf = rig
    # as fast as the servos answer: the simulated servos are a thread of this process, and a
    # deadline spin would compete with them for the interpreter lock (README, CAN rehearsal)
    rt = build_runtime(rf, drv, limits=dataclasses.replace(rf.safety.stage("ground"),
                                                           overrun_trip_ticks=100),
                       clock=MonotonicClock(), realtime=False)
    rt.start(Phase.FLIGHT, height_m=0.5)
    sup = rt.supervisor
    stats = rt.run(duration_s=2.0)
    assert stats.ticks == 2000 and not sup.latched, [f.as_dict() for f in sup.faults[:2]]
    assert abs(sim.q[1] - rf.controller.flight.angle_rad) < 0.1  # the flight PD holds the leg
    servos.silent.add(1)
    rt.run(duration_s=0.05)
    assert sup.latched and sup.first_fault.code.name == "DRIVER"
    assert "servo 1 silent" in sup.first_fault.detail


def test_raw_frames_recorded_and_decoded_again(tmp_path, request):
    channel = f"rec-{request.node.name}"
    rf = load_robot("dfki")
    sim = Simulator(rf.robot, SimOptions(actuator_limits="torque", clamped=True))
    sim.reset(np.array([0.5, 0.4, -0.8]))
    servos = SimServos({"interface": "virtual", "channel": channel}, sim).start()
    path = tmp_path / "traffic.blf"
    drv = CanDriver(interface="virtual", channel=channel, reply_timeout_s=0.5,
                    record_to=str(path))
    drv.open()
    m = _ticks(drv, 30)
    drv.close()
    servos.stop()
    frames = list(can.LogReader(str(path)))
    replies = [f for f in frames if (f.arbitration_id >> 8) & 0x7F == 2 and f.is_fd]
    assert len(frames) >= 60 and replies
    last = protocol.parse_registers(bytes(replies[-1].data)).response
    assert last[protocol.Register.POSITION] * 2 * math.pi == pytest.approx(m.q[1], abs=1e-5)


@pytest.mark.parametrize("inject", [None, "silent", "malformed"])
def test_mit_protocol_on_the_virtual_bus(request, inject):
    channel = f"mit-{request.node.name}"
    rf = load_robot("dfki")
    sim = Simulator(rf.robot, SimOptions(actuator_limits="torque", clamped=True))
    sim.reset(np.array([0.5, 0.4, -0.8]))
    servos = SimServos({"interface": "virtual", "channel": channel}, sim,
                       can_protocol="mit").start()
    drv = CanDriver(interface="virtual", channel=channel, protocol="mit", reply_timeout_s=0.5)
    with drv:
        m = _ticks(drv, 20, tau=(0.02, -0.03))
        assert m.fault == ""
        assert m.q[0] == pytest.approx(sim.q[1], abs=2e-3)  # 16-bit position over +-12.5 rad
        assert m.tau_nm[1] == pytest.approx(-0.03, abs=0.01)  # 12-bit torque over +-12 N m
        if inject == "silent":
            servos.silent.add(2)
            assert "motor 2 silent" in _ticks(drv, 2).fault
        elif inject == "malformed":
            servos.malformed.add(1)
            assert "motor 1: malformed reply" in _ticks(drv, 2).fault
    servos.stop()


@pytest.mark.parametrize("proto", ["moteus", "mit"])
def test_recorded_traffic_replays_through_the_same_decoder(tmp_path, request, proto):
    from hopper_rt.drivers.can_replay import CanReplayDriver

    channel = f"rep-{request.node.name}"
    rf = load_robot("dfki")
    sim = Simulator(rf.robot, SimOptions(actuator_limits="torque", clamped=True))
    sim.reset(np.array([0.5, 0.4, -0.8]))
    servos = SimServos({"interface": "virtual", "channel": channel}, sim,
                       can_protocol=proto).start()
    path = tmp_path / "traffic.blf"
    live = []
    # a reply timeout far beyond a loaded machine's delay: every tick gets its replies
    with CanDriver(interface="virtual", channel=channel, reply_timeout_s=2.0,
                   record_to=str(path), protocol=proto) as drv:
        c = Command()
        c.tau_nm[:] = (0.02, -0.03)
        drv.read()
        for _ in range(40):
            drv.write(c)
            m = drv.read()
            live.append(m.q.copy())
    servos.stop()
    rep = CanReplayDriver(path, protocol=proto)
    assert len(rep.ticks) >= 40
    with rep:
        seen = []
        while not rep.done:
            seen.append(rep.read().q.copy())
            rep.write(Command())
    np.testing.assert_allclose(seen[-1], live[-1], atol=1e-9)
