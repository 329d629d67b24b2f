"""An independent EtherCAT probe of a youBot chain: pysoem only, nothing of youbot-hil.

Usage: python soem_youbot_probe.py IFACE. Prints one JSON object: what SOEM found (slave
names and identities, the I/O map), whether OP was reached, how one slave's inputs answered
a velocity command written into its outputs, and the firmware string read through its
mailbox with a raw TMCL request. The register facts are the EtherCAT standard's (SM n at
0x0800 + 8 n: start address, length, ...; status byte at +5, bit 3 "mailbox full").
"""

import json
import struct
import sys
import time

import pysoem

VELOCITY_MODE = 2  # youBot output image: int32 value, uint8 controller mode
STATUS = struct.Struct("<iiiIiiii")  # position, current, velocity, flags, targets, ramp
TMCL = struct.Struct(">BBBBi")  # module, command, type, motor, value
GET_FIRMWARE = 136


def sm(slave: "pysoem.CdefSlave", n: int) -> tuple[int, int]:
    start, length = struct.unpack("<HH", slave._fprd(0x0800 + 8 * n, 4))
    return start, length


def full(slave: "pysoem.CdefSlave", n: int) -> bool:
    return bool(slave._fprd(0x0805 + 8 * n, 1)[0] & 0x08)


def cycle(master: "pysoem.Master") -> int:
    master.send_processdata()
    return int(master.receive_processdata(2000))


def main(iface: str) -> dict[str, object]:
    master = pysoem.Master()
    master.open(iface)
    try:
        found = master.config_init()
        slaves = list(master.slaves)
        out: dict[str, object] = {
            "slaves": found,
            "names": [s.name for s in slaves],
            "identities": [[s.man, s.id, s.rev] for s in slaves],
        }
        out["iomap_bytes"] = master.config_map()
        out["sizes"] = [[len(s.output), len(s.input)] for s in slaves]
        master.state_check(pysoem.SAFEOP_STATE, 50_000)
        master.state = pysoem.OP_STATE
        cycle(master)
        master.write_state()
        for _ in range(200):
            cycle(master)
            if master.state_check(pysoem.OP_STATE, 5_000) == pysoem.OP_STATE:
                break
        out["op"] = master.read_state() == pysoem.OP_STATE
        out["states"] = [s.state for s in slaves]
        target = next(s for s in slaves if len(s.output) == 5)
        before = STATUS.unpack(target.input)
        target.output = struct.pack("<iB", 600, VELOCITY_MODE)
        t0 = time.monotonic()
        moved_after = None
        while time.monotonic() - t0 < 0.1:
            cycle(master)
            now = STATUS.unpack(target.input)
            if now[2] != 0 and now[0] != before[0]:
                moved_after = time.monotonic() - t0
                break
            time.sleep(0.001)
        out["moved_after_s"] = moved_after
        out["velocity_rpm"] = STATUS.unpack(target.input)[2]
        target.output = struct.pack("<iB", 0, VELOCITY_MODE)
        cycle(master)
        (w_addr, w_len), (r_addr, r_len) = sm(target, 0), sm(target, 1)
        if full(target, 1):
            target._fprd(r_addr, r_len)  # an old reply: read it away
        target._fpwr(w_addr, TMCL.pack(1, GET_FIRMWARE, 0, 0, 0).ljust(w_len, b"\0"))
        deadline = time.monotonic() + 0.5
        reply = b""
        while time.monotonic() < deadline:
            cycle(master)
            if full(target, 1):
                reply = bytes(target._fprd(r_addr, r_len))
                break
            time.sleep(0.001)
        out["firmware"] = reply[:8].decode("ascii", "replace")
        master.state = pysoem.INIT_STATE
        master.write_state()
        return out
    finally:
        master.close()


if __name__ == "__main__":
    print(json.dumps(main(sys.argv[1])))
