"""EtherCAT transport: exact bytes, and the transport against a stand-in youBot chain.

Real SOEM against the emulated chain (discovery, 1 kHz, lost link, recovery after a replug
or a power cycle, the timeout latch and SAP 158, TMCL) is tested in
``test_ethercat_emulator.py``. The stand-in stays for what the emulator cannot show: exact
cycle counts without a thread, the exact mailbox bytes a request becomes, foreign or
misconfigured chains, silent mailboxes.
"""

from __future__ import annotations

import math
import struct
import time

import pytest
from ethercat_standin import StandinMaster, StandinSlave, foreign_chain, youbot_chain
from hypothesis import given, settings
from hypothesis import strategies as st

from youbot_hil.common.errors import BusError, EtherCATError, FrameError, MailboxError
from youbot_hil.driver.ethercat import (
    ChainLayout,
    EthercatTransport,
    LinkState,
    ModuleAddress,
    decode_firmware,
    decode_reply,
    encode_request,
)
from youbot_hil.driver.ethercat.soem import OP_STATE, SAFEOP_STATE
from youbot_hil.driver.process_image import (
    STOP_COMMAND,
    ControllerMode,
    JointCommand,
    JointStatus,
    StatusFlag,
)
from youbot_hil.driver.tmcl import (
    MailboxRequest,
    TmclCommand,
    TmclParam,
    clear_timeout_flag,
    get_param,
    set_param,
)

ALL_NODES = (1, 2, 3, 4, 5, 6, 7, 8, 9)
TICKS_PER_CYCLE_AT_600RPM = 40  # 600 rpm = 10 rev/s = 40000 ticks/s -> 40 per 1 ms cycle


def open_transport(master: StandinMaster, **kwargs: object) -> EthercatTransport:
    kwargs.setdefault("start", False)
    return EthercatTransport("eth0", master=master, **kwargs)  # type: ignore[arg-type]


def run(t: EthercatTransport, n: int) -> None:
    for _ in range(n):
        t.cycle()


# --- exact bytes -------------------------------------------------------------------------
def test_command_image_bytes() -> None:
    assert JointCommand(ControllerMode.VELOCITY, 1000).pack() == bytes.fromhex("e803000002")
    assert JointCommand(ControllerMode.POSITION, -2).pack() == bytes.fromhex("feffffff01")
    assert STOP_COMMAND.pack() == bytes.fromhex("0000000002")


def test_status_image_bytes() -> None:
    status = JointStatus(1, -1, 300, 0x18000, 2, 3, 4, 5)
    assert status.pack() == bytes.fromhex(
        "01000000ffffffff2c0100000080010002000000030000000400000005000000"
    )


def test_mailbox_request_bytes() -> None:
    assert encode_request(set_param(TmclParam.MOTOR_CONTROLLER_TIMEOUT, 100)) == bytes(
        [1, 5, 90, 0, 0, 0, 0, 100]
    )
    assert encode_request(clear_timeout_flag()) == bytes([1, 5, 158, 0, 0, 0, 0, 0])
    assert encode_request(get_param(TmclParam.MAX_CURRENT)) == bytes([1, 6, 6, 0, 0, 0, 0, 0])
    assert encode_request(set_param(4, -1, motor=1), ModuleAddress.GRIPPER) == bytes(
        [2, 5, 4, 1, 0xFF, 0xFF, 0xFF, 0xFF]
    )
    assert encode_request(set_param(6, 0x01020304)) == bytes([1, 5, 6, 0, 1, 2, 3, 4])


def test_mailbox_reply_decoding() -> None:
    request = get_param(TmclParam.MAX_CURRENT)
    reply = decode_reply(bytes([2, 1, 100, 6, 0, 0, 0x07, 0xD0]), request)
    assert (reply.status, reply.command, reply.type, reply.value) == (100, 6, 6, 2000)
    assert reply.ok
    negative = decode_reply(bytes([2, 1, 100, 6, 0xFF, 0xFF, 0xFF, 0xFE]), request)
    assert negative.value == -2
    assert not decode_reply(bytes([2, 1, 3, 6, 0, 0, 0, 0]), request).ok
    with pytest.raises(FrameError, match="expected 6"):
        decode_reply(bytes([2, 1, 100, 5, 0, 0, 0, 0]), request)
    with pytest.raises(FrameError, match="8 bytes"):
        decode_reply(bytes([2, 1, 100]), request)


def test_firmware_reply_decoding() -> None:
    fw = decode_firmware(b"1610V200")
    assert (fw.controller, fw.version, fw.text) == (1610, 200, "1610V200")
    assert decode_firmware(b"174V12\0\0").version == 12
    with pytest.raises(FrameError):
        decode_firmware(bytes([2, 1, 100, 136, 0, 0, 0, 0]))


@settings(max_examples=200, deadline=None)
@given(
    command=st.integers(0, 255),
    type_=st.integers(0, 255),
    motor=st.integers(0, 255),
    value=st.integers(-(2**31), 2**31 - 1),
    module=st.integers(0, 255),
)
def test_request_encoding_is_the_official_layout(
    command: int, type_: int, motor: int, value: int, module: int
) -> None:
    data = encode_request(MailboxRequest(command, type_, motor, value), module)
    assert data[:4] == bytes([module, command, type_, motor])
    assert data[4:] == (value & 0xFFFFFFFF).to_bytes(4, "big")


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=16))
def test_reply_decoding_never_crashes(data: bytes) -> None:
    try:
        reply = decode_reply(data, get_param(1))
    except FrameError:
        return
    assert reply.command == 6 and reply.value == struct.unpack(">i", data[4:8])[0]


# --- discovery and refusal -----------------------------------------------------------
def test_full_youbot_maps_nodes_to_positions() -> None:
    master = StandinMaster(youbot_chain())
    t = open_transport(master)
    assert t.chain.positions == {n: n for n in ALL_NODES}
    assert t.nodes == ALL_NODES
    assert master.opened == "eth0"
    assert all(s.actual == OP_STATE for s in master.chain)
    assert all(s.output == STOP_COMMAND.pack() for s in master.chain)
    t.close()


def test_junction_without_process_data_is_skipped() -> None:
    chain = youbot_chain()
    chain.insert(4, StandinSlave("KR-845 junction", 0, 0, None))
    t = open_transport(StandinMaster(chain))
    assert t.chain.positions[4] == 4 and t.chain.positions[5] == 6
    assert t.chain.positions[9] == 10
    t.close()


def test_foreign_chain_is_refused_with_what_was_found() -> None:
    master = StandinMaster(foreign_chain())
    with pytest.raises(EtherCATError, match="not the expected youBot chain") as err:
        open_transport(master)
    assert "EK1100" in str(err.value) and "EL2008" in str(err.value)
    assert master.closed


def test_wrong_count_is_refused() -> None:
    master = StandinMaster(youbot_chain(base=False))
    with pytest.raises(EtherCATError, match="5 controllers, need 9") as err:
        open_transport(master)
    assert "TMCM-1610" in str(err.value)


def test_wrong_process_data_size_is_refused() -> None:
    chain = youbot_chain()
    chain[6] = StandinSlave("TMCM-1610", 5, 16, None)
    with pytest.raises(EtherCATError, match="process data of #7"):
        open_transport(StandinMaster(chain))


def test_arm_controller_in_base_place_is_refused() -> None:
    chain = youbot_chain(base=False) + youbot_chain(arm=False)
    with pytest.raises(EtherCATError, match="TMCM-1632"):
        open_transport(StandinMaster(chain))


def test_no_slaves_and_no_permission_are_clear() -> None:
    empty = StandinMaster([])
    with pytest.raises(EtherCATError, match="no slaves found"):
        open_transport(empty)
    denied = StandinMaster(youbot_chain(), open_error="could not open interface eth0")
    with pytest.raises(EtherCATError, match="CAP_NET_RAW"):
        open_transport(denied)


# --- cyclic exchange -----------------------------------------------------------------------
def test_cyclic_exchange_integrates_velocity_commands() -> None:
    master = StandinMaster(youbot_chain())
    t = open_transport(master)
    t.send_commands({5: JointCommand(ControllerMode.VELOCITY, 600)})
    run(t, 100)
    statuses = t.receive(expect=ALL_NODES)
    assert set(statuses) == set(ALL_NODES)
    assert statuses[5].position == 100 * TICKS_PER_CYCLE_AT_600RPM
    assert statuses[5].velocity == 600
    assert statuses[5].flags & StatusFlag.VELOCITY_MODE
    assert statuses[1].position == 0
    assert t.receive() == {}  # consumed
    assert t.cycle_stats.cycles == 100 and t.cycle_stats.wkc_failures == 0
    assert t.cycle_stats.last_wkc == t.cycle_stats.expected_wkc == 27
    assert t.stats.frames_sent == t.stats.frames_received == 100
    t.close()


def test_working_counter_failures_are_counted_and_publish_nothing() -> None:
    master = StandinMaster(youbot_chain())
    t = open_transport(master)
    master.lose_frames(5)
    run(t, 5)
    assert t.receive() == {}
    assert (t.cycle_stats.wkc_failures, t.cycle_stats.no_frame) == (5, 5)
    master.cut(8)  # slaves 8 and 9 vanish: 7 x 3 of 27
    run(t, 3)
    assert t.cycle_stats.last_wkc == 21
    assert t.cycle_stats.wkc_failures == 8 and t.cycle_stats.no_frame == 5
    assert t.cycle_stats.max_consecutive_failures == 8
    assert t.receive() == {}
    master.reconnect()
    run(t, 1)
    assert t.cycle_stats.consecutive_failures == 0
    assert set(t.receive()) == set(ALL_NODES)
    assert t.link is LinkState.UP
    t.close()


def test_unknown_node_is_refused() -> None:
    t = open_transport(StandinMaster(youbot_chain(base=False)),
                       layout=ChainLayout(base=False))  # fmt: skip
    with pytest.raises(BusError, match="node 1 is not on this chain"):
        t.send_commands({1: STOP_COMMAND})
    with pytest.raises(MailboxError, match="node 1 is not on this chain"):
        t.mailbox(1, get_param(1))
    t.close()


# --- lost connection and recovery ------------------------------------------------------
def lose_link(master: StandinMaster, t: EthercatTransport) -> None:
    master.cut(1)
    run(t, 100)
    assert t.link is LinkState.UP  # 100 failed cycles are not yet a loss (KUKA: > 100)
    run(t, 1)
    assert t.link is LinkState.LOST


def test_lost_connection_after_more_than_100_failed_cycles() -> None:
    master = StandinMaster(youbot_chain())
    t = open_transport(master)
    t.send_commands({5: JointCommand(ControllerMode.VELOCITY, 600)})
    lose_link(master, t)
    assert t.cycle_stats.connection_losses == 1
    assert t.armed == frozenset()
    assert all(s.output == STOP_COMMAND.pack() for s in master.chain)
    with pytest.raises(BusError, match="lost"):
        t.send_commands({5: JointCommand(ControllerMode.VELOCITY, 600)})
    t.send_commands({5: STOP_COMMAND})  # the stop path stays open
    assert any("lost after 101 failed cycles" in e for e in t.events())
    t.close()


def recover(master: StandinMaster, t: EthercatTransport, power_cycled: bool) -> None:
    master.reconnect(power_cycled=power_cycled)
    for _ in range(1000):
        t.cycle()
        if t.link is LinkState.UP:
            return
    pytest.fail(f"no recovery: {t.events()}")


def test_recovery_acknowledges_watchdog_errors_and_needs_reenable() -> None:
    master = StandinMaster(youbot_chain())
    t = open_transport(master, recovery_every=10)
    t.send_commands({5: JointCommand(ControllerMode.VELOCITY, 600)})
    run(t, 10)
    lose_link(master, t)
    run(t, 50)
    assert all(s.actual == SAFEOP_STATE | 0x10 for s in master.chain)  # watchdog tripped
    recover(master, t, power_cycled=False)
    assert t.cycle_stats.recoveries == 1
    assert any("ack" in e for e in t.events())
    status = t.receive(expect=ALL_NODES)
    assert all(status[n].flags & StatusFlag.TIMEOUT for n in ALL_NODES)
    moving = JointCommand(ControllerMode.VELOCITY, 600)
    with pytest.raises(BusError, match="disarmed"):
        t.send_commands({5: moving})
    assert t.reenable() == list(ALL_NODES)
    assert t.armed == frozenset(ALL_NODES)
    t.send_commands({5: moving})
    before = t.latest(5)
    run(t, 10)
    after = t.latest(5)
    assert before is not None and after is not None
    assert after.position - before.position == 10 * TICKS_PER_CYCLE_AT_600RPM
    assert not after.flags & StatusFlag.TIMEOUT
    t.close()


def test_clearing_one_timeout_flag_rearms_only_that_node() -> None:
    master = StandinMaster(youbot_chain())
    t = open_transport(master, recovery_every=10)
    lose_link(master, t)
    recover(master, t, power_cycled=False)
    t.mailbox(6, clear_timeout_flag())
    assert t.armed == frozenset({6})
    t.send_commands({6: JointCommand(ControllerMode.VELOCITY, 10)})
    with pytest.raises(BusError, match="node 7: disarmed"):
        t.send_commands({7: JointCommand(ControllerMode.VELOCITY, 10)})
    t.close()


def test_reenable_refused_while_lost() -> None:
    master = StandinMaster(youbot_chain())
    t = open_transport(master)
    lose_link(master, t)
    with pytest.raises(EtherCATError, match="link is lost"):
        t.reenable()
    t.close()


# --- mailbox -----------------------------------------------------------------------------
def test_mailbox_parameters_over_ethercat() -> None:
    master = StandinMaster(youbot_chain())
    t = open_transport(master)
    ctrl = master.chain[4].controller
    assert ctrl is not None
    fw = t.firmware_version(5)
    assert (fw.controller, fw.version) == (1610, 200)
    version = t.mailbox(1, MailboxRequest(TmclCommand.FIRMWARE_VERSION, 0, 0, 0))
    assert version.ok and version.value == 200 and t.firmware[1].controller == 1632
    t.set_max_current(5, 1.5)
    assert ctrl.requests[-1] == bytes([1, 5, 6, 0, 0, 0, 0x05, 0xDC])
    assert ctrl.max_current_ma == 1500 and t.max_current(5) == 1.5
    t.set_controller_timeout(5, 0.05)
    assert ctrl.requests[-1] == bytes([1, 5, 90, 0, 0, 0, 0, 50])
    assert ctrl.timeout_ms == 50 and t.controller_timeout(5) == 0.05
    with pytest.raises(MailboxError, match="refused with status WRONG_TYPE"):
        t.mailbox(5, get_param(77))
    t.mailbox(9, set_param(4, 1234, motor=1), module=ModuleAddress.GRIPPER)
    assert master.chain[8].controller is not None
    assert master.chain[8].controller.gripper[(5, 1)] == 1234
    t.close()


def test_mailbox_timeout_and_small_mailboxes() -> None:
    master = StandinMaster(youbot_chain(mailbox_size=8))
    t = open_transport(master)
    assert t.mailbox(2, get_param(TmclParam.MOTOR_CONTROLLER_TIMEOUT)).value == 100
    master.chain[2].mailbox_silent = True
    with pytest.raises(MailboxError, match=r"node 3: .*no reply"):
        t.mailbox(3, get_param(6), timeout=0.01)
    assert t.stats.mailbox_timeouts == 1
    master.cut(4)
    with pytest.raises(MailboxError, match="node 4"):
        t.mailbox(4, get_param(6), timeout=0.01)
    t.close()


# --- thread and close ------------------------------------------------------------------
def test_exchange_thread_and_close() -> None:
    master = StandinMaster(youbot_chain())
    t = EthercatTransport("eth0", master=master)  # type: ignore[arg-type]
    assert t.running
    statuses = t.receive(expect=ALL_NODES, timeout=5.0)
    assert set(statuses) == set(ALL_NODES)
    t.send_commands({5: JointCommand(ControllerMode.VELOCITY, 600)})
    assert t.mailbox(5, get_param(TmclParam.MAX_CURRENT), timeout=1.0).value == 2000
    # a period needs two cycles: on a loaded machine the above may all fit in the first
    until = time.monotonic() + 5.0  # the receive timeout above: it held under any load
    while t.cycle_stats.cycles < 2 and time.monotonic() < until:
        time.sleep(0.001)
    t.close()
    assert not t.running and master.closed and t.link is LinkState.CLOSED
    assert all(s.output == STOP_COMMAND.pack() for s in master.chain)
    assert master.state == SAFEOP_STATE
    assert t.cycle_stats.cycles > 0 and t.cycle_stats.period_mean > 0
    with pytest.raises(BusError, match="closed"):
        t.send_commands({5: STOP_COMMAND})
    t.close()  # idempotent, never raises


def test_gripper_requests_go_to_the_gripper_module() -> None:
    master = StandinMaster(youbot_chain())
    t = open_transport(master)
    ctrl = master.chain[8].controller
    assert ctrl is not None
    t.mailbox(9, MailboxRequest(TmclCommand.MVP, 0, 0, 33000))  # never a joint-5 move
    assert ctrl.requests[-1] == bytes([2, 4, 0, 0, 0, 0, 0x80, 0xE8])
    t.mailbox(9, get_param(TmclParam.ACTUAL_POSITION, 1))
    assert ctrl.requests[-1][:4] == bytes([2, 6, 1, 1])
    t.mailbox(9, get_param(TmclParam.MAX_CURRENT))
    assert ctrl.requests[-1][:4] == bytes([1, 6, 6, 0])
    t.close()


def test_arm_and_base_share_one_transport_at_their_own_rates() -> None:
    """One chain, one transport, two devices (as `youbot-hil agent` composes them): the arm
    reads five times as often as the base, and neither takes the other's statuses."""
    from youbot_hil.driver.devices import Arm, Base, DeviceState

    t = open_transport(StandinMaster(youbot_chain()))
    arm, base = Arm(t), Base(t)
    arm.configure()
    base.configure()
    now = 0.0
    for k in range(60):  # 0.24 s: 4 exchanges (1 kHz) per arm tick (250 Hz)
        run(t, 4)
        now += 0.004
        arm.read(now)
        if k % 5 == 0:
            base.read(now)
    assert arm.state is DeviceState.CONFIGURED, arm.fault
    assert base.state is DeviceState.CONFIGURED, base.fault
    assert not any(math.isnan(q) for q in base.joint_state.positions)  # statuses arrived
    base.read(now)
    assert t.receive(expect=(1, 2, 3, 4)) == {}  # the base's were consumed by the base
    run(t, 1)
    assert set(t.receive(expect=(5, 6))) == {5, 6}
    assert set(t.receive()) == {1, 2, 3, 4, 7, 8, 9}  # the rest stayed for their reader
    t.close()


def test_a_lost_read_in_a_mailbox_exchange_is_repeated_never_the_request() -> None:
    """SOEM repeats a mailbox datagram that came back unanswered; the transport repeats
    its register reads: a status read lost and the reply's read lost while the reply
    still waits: the request reaches the controller once, the reply arrives. A lost answer
    to the request's write is an error (the write may have arrived: never sent twice), and
    so is a reply lost after the slave handed it out, not a hang."""
    from ethercat_standin import WkcError

    master = StandinMaster(youbot_chain())
    t = open_transport(master)
    slave = master.chain[6]
    ctrl = slave.controller
    assert ctrl is not None
    t.mailbox(7, get_param(TmclParam.MAX_CURRENT))  # the mailbox setup is read once, here
    real_fprd, real_fpwr = slave._fprd, slave._fpwr
    lose = {"status": 1, "write": 0, "reply": 1}

    def fprd(address: int, size: int, timeout_us: int = 2000) -> bytes:
        kind = "reply" if size == slave.mailbox_size else "status"
        if lose[kind]:
            lose[kind] -= 1
            raise WkcError()
        return real_fprd(address, size, timeout_us)

    def fpwr(address: int, data: bytes, timeout_us: int = 2000) -> int:
        real_fpwr(address, data, timeout_us)
        if lose["write"]:
            lose["write"] -= 1
            raise WkcError()  # it arrived; its answer did not
        return 1

    slave._fprd, slave._fpwr = fprd, fpwr  # type: ignore[method-assign]
    before = len(ctrl.requests)
    assert t.mailbox(7, get_param(TmclParam.MAX_CURRENT), timeout=1.0).value == 2000
    assert len(ctrl.requests) == before + 1 and lose == {"status": 0, "write": 0, "reply": 0}

    lose["write"] = 1
    with pytest.raises(MailboxError, match="mailbox access failed"):
        t.mailbox(7, get_param(TmclParam.MAX_CURRENT), timeout=0.5)
    assert len(ctrl.requests) == before + 2  # it arrived, once

    def reply_gone(address: int, size: int, timeout_us: int = 2000) -> bytes:
        if size == slave.mailbox_size:
            real_fprd(address, size, timeout_us)  # the slave hands the reply out...
            raise WkcError()  # ...and the frame carrying it back is lost
        return real_fprd(address, size, timeout_us)

    slave._fprd = reply_gone  # type: ignore[method-assign]
    with pytest.raises(MailboxError, match="reply was lost"):
        t.mailbox(7, get_param(TmclParam.MAX_CURRENT), timeout=0.5)
    t.close()
