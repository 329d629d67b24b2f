"""The DBC description of the youBot CAN mapping, generated from ``can_layout``.

``youbot.dbc`` (package data) is the output of :func:`generate_dbc`; a test keeps the
shipped file equal to it. Regenerate with
``python -m youbot_hil.driver.dbc > youbot_driver/youbot.dbc``.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from youbot_hil.driver.can_layout import DLC, NODE_NAMES, MessageKind, can_id
from youbot_hil.driver.process_image import ControllerMode, StatusFlag

DBC_NAME = "youbot.dbc"
_I32 = "[-2147483648|2147483647]"
_I16 = "[-32768|32767]"
# Command value signal per controller mode (the mode is the multiplexer).
_CMD_VALUES = (
    (ControllerMode.MOTOR_STOP, "StopValue", ""),
    (ControllerMode.POSITION, "PositionTicks", "ticks"),
    (ControllerMode.VELOCITY, "VelocityRpm", "rpm"),
    (ControllerMode.NO_MORE_ACTION, "NoActionValue", ""),
    (ControllerMode.SET_POSITION_TO_REFERENCE, "ReferenceTicks", "ticks"),
    (ControllerMode.CURRENT, "CurrentMilliamps", "mA"),
    (ControllerMode.INITIALIZE, "InitializeValue", ""),
)


def dbc_path() -> Path:
    """Filesystem path of the shipped ``youbot.dbc``."""
    return Path(str(resources.files("youbot_hil.driver").joinpath(DBC_NAME)))


def _sig(name: str, start: int, size: int, signed: bool, rng: str, unit: str, rx: str,
         mux: str = "", order: int = 1) -> str:  # fmt: skip
    sign = "-" if signed else "+"
    mux_part = f" {mux}" if mux else ""
    return f' SG_ {name}{mux_part} : {start}|{size}@{order}{sign} (1,0) {rng} "{unit}" {rx}'


def _flag_signals(rx: str) -> list[str]:
    named = {f.value.bit_length() - 1: f.name for f in StatusFlag if f.name}
    lines, bit = [], 0
    while bit < 32:
        if bit in named:
            name = "".join(p.capitalize() for p in named[bit].split("_"))
            lines.append(_sig(name, bit, 1, False, "[0|1]", "", rx))
            bit += 1
            continue
        end = bit
        while end < 32 and end not in named:
            end += 1
        size = end - bit
        lines.append(_sig(f"Reserved{bit}", bit, size, False, f"[0|{2**size - 1}]", "", rx))
        bit = end
    return lines


def _message(kind: MessageKind, node: int, sender: str, body: list[str]) -> list[str]:
    name = f"{kind.name}_{NODE_NAMES.get(node, f'NODE{node}')}"
    return [f"BO_ {can_id(kind, node)} {name}: {DLC[kind]} {sender}", *body, ""]


def _node_messages(node: int) -> list[str]:
    me = NODE_NAMES[node]
    cmd = [_sig("Mode", 32, 8, False, "[0|7]", "", me, mux="M")]
    cmd += [_sig(s, 0, 32, True, _I32, u, me, mux=f"m{int(m)}") for m, s, u in _CMD_VALUES]
    status = [
        _sig("PositionTicks", 0, 32, True, _I32, "ticks", "HOST"),
        _sig("VelocityRpm", 32, 16, True, _I16, "rpm", "HOST"),
        _sig("CurrentMilliamps", 48, 16, True, _I16, "mA", "HOST"),
    ]
    targets = [
        _sig("TargetPositionTicks", 0, 32, True, _I32, "ticks", "HOST"),
        _sig("TargetVelocityRpm", 32, 32, True, _I32, "rpm", "HOST"),
    ]
    ramp = [
        _sig("TargetCurrentMilliamps", 0, 32, True, _I32, "mA", "HOST"),
        _sig("RampVelocityRpm", 32, 32, True, _I32, "rpm", "HOST"),
    ]
    req = [
        _sig("Command", 0, 8, False, "[0|255]", "", me),
        _sig("Type", 8, 8, False, "[0|255]", "", me),
        _sig("Motor", 16, 8, False, "[0|255]", "", me),
        _sig("Value", 31, 32, True, _I32, "", me, order=0),
    ]
    reply = [
        _sig("Status", 0, 8, False, "[0|255]", "", "HOST"),
        _sig("Command", 8, 8, False, "[0|255]", "", "HOST"),
        _sig("Type", 16, 8, False, "[0|255]", "", "HOST"),
        _sig("Value", 31, 32, True, _I32, "", "HOST", order=0),
    ]
    return [
        *_message(MessageKind.COMMAND, node, "HOST", cmd),
        *_message(MessageKind.STATUS, node, me, status),
        *_message(MessageKind.FLAGS, node, me, _flag_signals("HOST")),
        *_message(MessageKind.TARGETS, node, me, targets),
        *_message(MessageKind.RAMP, node, me, ramp),
        *_message(MessageKind.MBX_REPLY, node, me, reply),
        *_message(MessageKind.MBX_REQ, node, "HOST", req),
    ]


def generate_dbc() -> str:
    """The full DBC text for nodes 1-9."""
    lines = [
        'VERSION "youbot-hil 1"',
        "",
        "NS_ :",
        "",
        "BS_:",
        "",
        "BU_: HOST " + " ".join(NODE_NAMES.values()),
        "",
    ]
    for node in NODE_NAMES:
        lines += _node_messages(node)
    lines.append(
        'CM_ "youBot motor process image over classic CAN, 1 Mbit/s. Node = EtherCAT slave '
        "number (wheels 1-4, arm joints 5-9). STATUS velocity/current saturate to int16. "
        'MBX values are big-endian as in TMCL.";'
    )
    modes = " ".join(f'{int(m)} "{m.name}"' for m in ControllerMode)
    lines += [f"VAL_ {can_id(MessageKind.COMMAND, n)} Mode {modes} ;" for n in NODE_NAMES]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(generate_dbc(), end="")
