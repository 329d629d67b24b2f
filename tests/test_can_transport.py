"""CanTransport at bus level, on every interface present (virtual always, vcan0 if any)."""

from __future__ import annotations

import threading

import can
import pytest

from youbot_hil.common.errors import BusError, ConfigError, MailboxError
from youbot_hil.driver import can_codec as cc
from youbot_hil.driver.bus import open_bus, parse_bus_url
from youbot_hil.driver.can_transport import CanTransport
from youbot_hil.driver.process_image import ControllerMode, JointCommand, JointStatus
from youbot_hil.driver.tmcl import MailboxReply, TmclParam, get_param


def _send(bus: can.BusABC, frame: tuple[int, bytes]) -> None:
    bus.send(can.Message(arbitration_id=frame[0], data=frame[1], is_extended_id=False))


def test_commands_go_out_as_frames(bus_pair: tuple[can.BusABC, can.BusABC]) -> None:
    host, dev = bus_pair
    t = CanTransport(host, owns_bus=False)
    t.send_commands({5: JointCommand(ControllerMode.VELOCITY, 100), 6: JointCommand(0)})
    got = [dev.recv(1.0), dev.recv(1.0)]
    assert [(m.arbitration_id, bytes(m.data)) for m in got if m] == [
        (0x105, b"\x64\0\0\0\x02"),
        (0x106, b"\0\0\0\0\0"),
    ]
    assert t.stats.frames_sent == 2
    assert t.stats.bits_sent == 2 * 105


def test_status_frames_merge_and_status_closes_update(
    bus_pair: tuple[can.BusABC, can.BusABC],
) -> None:
    host, dev = bus_pair
    t = CanTransport(host, owns_bus=False)
    full = JointStatus(1, 2, 3, 0x200, target_position=4, target_current=5,
                       target_velocity=6, ramp_velocity=7)  # fmt: skip
    _send(dev, cc.encode_flags(5, 0x200))
    _send(dev, cc.encode_targets(5, full))
    _send(dev, cc.encode_ramp(5, full))
    assert t.receive(timeout=0.2) == {}  # no STATUS yet: not an update
    _send(dev, cc.encode_status(5, full))
    assert t.receive(expect=[5], timeout=1.0) == {5: full}
    assert t.receive() == {}  # consumed
    assert t.latest(5) == full and t.latest(6) is None
    _send(dev, cc.encode_flags(5, 0x10200))  # a FLAGS frame alone: latest() has it
    _send(dev, cc.encode_command(5, JointCommand(ControllerMode.VELOCITY, 9)))  # no image
    _send(dev, cc.encode_command(6, JointCommand(ControllerMode.VELOCITY, 9)))
    assert t.receive(timeout=0.2) == {}
    assert t.latest(5) == JointStatus(1, 2, 3, 0x10200, 4, 5, 6, 7)
    assert t.latest(6) is None  # a COMMAND of another master is no status


def test_bad_and_foreign_frames_are_counted_not_raised(
    bus_pair: tuple[can.BusABC, can.BusABC],
) -> None:
    host, dev = bus_pair
    t = CanTransport(host, owns_bus=False)
    dev.send(can.Message(arbitration_id=0x185, data=b"\x01", is_extended_id=False))
    dev.send(can.Message(arbitration_id=0x7F0, data=b"", is_extended_id=False))
    dev.send(can.Message(arbitration_id=0x1234567, data=b"", is_extended_id=True))
    _send(dev, cc.encode_status(6, JointStatus(9, 0, 0, 0)))
    assert t.receive(expect=[6], timeout=1.0) == {6: JointStatus(9, 0, 0, 0)}
    assert t.stats.decode_errors == 2
    assert t.stats.foreign_frames == 1


def _answer_mailbox(dev: can.BusABC, status: int) -> None:
    msg = dev.recv(2.0)
    if msg is None:
        return
    frame = cc.decode_frame(msg.arbitration_id, msg.data)
    if isinstance(frame, cc.MailboxRequestFrame):
        reply = MailboxReply(status, frame.request.command, frame.request.type, 100)
        _send(dev, cc.encode_mailbox_reply(frame.node, reply))


@pytest.mark.parametrize(("status", "ok"), [(100, True), (3, False)])
def test_mailbox_round_trip(bus_pair: tuple[can.BusABC, can.BusABC], status: int, ok: bool) -> None:
    host, dev = bus_pair
    t = CanTransport(host, owns_bus=False)
    peer = threading.Thread(target=_answer_mailbox, args=(dev, status))
    peer.start()
    try:
        if ok:
            reply = t.mailbox(7, get_param(TmclParam.MOTOR_CONTROLLER_TIMEOUT), timeout=2.0)
            assert reply.value == 100
        else:
            with pytest.raises(MailboxError, match=r"node 7.*WRONG_TYPE"):
                t.mailbox(7, get_param(TmclParam.MOTOR_CONTROLLER_TIMEOUT), timeout=2.0)
    finally:
        peer.join()


def test_mailbox_timeout_names_the_node(bus_pair: tuple[can.BusABC, can.BusABC]) -> None:
    t = CanTransport(bus_pair[0], owns_bus=False)
    with pytest.raises(MailboxError, match="node 8: no reply"):
        t.mailbox(8, get_param(TmclParam.MAX_CURRENT), timeout=0.05)
    assert t.stats.mailbox_timeouts == 1


def test_bus_urls() -> None:
    url = parse_bus_url("udp_multicast:ff15:7079:7468:6f6e:6465:6d6f:6d63:6173")
    assert url.channel == "ff15:7079:7468:6f6e:6465:6d6f:6d63:6173"
    assert parse_bus_url("pcan:PCAN_USBBUS1,bitrate=1000000").options == {"bitrate": 1000000}
    with pytest.raises(ConfigError, match="INTERFACE:CHANNEL"):
        parse_bus_url("vcan0")
    with pytest.raises(ConfigError, match="unknown python-can interface"):
        parse_bus_url("nosuch:x")
    with pytest.raises(BusError, match="cannot open bus socketcan:nosuchcan9"):
        open_bus("socketcan:nosuchcan9")


def _status(bus: can.BusABC, node: int, position: int) -> None:
    arb, data = cc.encode_status(node, JointStatus(position, 100, 10, 0))
    bus.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False))


def test_a_late_status_is_not_a_second_answer(bus_pair: tuple[can.BusABC, can.BusABC]) -> None:
    """Two COMMANDs, two STATUS frames in one receive (the first one came late): one answer
    per command, no twin. One COMMAND answered twice, differently: a second answer."""
    host, device = bus_pair
    t = CanTransport(host)
    command = {5: JointCommand(ControllerMode.VELOCITY, 1)}
    t.send_commands(command)
    t.send_commands(command)
    _status(device, 5, 1000)
    _status(device, 5, 1010)
    t.receive(expect=(5,), timeout=0.5)
    assert t.report.answers == {5: 1}
    t.send_commands(command)
    _status(device, 5, 2000)
    _status(device, 5, 2500)  # a second controller with node number 5
    t.receive(expect=(5,), timeout=0.5)
    assert t.report.answers == {5: 2}
