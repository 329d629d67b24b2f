"""``youbot-hil jog``: enable, command one velocity, hold it, stop, print the states read.

``jog base VX VY WZ`` [m/s, m/s, rad/s] or ``jog joint N VELOCITY`` [rad/s] for
``--duration S``; it talks to whatever is on the bus, a real youBot or a simulated one.
Every limit and watchdog of the driver applies; the motion ramps down at the end.
"""

from __future__ import annotations

import argparse
import math

from youbot_hil.common.clock import WallClock
from youbot_hil.common.errors import DeviceFault
from youbot_hil.driver.devices import BASE_CONFIG, Arm, Base, DeviceState, JointStates, MotorDevice
from youbot_hil.driver.mecanum import Twist2D, twist_to_wheels
from youbot_hil.tools.cli import args as cli_args
from youbot_hil.tools.cli.hardware import Hardware, add_hardware_arguments, open_hardware

STOP_TIMEOUT = 3.0  # [s] longest wait for the ramp down
JOG_DURATION = cli_args.real(0.0, 60.0, lo_open=True, unit="s")
"""How long a jog holds its command: at most a minute [s]."""
REPORT_EVERY = 0.5  # [s] progress lines while holding
SETTLE_CYCLES = 3  # cycles read after the ramp ends, so the final states are at rest


def configure(p: argparse.ArgumentParser) -> None:
    """The arguments of ``youbot-hil jog``."""
    add_hardware_arguments(p)
    targets = p.add_subparsers(dest="target", metavar="TARGET", required=True)
    b = targets.add_parser("base", help="base twist VX VY WZ [m/s m/s rad/s]")
    b.add_argument("vx", type=cli_args.real(), help="[m/s]")
    b.add_argument("vy", type=cli_args.real(), help="[m/s]")
    b.add_argument("wz", type=cli_args.real(), help="[rad/s]")
    b.add_argument("--duration", type=JOG_DURATION, default=1.0, help="hold time [s] (default 1)")
    j = targets.add_parser("joint", help="arm joint N (1-5) at VELOCITY [rad/s]")
    j.add_argument("joint", type=cli_args.integer(1, 5), help="1-5, base to wrist")
    j.add_argument("velocity", type=cli_args.real(), help="[rad/s]")
    j.add_argument("--duration", type=JOG_DURATION, default=1.0, help="hold time [s] (default 1)")
    p.set_defaults(func=run)


def saturation_note(dev: MotorDevice, args: argparse.Namespace) -> str | None:
    """What the driver will do to a request beyond the velocity limits, or None.

    The base scales a twist by one factor so that every wheel stays within its limit (the
    direction is kept); an arm joint is saturated to its limit.
    """
    if isinstance(dev, Base):
        wheels = twist_to_wheels(Twist2D(args.vx, args.vy, args.wz), dev.geometry)
        ratios = [lm.max_velocity / abs(w) for w, lm in zip(wheels, dev.limits, strict=True) if w]
        factor = min([1.0, *ratios])
        if factor >= 1.0:
            return None
        v = (args.vx * factor, args.vy * factor, args.wz * factor)
        return (f"jog base: ({args.vx:g}, {args.vy:g}, {args.wz:g}) needs wheel speeds above "
                f"their limit {dev.limits[0].max_velocity:.2f} rad/s; the driver scales the "
                f"twist by {factor:.3g} to ({v[0]:.3f} m/s, {v[1]:.3f} m/s, "
                f"{v[2]:.3f} rad/s)")  # fmt: skip
    if isinstance(dev, Arm):
        limit = dev.limits[args.joint - 1].max_velocity
        if abs(args.velocity) > limit:
            return (f"jog joint {args.joint}: {args.velocity:g} rad/s is beyond the joint's "
                    f"limit; the driver saturates it to {math.copysign(limit, args.velocity):.3f}"
                    " rad/s")  # fmt: skip
    return None


def _command(dev: MotorDevice, args: argparse.Namespace) -> None:
    if isinstance(dev, Base):
        dev.set_twist(args.vx, args.vy, args.wz)
    elif isinstance(dev, Arm):
        qdot = [0.0] * 5
        qdot[args.joint - 1] = args.velocity
        dev.set_joint_velocities(qdot)


def format_states(title: str, s: JointStates, t0: float = 0.0) -> str:
    """A small table of one device's joint states in SI units (time relative to ``t0``)."""
    lines = [f"{title} (t = {s.stamp - t0:.3f} s)"]
    lines.append(f"  {'axis':<10}{'pos [rad]':>12}{'vel [rad/s]':>13}{'cur [A]':>10}  flags")
    for i, name in enumerate(s.names):
        lines.append(
            f"  {name:<10}{s.positions[i]:>12.4f}{s.velocities[i]:>13.4f}"
            f"{s.currents[i]:>10.3f}  0x{s.flags[i]:05x}"
        )
    return "\n".join(lines)


def _extra(dev: MotorDevice) -> str:
    if isinstance(dev, Base):
        p, t = dev.pose, dev.twist
        return (
            f"  odometry: x {p.x:.4f} m, y {p.y:.4f} m, yaw {p.yaw:.4f} rad; "
            f"twist vx {t.vx:.4f} m/s, vy {t.vy:.4f} m/s, wz {t.wz:.4f} rad/s"
        )
    return ""


def jog(hw: Hardware, args: argparse.Namespace) -> MotorDevice:
    """Run one jog on ``hw``; returns the device (stopped) for inspection."""
    clock = WallClock()
    device_config = hw.device_config(BASE_CONFIG if args.target == "base" else None)
    dev: MotorDevice = (
        Base(hw.base, hw.config.base_specs(), device_config)
        if args.target == "base"
        else Arm(hw.transport, hw.config.arm_specs(), device_config)
    )
    period = dev.config.period
    if note := saturation_note(dev, args):
        print(note)
    dev.configure()
    dev.cycle(clock.now(), timeout=0.1)
    dev.enable()
    t0 = next_t = clock.now()
    print(format_states(f"{dev.name} before", dev.joint_state, t0))
    next_report = t0 + REPORT_EVERY
    try:
        while clock.now() - t0 < args.duration and dev.state is DeviceState.ENABLED:
            _command(dev, args)
            dev.cycle(clock.now(), timeout=period / 2)
            if clock.now() >= next_report:
                s = dev.joint_state
                print(f"  t={s.stamp - t0:5.2f} s  vel [rad/s] " +
                      " ".join(f"{v:8.4f}" for v in s.velocities))  # fmt: skip
                next_report += REPORT_EVERY
            next_t += period
            clock.sleep_until(next_t)
    finally:
        dev.stop()
        stop_deadline = clock.now() + STOP_TIMEOUT
        while dev.state is DeviceState.STOPPING and clock.now() < stop_deadline:
            dev.cycle(clock.now(), timeout=period / 2)
            next_t += period
            clock.sleep_until(next_t)
        for _ in range(SETTLE_CYCLES):  # zero commands; lets the readings settle
            dev.cycle(clock.now(), timeout=period / 2)
            next_t += period
            clock.sleep_until(next_t)
        dev.close()
    print(format_states(f"{dev.name} after stop", dev.joint_state, t0))
    if extra := _extra(dev):
        print(extra)
    if dev.fault is not None:
        raise DeviceFault(str(dev.fault), dev.fault.node)
    return dev


def run(args: argparse.Namespace) -> int:
    """Entry point of ``youbot-hil jog``."""
    with open_hardware(args) as hw:
        print(f"jog {args.target} on {hw.description} for {args.duration:.2f} s")
        jog(hw, args)
    return 0
