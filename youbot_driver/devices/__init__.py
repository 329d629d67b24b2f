"""The youBot devices: :class:`Arm` (5 joints + gripper) and :class:`Base` (4 mecanum wheels).

Typical use, on the wall clock or in lockstep with a simulation::

    arm = Arm(CanTransport(open_bus("virtual:youbot")))
    arm.configure()          # mailbox: firmware, controller timeout, clear timeout flags
    arm.cycle(clock.now())   # first statuses
    arm.enable()
    while running:
        arm.set_joint_velocities(qdot)   # every cycle: the application watchdog is 50 ms
        arm.cycle(clock.now(), timeout=0.002)
        if arm.state is DeviceState.FAULT:
            print(arm.fault)
    arm.stop()  # ramps to zero over the next cycles; arm.close() sends zeros and lets go
"""

from youbot_hil.driver.devices.arm import Arm
from youbot_hil.driver.devices.device import MotorDevice, TargetKind, clear_timeouts
from youbot_hil.driver.devices.gripper import Gripper
from youbot_hil.driver.devices.homing import HomingMethod
from youbot_hil.driver.devices.mobile_base import BASE_CONFIG, Base
from youbot_hil.driver.devices.types import (
    DeviceConfig,
    DeviceState,
    FaultRecord,
    JointStates,
    StopKind,
)

__all__ = [
    "BASE_CONFIG",
    "Arm",
    "Base",
    "DeviceConfig",
    "DeviceState",
    "FaultRecord",
    "Gripper",
    "HomingMethod",
    "JointStates",
    "MotorDevice",
    "StopKind",
    "TargetKind",
    "clear_timeouts",
]
