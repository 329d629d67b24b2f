"""Joint and wheel specifications of the KUKA youBot, with the official driver's conversions.

Sources (YOUBOT_FACTS.md): KUKA's youBot driver ``config/youbot-manipulator.cfg`` and
``youbot-base.cfg`` for gear ratios, encoder resolution, inverse directions and limits;
the youBot manual for the 90 deg/s maximum joint velocity. Current and acceleration limits
are this project's conservative defaults (the sources give none per joint); they are
marked as such below and can be overridden per robot in its config.

Joint angles follow the *driver convention*: zero at the joint's mechanical stop (home),
limits relative to it. Conversions round exactly as the official driver does
(``boost::math::iround``: half away from zero), and negate for an inverse joint.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from youbot_hil.common.errors import CommandError, ConfigError

TICKS_PER_REV = 4000
TWO_PI = 2.0 * math.pi


def iround(x: float) -> int:
    """Round half away from zero, as ``boost::math::iround`` in the official driver."""
    return math.floor(x + 0.5) if x >= 0.0 else -math.floor(-x + 0.5)


@dataclass(frozen=True, slots=True)
class JointSpec:
    """One motor axis (arm joint or base wheel) and its limits.

    Attributes:
        name: human name ("joint1", "wheel_lf").
        node: bus node number (= EtherCAT slave position): wheels 1-4, arm joints 5-9.
        gear_ratio: output turns per motor turn (e.g. 1/156).
        inverse: the driver negates commands and readings of this axis.
        torque_constant: motor torque constant [Nm/A].
        lower, upper: position limits [rad] in the driver convention, None for a wheel.
        max_velocity: joint/wheel velocity limit [rad/s].
        max_acceleration: acceleration and braking deceleration limit [rad/s^2].
        max_current: motor current limit [A].
        homing_current: drive-to-stop homing current threshold [A] (arm joints).
        ticks_per_rev: encoder ticks per motor revolution.
    """

    name: str
    node: int
    gear_ratio: float
    inverse: bool
    torque_constant: float
    lower: float | None
    upper: float | None
    max_velocity: float
    max_acceleration: float
    max_current: float
    homing_current: float = 0.0
    ticks_per_rev: int = TICKS_PER_REV

    def __post_init__(self) -> None:
        if not 1 <= self.node <= 127:
            raise ConfigError(f"{self.name}: node {self.node} outside 1..127")
        positives = (self.gear_ratio, self.torque_constant, self.max_velocity)
        if not all(math.isfinite(v) and v > 0 for v in positives):
            raise ConfigError(f"{self.name}: gear, torque constant, max velocity must be > 0")
        if not (self.max_acceleration > 0 and self.max_current > 0):
            raise ConfigError(f"{self.name}: max acceleration and current must be > 0")
        if (self.lower is None) != (self.upper is None):
            raise ConfigError(f"{self.name}: give both position limits or neither")
        if self.lower is not None and self.upper is not None and not self.lower < self.upper:
            raise ConfigError(f"{self.name}: lower limit {self.lower} >= upper {self.upper}")

    @property
    def sign(self) -> int:
        """-1 for an inverse axis, else +1."""
        return -1 if self.inverse else 1

    @property
    def has_limits(self) -> bool:
        """True for an arm joint with position limits, False for a wheel."""
        return self.lower is not None

    # --- SI -> controller units (commands) ---------------------------------------
    def angle_to_ticks(self, angle: float) -> int:
        """Joint angle [rad] -> encoder position [ticks] as the official driver converts it."""
        _finite(self.name, "angle", angle)
        return self.sign * iround(angle / (self.gear_ratio * TWO_PI) * self.ticks_per_rev)

    def velocity_to_rpm(self, omega: float) -> int:
        """Joint velocity [rad/s] -> motor velocity [rpm] as the official driver converts it."""
        _finite(self.name, "velocity", omega)
        return self.sign * iround(omega / (self.gear_ratio * TWO_PI) * 60.0)

    def quantize_velocity(self, omega: float) -> tuple[int, float]:
        """Joint velocity [rad/s] -> (motor velocity [rpm], the joint velocity [rad/s] that
        rpm stands for): ``velocity_to_rpm`` and ``rpm_to_velocity`` of its result, bit for
        bit, in one call (a device quantizes every command of every cycle)."""
        if not math.isfinite(omega):
            _finite(self.name, "velocity", omega)  # raises
        sign, gear = -1 if self.inverse else 1, self.gear_ratio  # self.sign, iround inlined
        x = omega / (gear * TWO_PI) * 60.0
        rpm = sign * (math.floor(x + 0.5) if x >= 0.0 else -math.floor(-x + 0.5))
        return rpm, sign * rpm / 60.0 * gear * TWO_PI

    def torque_to_milliamps(self, torque: float) -> int:
        """Joint torque [Nm] -> motor current setpoint [mA]: current = torque * gear / Kt."""
        _finite(self.name, "torque", torque)
        return self.sign * iround(torque * self.gear_ratio / self.torque_constant * 1000.0)

    # --- controller units -> SI (status) -----------------------------------------
    def ticks_to_angle(self, ticks: int) -> float:
        """Encoder position [ticks] -> joint angle [rad]."""
        return self.sign * ticks / self.ticks_per_rev * self.gear_ratio * TWO_PI

    def rpm_to_velocity(self, rpm: int) -> float:
        """Motor velocity [rpm] -> joint velocity [rad/s]."""
        return self.sign * rpm / 60.0 * self.gear_ratio * TWO_PI

    def milliamps_to_current(self, milliamps: int) -> float:
        """Motor current [mA] -> signed current in the joint's direction [A]."""
        return self.sign * milliamps / 1000.0

    def milliamps_to_torque(self, milliamps: int) -> float:
        """Motor current [mA] -> joint torque [Nm] (inverse of ``torque_to_milliamps``)."""
        return self.sign * milliamps / 1000.0 * self.torque_constant / self.gear_ratio

    def status_to_si(
        self, ticks: int, rpm: int, milliamps: int
    ) -> tuple[float, float, float, float]:
        """One status in SI: (angle [rad], velocity [rad/s], current [A], torque [Nm]), the
        values ``ticks_to_angle``, ``rpm_to_velocity``, ``milliamps_to_current`` and
        ``milliamps_to_torque`` give, bit for bit (the same operations in the same order),
        in one call: a device converts every status of every cycle."""
        sign, gear = -1 if self.inverse else 1, self.gear_ratio  # self.sign, inlined
        amps = sign * milliamps / 1000.0
        return (
            sign * ticks / self.ticks_per_rev * gear * TWO_PI,
            sign * rpm / 60.0 * gear * TWO_PI,
            amps,
            amps * self.torque_constant / gear,
        )

    def with_node(self, node: int) -> JointSpec:
        """The same axis on another node number (e.g. an arm alone on slaves 1-5)."""
        return replace(self, node=node)


def _finite(name: str, what: str, value: float) -> None:
    if not math.isfinite(value):
        raise CommandError(f"{name}: {what} {value!r} is not finite")


ARM_MAX_VELOCITY = math.pi / 2.0  # 90 deg/s (manual); the URDF agrees: pi/2 rad/s
ARM_MAX_ACCELERATION = 1.5  # [rad/s^2] project default (no source gives one)
WHEEL_MAX_VELOCITY = 0.8 / 0.0475  # wheel speed for 0.8 m/s base speed [rad/s]
WHEEL_MAX_ACCELERATION = 1.0 / 0.0475  # wheel acceleration for 1 m/s^2 [rad/s^2]
BASE_GEAR = 364.0 / 9405.0


def _joint(i: int, gear: float, inverse: bool, kt: float, lo: float, hi: float,
           current: float, homing: float) -> JointSpec:  # fmt: skip
    return JointSpec(
        name=f"joint{i}", node=4 + i, gear_ratio=gear, inverse=inverse, torque_constant=kt,
        lower=lo, upper=hi, max_velocity=ARM_MAX_VELOCITY,
        max_acceleration=ARM_MAX_ACCELERATION, max_current=current, homing_current=homing,
    )  # fmt: skip


# Current limits (last column but one) are project defaults above the homing thresholds.
ARM_JOINTS: tuple[JointSpec, ...] = (
    _joint(1, 1 / 156, True, 0.0335, 0.0100692, 5.84014, 2.5, 2.0),
    _joint(2, 1 / 156, True, 0.0335, 0.0100692, 2.61799, 2.5, 0.5),
    _joint(3, 1 / 100, False, 0.0335, -5.02655, -0.015708, 2.0, 1.0),
    _joint(4, 1 / 71, True, 0.051, 0.0221239, 3.4292, 1.5, 0.5),
    _joint(5, 1 / 71, True, 0.049, 0.110619, 5.64159, 1.5, 0.5),
)

WHEEL_NAMES = ("wheel_lf", "wheel_rf", "wheel_lb", "wheel_rb")
BASE_WHEELS: tuple[JointSpec, ...] = tuple(
    JointSpec(
        name=name,
        node=i + 1,
        gear_ratio=BASE_GEAR,
        inverse=False,
        torque_constant=0.0335,
        lower=None,
        upper=None,
        max_velocity=WHEEL_MAX_VELOCITY,
        max_acceleration=WHEEL_MAX_ACCELERATION,
        max_current=5.0,
    )
    for i, name in enumerate(WHEEL_NAMES)
)

ALL_AXES: tuple[JointSpec, ...] = BASE_WHEELS + ARM_JOINTS


@dataclass(frozen=True, slots=True)
class GripperSpec:
    """The two-finger gripper, commanded by mailbox through the joint-5 controller.

    Attributes:
        node: node of the controller that carries it (joint 5).
        max_spacing: full finger spacing [m] (two fingers of 0..0.0115 m).
        counts_full_travel: encoder counts over the full travel.
    """

    node: int = 9
    max_spacing: float = 0.023
    counts_full_travel: int = 66000

    def spacing_to_counts(self, spacing: float) -> int:
        """Finger spacing [m] -> gripper encoder counts (0 = closed)."""
        if not math.isfinite(spacing) or not 0.0 <= spacing <= self.max_spacing:
            raise CommandError(f"gripper: spacing {spacing!r} m outside 0..{self.max_spacing} m")
        return iround(spacing / self.max_spacing * self.counts_full_travel)

    def counts_to_spacing(self, counts: int) -> float:
        """Gripper encoder counts -> finger spacing [m]."""
        return counts / self.counts_full_travel * self.max_spacing


GRIPPER = GripperSpec()
