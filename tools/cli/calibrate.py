"""``youbot-hil calibrate grasp``: measure a robot's ``tool_offset`` and write it to its TOML.

With the object held in the gripper and the robot still, MoCap tracks the robot's base
rigid body (the robot TOML's ``[[mocap.bodies]]`` entry) and the object's rigid body
(``--object-id``, or ``[group] object_rigid_body_id`` of ``--group FILE``). The command
takes ``--samples`` MoCap frames in which both are tracked, computes the tool -> object
transform of each from the arm's forward kinematics at ``--joints`` (the arm angles [rad],
driver convention, as ``youbot-hil jog`` reports them) and the two MoCap poses, averages
them (youbot_hil.control.model.grasp_calibration: refuses when the spread or the robot's
motion exceed the documented bounds) and prints the spread.

``--write`` puts ``tool_offset = [...]`` into the ``[agent]`` table of the robot TOML in
place, every other line (comments included) unchanged; when that is not possible (say a
multi-line value) nothing is written and the exact lines to paste are printed (exit 2).
Without ``--write`` the lines are printed.
"""

from __future__ import annotations

import argparse
import math
import re
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import tomllib

from youbot_hil.common.errors import ConfigError, YoubotHilError
from youbot_hil.tools.cli import args as cli_args
from youbot_hil.tools.cli import status

OBJECT = "object"  # the object's name among the client's bodies
_HEADER = re.compile(r"^\s*\[\s*agent\s*\]\s*(#.*)?$")
_TABLE = re.compile(r"^\s*\[")
_KEY = re.compile(r"^(\s*tool_offset\s*=\s*)(\[[^\]\n]*\])(\s*(#.*)?)$")


class PreserveError(YoubotHilError):
    """The TOML file cannot be edited in place without touching other lines."""


def configure(p: argparse.ArgumentParser) -> None:
    """``calibrate`` and its targets."""
    sub = p.add_subparsers(dest="target", metavar="TARGET", required=True)
    g = sub.add_parser(
        "grasp",
        help="the tool -> object offset (tool_offset) of one robot",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    g.add_argument("--config", type=Path, required=True, help="the robot's TOML file")
    which = g.add_mutually_exclusive_group(required=True)
    which.add_argument(
        "--object-id", type=cli_args.integer(1, 2**31 - 1), help="the object's Motive rigid body id"
    )
    which.add_argument(
        "--group", type=Path, help="group TOML whose [group] object_rigid_body_id names the object"
    )
    g.add_argument("--joints", required=True, help="arm angles q1,..,q5 [rad] (driver convention)")
    g.add_argument(
        "--samples",
        type=cli_args.integer(1, 100_000),
        default=100,
        help="MoCap frames to average (default 100)",
    )
    g.add_argument(
        "--timeout",
        type=cli_args.real(0.0, 3600.0, lo_open=True, unit="s"),
        default=20.0,
        help="give up after this long [s] (default 20)",
    )
    g.add_argument("--write", action="store_true", help="write tool_offset into --config")
    g.set_defaults(func=run_grasp)  # fmt: skip


def _joints(text: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise ConfigError(f"--joints {text!r}: five numbers separated by commas") from None
    if len(values) != 5 or not all(math.isfinite(v) and abs(v) < 10.0 for v in values):
        raise ConfigError(f"--joints {text!r}: five finite angles [rad] needed")
    return values


def _object_id(args: argparse.Namespace) -> int:
    if args.object_id is not None:
        return int(args.object_id)
    with args.group.open("rb") as f:
        doc = tomllib.load(f)
    value = doc.get("group", {}).get("object_rigid_body_id")
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{args.group}: [group] object_rigid_body_id (an integer) is missing")
    return value


def run_grasp(args: argparse.Namespace) -> int:
    """Sample, average, print, write."""
    from youbot_hil.control.agent.config import load_agent_config
    from youbot_hil.control.model.grasp_calibration import calibrate_grasp

    cfg = load_agent_config(args.config)
    arm = _joints(args.joints)
    samples = collect(cfg, _object_id(args), arm, args.samples, args.timeout)
    result = calibrate_grasp(samples)
    values = result.tool_offset()
    print(f"grasp calibration of {cfg.params.name}: {result.samples} samples, spread "
          f"{result.spread_m * 1e3:.2f} mm / {result.spread_rad:.4f} rad, base moved "
          f"{result.base_motion_m * 1e3:.2f} mm / {result.base_motion_rad:.4f} rad")  # fmt: skip
    lines = paste_lines(values)
    if not args.write:
        print(f"put these lines into {args.config}:\n{lines}")
        return status.OK
    try:
        write_tool_offset(args.config, values)
    except PreserveError as exc:
        print(f"{exc}\nput these lines into {args.config} by hand:\n{lines}", file=sys.stderr)
        return status.USAGE
    print(f"wrote tool_offset into {args.config}")
    return status.OK


def collect(
    cfg: Any, object_id: int, arm: tuple[float, ...], n: int, timeout_s: float
) -> list[Any]:
    """``n`` frames with both the robot's base and the object tracked [MoCap, world frame]."""
    import pinocchio as pin

    from youbot_hil.common.clock import WallClock
    from youbot_hil.control.model.grasp_calibration import GraspSample
    from youbot_hil.mocap.client import NatNetClient
    from youbot_hil.mocap.client_config import BodyMapping

    name = cfg.params.name
    base = [b for b in cfg.mocap.bodies if b.robot == name]
    if not base:
        raise ConfigError(f"{name}: no [[mocap.bodies]] entry for this robot's base")
    bodies = (base[0], BodyMapping(OBJECT, rigid_body_id=object_id))
    clock = WallClock()
    out: list[Any] = []
    pending: dict[int, dict[str, Any]] = {}
    with NatNetClient(replace(cfg.mocap, bodies=bodies), clock) as client:
        client.connect(timeout=min(timeout_s, cfg.mocap.connect_timeout))
        deadline = time.monotonic() + timeout_s
        shown = -1
        while len(out) < n:
            if time.monotonic() > deadline:
                raise ConfigError(
                    f"calibrate: {len(out)} of {n} frames with both the base and "
                    f"rigid body {object_id} tracked within {timeout_s} s"
                )
            for pose in client.poll(0.05):
                seen = pending.setdefault(pose.frame_number, {})
                seen[pose.robot] = pose
                if len(seen) == 2 and len(out) < n:
                    b, o = seen[name], seen[OBJECT]
                    obj = pin.XYZQUATToSE3([*o.position, *o.orientation])
                    out.append(GraspSample(arm, (b.position[0], b.position[1], b.yaw), obj))
            if len(pending) > 64:
                for k in sorted(pending)[:-8]:
                    del pending[k]
            if len(out) // 10 != shown:
                shown = len(out) // 10
                print(f"\rcalibrate: {len(out)}/{n} samples", end="", file=sys.stderr)
        print(file=sys.stderr)
    return out


def paste_lines(values: list[float]) -> str:
    """The exact TOML lines to put into the robot's file."""
    return f"[agent]\ntool_offset = {_value(values)}"


def _value(values: list[float]) -> str:
    return "[" + ", ".join(repr(float(v)) for v in values) + "]"


def set_tool_offset(text: str, values: list[float]) -> str:
    """``text`` (a robot TOML) with ``[agent] tool_offset`` set to ``values``; every other
    line unchanged. Raises PreserveError when that cannot be done safely."""
    lines = text.splitlines(keepends=True)
    start = next((i for i, line in enumerate(lines) if _HEADER.match(line)), None)
    if start is None:
        raise PreserveError("the file has no [agent] table header")
    end = next((i for i in range(start + 1, len(lines)) if _TABLE.match(lines[i])), len(lines))
    new = _value(values)
    hits = [i for i in range(start + 1, end) if lines[i].lstrip().startswith("tool_offset")]
    if len(hits) > 1:
        raise PreserveError("[agent] has more than one tool_offset line")
    if hits:
        i = hits[0]
        body = lines[i].rstrip("\r\n")
        m = _KEY.match(body)
        if m is None:
            raise PreserveError(f"line {i + 1}: tool_offset is not a one-line array")
        lines[i] = m.group(1) + new + m.group(3) + lines[i][len(body) :]
    else:
        eol = "\r\n" if lines[start].endswith("\r\n") else "\n"
        if not lines[start].endswith(("\n", "\r")):
            lines[start] += eol
        lines.insert(start + 1, f"tool_offset = {new}  # youbot-hil calibrate grasp{eol}")
    out = "".join(lines)
    _check_same(text, out, values)
    return out


def _check_same(old: str, new: str, values: list[float]) -> None:
    """The edit changed exactly [agent].tool_offset (else PreserveError)."""
    try:
        a, b = tomllib.loads(old), tomllib.loads(new)
    except tomllib.TOMLDecodeError as exc:
        raise PreserveError(f"not valid TOML before or after the edit: {exc}") from None
    agent_a = a.get("agent")
    if not isinstance(agent_a, dict):
        raise PreserveError("[agent] is not a table")
    agent_a = {**agent_a, "tool_offset": values}
    if {**a, "agent": agent_a} != b:
        raise PreserveError("editing tool_offset would change other entries")


def write_tool_offset(path: Path, values: list[float]) -> None:
    """Set ``[agent] tool_offset`` in the file at ``path`` in place (see set_tool_offset)."""
    text = path.read_text(encoding="utf-8")
    new = set_tool_offset(text, values)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(new, encoding="utf-8")
    tmp.replace(path)
