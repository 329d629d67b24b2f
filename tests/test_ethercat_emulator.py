"""The emulated youBot EtherCAT chain: its codec and rules, and real SOEM against it.

Part 1 needs nothing: exact bytes of the datagram codec, property tests of its round trip,
the ESC's working-counter and state-machine rules, the SII image, fault parsing.

Part 2 runs real SOEM (pysoem, through ``EthercatTransport``) on ``veth0`` inside a private
network namespace against ``youbot-hil sim --ethercat veth1`` in its own process (pysoem
holds the GIL in config_map / state_check / _fprd, so the emulator cannot be a thread of
the master's process). Assertions count cycles and frames; waits are bounded only to fail
instead of hanging, never asserted on.
"""

from __future__ import annotations

import importlib.util
import itertools
import json
import queue
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from conftest import StallWatch, assert_timing_stop, exit_code
from hypothesis import given, settings
from hypothesis import strategies as st
from netns import EMULATOR_IF, MASTER_IF, NetNamespace, unavailable_reason

from youbot_hil.common.errors import BusError, ConfigError, EtherCATError, FrameError
from youbot_hil.driver.ethercat import ChainLayout, EthercatTransport, LinkState
from youbot_hil.driver.process_image import ControllerMode, JointCommand, JointStatus, StatusFlag
from youbot_hil.driver.tmcl import TmclParam, clear_timeout_flag, get_param, set_param
from youbot_hil.sim_backend.ethercat import ChainSpec, EmulatedChain, EthercatFaults, build_chain
from youbot_hil.sim_backend.ethercat.esc import AL_INVALID_CHANGE, INIT, PREOP, SAFEOP
from youbot_hil.sim_backend.ethercat.frame import (
    Command,
    Datagram,
    MacHeader,
    decode_datagrams,
    decode_frame,
    encode_datagrams,
    encode_frame,
    scan,
)
from youbot_hil.sim_backend.ethercat.sii import build_image
from youbot_hil.sim_backend.ethercat.youbot_slaves import controller_identity

HDR = MacHeader(b"\xff" * 6, b"\x01" * 6)
TIMEOUT_FLAG = int(StatusFlag.TIMEOUT)


# --- part 1: codec -------------------------------------------------------------------------
def test_datagram_exact_bytes() -> None:
    # BRD of 2 bytes at register 0x0130 (AL status), index 7: what SOEM's readstate sends
    payload = encode_datagrams([Datagram.physical(Command.BRD, 7, 0, 0x0130, b"\0\0")])
    assert payload == bytes.fromhex("0e100707000030010200000000000000")
    frame = encode_frame(HDR, [Datagram(Command.LRW, 1, 0x00010000, b"\xaa", wkc=3)])
    assert frame[:14] == b"\xff" * 6 + b"\x01" * 6 + b"\x88\xa4"
    assert frame[14:29] == bytes.fromhex("0d100c010000010001000000aa0300")
    assert len(frame) == 60  # padded to the Ethernet minimum


def test_two_datagrams_set_the_more_bit_on_the_first_only() -> None:
    payload = encode_datagrams(
        [
            Datagram.physical(Command.FPRD, 1, 0x1001, 0x0130, b"\0" * 2),
            Datagram.physical(Command.FPRD, 1, 0x1002, 0x0130, b"\0" * 2),
        ]
    )
    assert struct.unpack_from("<H", payload, 2 + 6)[0] == 0x8002
    assert struct.unpack_from("<H", payload, 2 + 14 + 6)[0] == 0x0002


datagrams = st.lists(
    st.builds(Datagram, st.integers(0, 14), st.integers(0, 255), st.integers(0, 2**32 - 1),
              st.binary(max_size=64), st.integers(0, 0xFFFF), st.integers(0, 0xFFFF),
              st.booleans()),
    min_size=1, max_size=8,
)  # fmt: skip


@given(datagrams)
def test_codec_round_trip(dgs: list[Datagram]) -> None:
    assert decode_datagrams(encode_datagrams(dgs)) == dgs
    header, back = decode_frame(encode_frame(HDR, dgs))
    assert header == HDR and back == dgs


@given(st.binary(max_size=120))
@settings(max_examples=300)
def test_bad_frames_are_counted_never_crash(junk: bytes) -> None:
    chain = EmulatedChain(build_chain(ChainSpec()))
    frame = b"\xff" * 12 + b"\x88\xa4" + junk
    buf = bytearray(frame)
    try:
        scan(buf, len(buf))
        valid = True
    except FrameError:
        valid = False
    answered = chain.process(buf, len(buf), 0.0)
    assert answered == valid
    assert chain.stats.bad_frames == (0 if valid else 1)


BOGUS = b"\xff" * 12 + b"\x88\xa4" + b"\xff\x17" + b"\0" * 20  # says 2047 bytes, has 20
FOREIGN = b"\xff" * 12 + b"\x08\x00" + b"\0" * 30  # IPv4


hostile = st.builds(
    Datagram,
    st.integers(0, 15),
    st.integers(0, 255),
    st.tuples(st.integers(-12, 12), st.sampled_from([0x0010, 0x0120, 0x0502, 0x0600, 0x0610,
                                                     0x0800, 0x0808, 0x0810, 0x0900, 0x1000,
                                                     0x1080, 0x1100, 0x1FF0, 0xFFF0]),
              st.integers(0, 20)).map(lambda t: (t[0] & 0xFFFF) | ((t[1] + t[2]) & 0xFFFF) << 16),
    st.binary(min_size=0, max_size=40),
    wkc=st.just(0),
    irq=st.just(0),
    circulating=st.just(False),
)  # fmt: skip


@given(st.lists(st.lists(hostile, min_size=1, max_size=6), min_size=1, max_size=12))
@settings(max_examples=150, deadline=None)
def test_any_datagrams_leave_the_chain_serving(frames: list[list[Datagram]]) -> None:
    """Registers, sync managers, FMMUs, mailboxes written with anything: no exception."""
    chain = EmulatedChain(build_chain(ChainSpec()))
    _addressed(chain)
    now = 0.0
    for dgs in frames:
        now += 0.001
        buf = bytearray(encode_frame(HDR, dgs))
        assert chain.process(buf, len(buf), now)
        chain.service(now)
    assert all(len(e.mem) == 0x2000 for e in chain.escs)
    (d,) = _exchange(chain, Datagram.physical(Command.BRD, 0, 0, 0x0000, b"\0\0"))
    assert d.wkc == 11


@pytest.mark.parametrize("frame", [b"", b"\x00" * 13, FOREIGN, BOGUS])
def test_truncated_foreign_and_bogus_frames_are_refused(frame: bytes) -> None:
    chain = EmulatedChain(build_chain(ChainSpec()))
    buf = bytearray(frame)
    assert not chain.process(buf, len(buf), 0.0)
    assert chain.stats.bad_frames == 1 and chain.stats.answered == 0


# --- part 1: ESC rules, in process -----------------------------------------------------------
def _exchange(chain: EmulatedChain, *dgs: Datagram) -> list[Datagram]:
    buf = bytearray(encode_frame(HDR, list(dgs)))
    assert chain.process(buf, len(buf), 0.0)
    return decode_frame(bytes(buf))[1]


def _addressed(chain: EmulatedChain) -> None:
    for pos in range(1, len(chain.escs) + 1):  # as config_init: APWR station = 0x1000 + pos
        _exchange(chain, Datagram.physical(Command.APWR, 0, 1 - pos, 0x0010,
                                           struct.pack("<H", 0x1000 + pos)))  # fmt: skip


def test_broadcast_counts_every_slave_and_increments_the_position() -> None:
    chain = EmulatedChain(build_chain(ChainSpec()))
    (d,) = _exchange(chain, Datagram.physical(Command.BRD, 0, 0, 0x0000, b"\0\0"))
    assert d.wkc == 11 and d.adp == 11  # 1 power board + 4 wheels + 1 power board + 5 joints
    assert d.data == b"\x11\x00"  # ESC type, ORed over all


def test_read_write_commands_count_three_and_rmw_counts_one_per_slave() -> None:
    chain = EmulatedChain(build_chain(ChainSpec(arms=0)))  # 5 slaves
    _addressed(chain)
    (d,) = _exchange(chain, Datagram.physical(Command.FPRW, 0, 0x1002, 0x0012, b"\x34\x12"))
    assert d.wkc == 3 and d.data == b"\0\0"  # old alias read, new one written
    (d,) = _exchange(chain, Datagram.physical(Command.FPRD, 0, 0x1002, 0x0012, b"\0\0"))
    assert d.wkc == 1 and d.data == b"\x34\x12"
    (d,) = _exchange(chain, Datagram.physical(Command.BRW, 0, 0, 0x0012, b"\0\0"))
    assert d.wkc == 15 and d.data == b"\x34\x12"  # 3 per slave; the read data ORed
    (d,) = _exchange(chain, Datagram.physical(Command.FRMW, 0, 0x1003, 0x0012, b"\0\0"))
    assert d.wkc == 5  # the addressed slave reads, the 4 others write
    (d,) = _exchange(chain, Datagram.physical(Command.FPRD, 0, 0x1009, 0x0012, b"\0\0"))
    assert d.wkc == 0  # no such station: nobody answers


def test_al_state_machine_refuses_a_jump_and_needs_an_acknowledge() -> None:
    chain = EmulatedChain(build_chain(ChainSpec(arms=0)))
    _addressed(chain)
    esc = chain.escs[1]
    _exchange(chain, Datagram.physical(Command.FPWR, 0, 0x1002, 0x0120, b"\x04\x00"))
    assert esc.state == INIT | 0x10 and esc.al_code == AL_INVALID_CHANGE
    _exchange(chain, Datagram.physical(Command.FPWR, 0, 0x1002, 0x0120, b"\x02\x00"))
    assert esc.state == INIT | 0x10  # ignored without acknowledge
    _exchange(chain, Datagram.physical(Command.FPWR, 0, 0x1002, 0x0120, b"\x11\x00"))
    assert esc.state == INIT and esc.al_code == 0
    # PRE-OP needs the mailbox sync managers that the SII describes
    _exchange(chain, Datagram.physical(Command.FPWR, 0, 0x1002, 0x0120, b"\x02\x00"))
    assert esc.state == INIT | 0x10 and esc.al_code == 0x0016
    sms = struct.pack("<HHBBBBHHBBBB", 0x1000, 32, 0x26, 0, 1, 0, 0x1080, 32, 0x22, 0, 1, 0)
    _exchange(chain, Datagram.physical(Command.FPWR, 0, 0x1002, 0x0800, sms),
              Datagram.physical(Command.FPWR, 0, 0x1002, 0x0120, b"\x12\x00"))  # fmt: skip
    assert esc.state == PREOP
    _exchange(chain, Datagram.physical(Command.FPWR, 0, 0x1002, 0x0120, b"\x04\x00"))
    assert esc.state == PREOP | 0x10 and esc.al_code == 0x001D  # no SM2 for the outputs
    assert SAFEOP == 4


def test_eeprom_interface_reads_the_identity() -> None:
    chain = EmulatedChain(build_chain(ChainSpec(arms=0)))
    _addressed(chain)
    (s,) = _exchange(chain, Datagram.physical(Command.FPRD, 0, 0x1002, 0x0502, b"\0\0"))
    assert struct.unpack("<H", s.data)[0] & 0x8040 == 0x0040  # ready, 8-byte reads
    cmd = struct.pack("<HIH", 0x0100, 0x0008, 0)[:6]  # read from word 8: vendor, product
    _exchange(chain, Datagram.physical(Command.FPWR, 0, 0x1002, 0x0502, cmd))
    (d,) = _exchange(chain, Datagram.physical(Command.FPRD, 0, 0x1002, 0x0508, b"\0" * 8))
    assert struct.unpack("<II", d.data) == (0x286, 1632)


def test_sii_image_layout() -> None:
    image = build_image(controller_identity("TMCM-1610", 1610, 7))
    assert struct.unpack_from("<IIII", image, 0x10) == (0x286, 1610, 0x00010000, 7)
    assert struct.unpack_from("<HHHHH", image, 0x30) == (0x1000, 32, 0x1080, 32, 0)
    assert struct.unpack_from("<HH", image, 0x80) == (10, 6)  # strings first: 12 bytes
    assert image[0x84] == 1 and image[0x85 : 0x85 + 10] == b"\x09TMCM-1610"


def test_fault_text_round_trip_and_refusals() -> None:
    f = EthercatFaults.parse("drop=0.5,cut=5,silent=5+6,safeop=7,wkc=-1")
    assert f == EthercatFaults(0.5, 5, frozenset({5, 6}), frozenset({7}), -1)
    assert EthercatFaults.parse(f.describe()) == f
    assert EthercatFaults.parse("none") == EthercatFaults()
    for bad in ("drop=2", "cut=x", "frobnicate=1", "silent=0", "drop"):
        with pytest.raises(ConfigError):
            EthercatFaults.parse(bad)


def test_cut_cable_closes_the_loop_at_the_last_slave_reached() -> None:
    chain = EmulatedChain(build_chain(ChainSpec()), EthercatFaults(cut_after=5))
    (d,) = _exchange(chain, Datagram.physical(Command.BRD, 0, 0, 0x0000, b"\0\0"))
    assert d.wkc == 5
    chain.set_faults(EthercatFaults(cut_after=0))
    buf = bytearray(encode_frame(HDR, [Datagram.physical(Command.BRD, 0, 0, 0, b"\0\0")]))
    assert not chain.process(buf, len(buf), 0.0) and chain.stats.dropped == 1


def test_a_silent_controller_neither_answers_nor_counts_positions() -> None:
    chain = EmulatedChain(build_chain(ChainSpec()), EthercatFaults(silent_nodes=frozenset({5})))
    (d,) = _exchange(chain, Datagram.physical(Command.BRD, 0, 0, 0x0000, b"\0\0"))
    assert d.wkc == 10 and d.adp == 10


def test_older_youbots_controller_names_pass_the_drivers_chain_check() -> None:
    from youbot_hil.driver.ethercat.chain import SlaveInfo, map_chain

    built = build_chain(ChainSpec(wheel_name="TMCM-174", joint_name="TMCM-KR-841"))
    infos = [SlaveInfo(e.position, e.identity.name, e.identity.output_bytes,
                       e.identity.input_bytes) for e in built.escs]  # fmt: skip
    assert map_chain("veth0", ChainLayout(), infos).positions == built.positions


# --- part 2: real SOEM over veth ---------------------------------------------------------------
NS_REASON = (
    "pysoem is not installed (pip install 'youbot-hil[ethercat]')"
    if importlib.util.find_spec("pysoem") is None
    else unavailable_reason()
)
needs_netns = pytest.mark.skipif(NS_REASON is not None, reason=str(NS_REASON))


def pysoem_module() -> Any:
    """pysoem, imported where the tests that need it run."""
    import pysoem

    return pysoem


class Emulator:
    """``youbot-hil sim --ethercat veth1 --commands`` inside the namespace."""

    def __init__(self, ns: NetNamespace, *extra: str) -> None:
        args = [sys.executable, "-m", "youbot_hil.tools", "sim", "--ethercat", EMULATOR_IF,
                "--commands", "--status-every", "0", "--rt-priority", "20", *extra]  # fmt: skip
        self.proc = ns.popen(args, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, bufsize=1)  # fmt: skip
        self.lines: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._pump, daemon=True).start()
        self.banner = self._expect("youbot-hil sim: EtherCAT", 30.0)

    def _pump(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put(line.rstrip("\n"))

    def _expect(self, prefix: str | tuple[str, ...], timeout: float) -> str:
        deadline = time.monotonic() + timeout
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise AssertionError(f"emulator said nothing starting with {prefix!r}")
            line = self.lines.get(timeout=remaining)
            if line.startswith(prefix):
                return line

    def command(self, line: str) -> str:
        assert self.proc.stdin is not None
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()
        reply = self._expect(("ok", "stats", "error"), 10.0)
        assert not reply.startswith("error"), reply
        return reply

    def stats(self) -> dict[str, Any]:
        return dict(json.loads(self.command("stats")[len("stats ") :]))

    def timed_out(self, *nodes: int) -> bool:
        """True when every one of ``nodes`` has latched its communication timeout."""
        state = self.stats()["nodes"]
        return all(state[str(n)]["timed_out"] for n in nodes)

    def close(self) -> str:
        """Quit and return the emulator's last line; kill it when it does not quit."""
        try:
            self.command("quit")
            self.proc.wait(10)
            return self._expect("youbot-hil sim: stopped", 5.0)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait(5)


@pytest.fixture(scope="module")
def net() -> Iterator[tuple[NetNamespace, Emulator]]:
    with NetNamespace() as ns:
        emu = Emulator(ns, "--power-boards")  # the chain as KUKA's driver counts it: 11 slaves
        try:
            yield ns, emu
        finally:
            print("\n" + emu.close())


@pytest.fixture
def emulator(net: tuple[NetNamespace, Emulator]) -> Emulator:
    emu = net[1]
    emu.command("fault none")
    emu.command("powercycle")
    return emu


def open_transport(ns: NetNamespace, **kwargs: Any) -> EthercatTransport:
    """The driver's transport with real pysoem, its socket on veth0 in the namespace.

    Its exchange thread runs SCHED_FIFO, as on the robot (deploy: rt_priority), so that a busy
    CI machine (normal-priority load) cannot starve the 1 kHz cycle; the emulator runs
    SCHED_FIFO too (``--rt-priority``)."""
    kwargs.setdefault("rt_priority", 20)
    with ns.entered():
        return EthercatTransport(MASTER_IF, **kwargs)


def status(t: EthercatTransport, node: int) -> JointStatus:
    """The node's last complete status (it must have one)."""
    st_ = t.latest(node)
    assert st_ is not None, f"node {node}: no status yet"
    return st_


def until(pred: Callable[[], bool], what: str, timeout: float = 20.0) -> None:
    """Wait for ``pred``; the bound only turns a hang into a failure."""
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError(f"never happened: {what}")
        time.sleep(0.005)


@needs_netns
def test_soem_finds_the_youbot_chain_and_maps_its_process_image(
    net: tuple[NetNamespace, Emulator], emulator: Emulator
) -> None:
    t = open_transport(net[0], start=False)
    try:
        names = [s.name for s in t.chain.slaves]
        assert names == ["KR-845"] + ["TMCM-1632"] * 4 + ["KR-843"] + ["TMCM-1610"] * 5
        assert t.chain.positions == {1: 2, 2: 3, 3: 4, 4: 5, 5: 7, 6: 8, 7: 9, 8: 10, 9: 11}
        sizes = [(s.out_size, s.in_size) for s in t.chain.slaves]
        assert sizes == [(0, 0)] + [(5, 32)] * 4 + [(0, 0)] + [(5, 32)] * 5
        assert t._iomap_size == 9 * (5 + 32)
        assert t._expected == 27  # 9 slaves x (2 for the outputs + 1 for the inputs)
        assert emulator.stats()["states"] == [8] * 11  # every slave OP
    finally:
        t.close()


@needs_netns
def test_1khz_exchange_with_the_working_counter_checked(
    net: tuple[NetNamespace, Emulator], emulator: Emulator
) -> None:
    t = open_transport(net[0])
    try:
        cycles = 3000
        t.send_commands({1: JointCommand(ControllerMode.VELOCITY, 600)})
        until(lambda: t.cycle_stats.cycles >= cycles, f"{cycles} cycles")
        st_ = t.cycle_stats
        s = emulator.stats()
        assert st_.last_wkc == st_.expected_wkc == 27
        assert st_.connection_losses == 0
        # a 2-core machine under load misses some 0.5 ms receives; most cycles are complete
        assert st_.wkc_failures <= st_.cycles // 10, st_.as_dict()
        wheel = t.latest(1)
        assert wheel is not None and wheel.velocity == 600 and wheel.position > 0
        assert s["nodes"]["1"]["commands"] >= cycles - st_.wkc_failures
        print(f"\n1 kHz: {st_.cycles} cycles, {st_.wkc_failures} incomplete, wkc {st_.last_wkc}; "
              f"emulator {s['latency_us']}")  # fmt: skip
    finally:
        t.close()


@needs_netns
def test_lost_link_after_100_failed_cycles_then_recovery_and_reenable(
    net: tuple[NetNamespace, Emulator], emulator: Emulator
) -> None:
    t = open_transport(net[0])
    try:
        until(lambda: t.cycle_stats.cycles > 50, "cycles")
        emulator.command("fault cut=5")  # the cable breaks between the wheels and the arm
        until(lambda: t.link is LinkState.LOST, "link lost")
        lost = [e for e in t.events() if "lost after" in e]
        assert len(lost) == 1 and "lost after 101 failed cycles (wkc 12/27)" in lost[0]
        with pytest.raises(BusError):
            t.send_commands({5: JointCommand(ControllerMode.VELOCITY, 10)})
        until(lambda: emulator.timed_out(5, 6, 7, 8, 9), "arm controllers latch their timeout")
        emulator.command("fault none")  # replugged
        until(lambda: t.link is LinkState.UP, "link back")
        assert t.armed == frozenset()
        until(lambda: all(status(t, n).flags & TIMEOUT_FLAG
                          for n in range(5, 10)), "timeout flags reported")  # fmt: skip
        flagged = t.reenable()
        assert flagged == [5, 6, 7, 8, 9]  # the wheels kept their commands: no latch there
        assert t.armed == frozenset(range(1, 10))
        until(lambda: not status(t, 5).flags & TIMEOUT_FLAG, "flag cleared")
        assert t.cycle_stats.recoveries == 1
    finally:
        t.close()


@needs_netns
def test_recovery_after_a_power_cycle_readdresses_and_reconfigures(
    net: tuple[NetNamespace, Emulator], emulator: Emulator
) -> None:
    t = open_transport(net[0])
    try:
        until(lambda: t.cycle_stats.cycles > 50, "cycles")
        emulator.command("powercycle")  # every ESC back to INIT without a station address
        until(lambda: t.link is LinkState.LOST, "link lost")
        until(lambda: t.link is LinkState.UP, "link back")
        assert any("readdressed" in e for e in t.events())
        assert emulator.stats()["states"] == [8] * 11
        assert t.reenable() == []  # fresh controllers have latched nothing
        assert t.armed == frozenset(range(1, 10))
    finally:
        t.close()


@needs_netns
def test_controller_timeout_latches_and_parameter_158_clears_it(
    net: tuple[NetNamespace, Emulator], emulator: Emulator
) -> None:
    t = open_transport(net[0], start=False)
    node = 7
    try:
        t.set_controller_timeout(node, 0.010)
        assert t.controller_timeout(node) == pytest.approx(0.010)
        for _ in range(20):
            t.cycle()
        # no process data for longer than 10 ms (but well inside the ESC's 100 ms watchdog)
        until(lambda: emulator.timed_out(node), "latch", 5.0)
        for _ in range(5):
            t.cycle()
        assert status(t, node).flags & TIMEOUT_FLAG
        t.send_commands({node: JointCommand(ControllerMode.VELOCITY, 300)})
        for _ in range(5):
            t.cycle()
        assert status(t, node).velocity == 0  # latched: ignored
        reply = t.mailbox(node, clear_timeout_flag())
        assert reply.ok
        for _ in range(20):
            t.cycle()
        after = status(t, node)
        assert not after.flags & TIMEOUT_FLAG and after.velocity != 0
    finally:
        t.close()


@needs_netns
def test_tmcl_through_the_mailbox(net: tuple[NetNamespace, Emulator], emulator: Emulator) -> None:
    t = open_transport(net[0])
    try:
        fw = t.firmware_version(5)
        assert (fw.controller, fw.text) == (1610, "1610V148")
        assert t.firmware_version(1).controller == 1632
        assert t.max_current(5) > 0
        t.set_max_current(5, 1.5)
        assert t.max_current(5) == 1.5
        assert t.controller_timeout(3) == pytest.approx(0.1)
        t.set_controller_timeout(3, 0.25)
        assert t.controller_timeout(3) == pytest.approx(0.25)
        raw = t.mailbox(4, get_param(TmclParam.ERROR_AND_STATUS))
        assert raw.ok and raw.value & int(StatusFlag.INITIALIZED)
        t.mailbox(4, set_param(TmclParam.MAX_CURRENT, 2000))
        assert emulator.stats()["nodes"]["5"]["mailbox"] >= 3
    finally:
        t.close()


@needs_netns
def test_a_slave_stuck_in_safeop_is_refused_with_its_al_code(
    net: tuple[NetNamespace, Emulator], emulator: Emulator
) -> None:
    emulator.command("fault safeop=8")
    with pytest.raises(EtherCATError, match=r"not all slaves reached OP.*#10 AL 0x0001"):
        open_transport(net[0], state_timeout_us=200_000)


@needs_netns
def test_wrong_working_counter_dropped_frames_and_bad_frames(
    net: tuple[NetNamespace, Emulator], emulator: Emulator
) -> None:
    import socket

    t = open_transport(net[0], start=False)
    try:
        assert t.cycle() == 27
        emulator.command("fault wkc=-1")
        assert t.cycle() == 26
        assert t.cycle_stats.wkc_failures == 1
        emulator.command("fault drop=1")
        assert t.cycle() == -1  # no frame
        emulator.command("fault none")
        with net[0].entered():
            raw = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(0x88A4))
        with raw:
            raw.bind((MASTER_IF, 0x88A4))
            head = b"\xff" * 6 + b"\x02" * 6 + b"\x88\xa4"
            overlong = b"\x0e\x10" + bytes([7, 0, 0, 0, 0, 0, 0xFF, 0x07]) + b"\0" * 36
            for junk in (b"\x05", b"\xff\x17" + b"\0" * 44, overlong):
                raw.send(head + junk)
        before = emulator.stats()["chain"]["bad_frames"]
        assert before >= 3
        assert t.cycle() == 27  # still serving
    finally:
        t.close()


@needs_netns
def test_arm_alone_and_two_arms(net: tuple[NetNamespace, Emulator]) -> None:
    with NetNamespace() as ns:
        emu = Emulator(ns, "--arm-only")
        try:
            t = open_transport(ns, layout=ChainLayout(base=False), start=False)
            assert t.chain.positions == {5: 1, 6: 2, 7: 3, 8: 4, 9: 5}
            assert t.cycle() == 15
            t.close()
        finally:
            emu.close()
    with NetNamespace() as ns:
        emu = Emulator(ns, "--two-arms", "--power-boards")
        try:
            with ns.entered():
                m = pysoem_module().Master()
                m.always_release_gil = True
                m.open(MASTER_IF)
            assert m.config_init() == 17
            assert m.config_map() == 14 * 37
            assert m.expected_wkc == 42
            m.close()
        finally:
            emu.close()


PROBE = Path(__file__).parent / "scripts" / "soem_youbot_probe.py"


@needs_netns
def test_an_independent_soem_client_finds_and_drives_the_default_chain() -> None:
    """The default ``youbot-hil sim --ethercat`` chain seen by a script that uses only
    pysoem: 9 slaves with the youBot controllers' names and identity, 5 + 32 bytes each,
    OP, a velocity command answered in the inputs within 100 ms, the firmware through the
    mailbox."""
    with NetNamespace() as ns:
        emu = Emulator(ns)
        try:
            probe = ns.popen([sys.executable, str(PROBE), MASTER_IF], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)  # fmt: skip
            out, err = probe.communicate(timeout=120)
        finally:
            emu.close()
    assert probe.returncode == 0, err
    r = json.loads(out)
    assert r["slaves"] == 9
    assert r["names"] == ["TMCM-1632"] * 4 + ["TMCM-1610"] * 5
    assert [i[0] for i in r["identities"]] == [0x286] * 9  # Trinamic
    assert [i[1] for i in r["identities"]] == [1632] * 4 + [1610] * 5
    assert r["sizes"] == [[5, 32]] * 9 and r["iomap_bytes"] == 9 * 37
    assert r["op"] is True
    assert r["moved_after_s"] is not None and r["moved_after_s"] < 0.1
    assert r["velocity_rpm"] != 0
    assert r["firmware"].startswith("1632V")


def _wheels_moved(out: str) -> bool:
    """True when the 'after stop' table's wheel angles differ from the 'before' table's."""

    def angles(title: str) -> list[float]:
        block = out.split(title, 1)[1].splitlines()[2:6]
        return [float(line.split()[1]) for line in block]

    before, after = angles("base before"), angles("base after stop")
    return any(abs(a - b) > 0.05 for a, b in zip(after, before, strict=True))


@needs_netns
def test_jog_over_ethercat_against_the_emulator(
    capsys: pytest.CaptureFixture[str], stalls: StallWatch
) -> None:
    """``youbot-hil jog --ethercat veth0 base ...`` against ``youbot-hil sim --ethercat veth1``
    (the CLI end to end, real SOEM): the wheels turn and the jog exits 0."""
    with NetNamespace() as ns:
        emu = Emulator(ns)
        try:
            with ns.entered():
                code = exit_code(["jog", "--ethercat", MASTER_IF, "base", "0.2", "0.1", "0.3",
                                  "--duration", "1"])  # fmt: skip
        finally:
            emu.close()
    out, err = capsys.readouterr()
    if code == 3:  # a stall beyond a timeout on a loaded machine: a safety stop, and only that
        assert_timing_stop(stalls, err)
        return
    assert code == 0, err
    assert "on ethercat:veth0" in out and _wheels_moved(out), out


@needs_netns
def test_jog_stops_on_a_lost_link_when_the_emulator_dies(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """The same jog with the emulator killed mid-run: a lost-link fault, the fault exit code."""
    with NetNamespace() as ns:
        emu = Emulator(ns)
        killer = threading.Timer(0.5, emu.proc.kill)
        try:
            killer.start()
            with ns.entered():
                code = exit_code(["jog", "--ethercat", MASTER_IF, "base", "0.2", "0.1", "0.3",
                                  "--duration", "3"])  # fmt: skip
        finally:
            killer.cancel()
            emu.proc.kill()
            emu.proc.wait(5)
    err = capsys.readouterr().err
    assert code == 3, err
    assert "EtherCAT link" in err and ("lost" in err or "failing" in err), err


@needs_netns
def test_the_owners_work_runs_in_the_serving_thread_after_the_firmware() -> None:
    """``after_service``: the body of a rehearsal robot host runs its world there, after
    each answered frame and while no frame comes; what it raises ends the serving as a
    socket error does (``error`` set), never silently."""
    import socket as socket_

    from youbot_hil.sim_backend.ethercat import EthercatServer
    from youbot_hil.sim_backend.ethercat.frame import ETHERTYPE_ECAT

    calls: list[tuple[float, str]] = []
    with NetNamespace() as ns, ns.entered():
        chain = EmulatedChain(build_chain(ChainSpec()))
        server = EthercatServer(EMULATOR_IF, chain, after_service=lambda now: calls.append(
            (now, threading.current_thread().name)))  # fmt: skip
        master = socket_.socket(socket_.AF_PACKET, socket_.SOCK_RAW,
                                socket_.htons(ETHERTYPE_ECAT))  # fmt: skip
        master.bind((MASTER_IF, ETHERTYPE_ECAT))
        master.settimeout(1.0)
        try:
            with server:
                server.start()
                time.sleep(0.1)  # no frame yet: the idle timeout runs the owner's work
                idle = len(calls)
                frame = encode_frame(HDR, [Datagram(Command.BRD, 0, 0x0000, bytes(2))])
                for _ in range(20):
                    master.send(frame)
                    master.recv(1536)  # the answer came before the owner's work
                time.sleep(0.01)
                assert chain.stats.answered == 20
                assert idle >= 10 and len(calls) >= idle + 20
                assert all(name.startswith("ecat-emu") for _, name in calls)
                assert all(b[0] >= a[0] for a, b in itertools.pairwise(calls))  # time order

            def fail(now: float) -> None:
                raise RuntimeError("the world broke")

            broken = EthercatServer(EMULATOR_IF, EmulatedChain(build_chain(ChainSpec())),
                                    after_service=fail)  # fmt: skip
            with broken:
                broken.start()
                until(lambda: broken.error is not None, "the owner's error ends the serving")
                assert "the world broke" in str(broken.error)
        finally:
            master.close()
