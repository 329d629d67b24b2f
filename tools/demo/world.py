"""The parts of the demo world, shared by the lockstep run and the process run.

For a scenario: the robots' start configurations, the object frame (midpoint of the grasp
points unless given), each robot's tool offset (its gripper tool frame -> the object frame),
the goal, the obstacles as control hemispheres, and builders for one robot's simulated
youBot + driver devices on its own virtual CAN bus, its MoCap client and estimator, and the
coordinator's configuration.
"""

from __future__ import annotations

import dataclasses
import uuid
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from youbot_hil.common.clock import Clock
from youbot_hil.common.errors import ConfigError
from youbot_hil.control.agent.runtime import AgentParams
from youbot_hil.control.cooperation.coordinator import AgentEndpoint, CoordinatorConfig
from youbot_hil.control.cooperation.mission import MissionConfig
from youbot_hil.control.link.udp import Address
from youbot_hil.control.model.youbot import YoubotModel
from youbot_hil.control.tasks import Hemisphere
from youbot_hil.control.tasks.carried import ObjectBox, ObjectCapsule, ObjectShape
from youbot_hil.driver.bus import open_bus
from youbot_hil.driver.can_transport import CanTransport
from youbot_hil.driver.devices import BASE_CONFIG, Arm, Base
from youbot_hil.driver.mecanum import Pose2D
from youbot_hil.mocap.client import NatNetClient
from youbot_hil.mocap.client_config import BodyMapping, ClientConfig
from youbot_hil.mocap.estimator import EstimatorConfig, PoseEstimator
from youbot_hil.mocap.transform import MocapTransform, Quat, Vec3, quat_from_yaw
from youbot_hil.sim_backend.direct import DirectTransport
from youbot_hil.sim_backend.faults import FaultConfig
from youbot_hil.sim_backend.mocap_server import PoseSource, SimBody, SimMocapConfig
from youbot_hil.sim_backend.youbot_sim import SimulatedYoubot
from youbot_hil.tools.demo.scenario import RobotSpec, Scenario

FloatArray = NDArray[np.float64]
MARKER_HEIGHT_M = 0.1  # height of the MoCap rigid body above the floor [m]
MOCAP_UP = "y"
"""The simulated Motive streams its own default, y up; every agent of the demo declares it
(``[mocap.transform] up``), unlike a lab set up as docs/bring-up.md says (z, the default)."""
MOCAP_TRANSFORM = MocapTransform.from_mapping({"up": MOCAP_UP})
COORDINATOR_PORT = 47100
GRASP_LINK = "tool_link"  # the grasp point of each gripper (the object's ends)


def start_configuration(robot: RobotSpec) -> FloatArray:
    """q = [arm (5); x, y, yaw] at the start."""
    return np.array([*robot.arm, *robot.base_pose], dtype=float)


@dataclass(frozen=True)
class Layout:
    """Geometry of a scenario: object start, goal, each robot's tool offset."""

    object_start: pin.SE3
    goal: MissionConfig
    tool_offsets: dict[str, tuple[float, ...]]
    obstacles: tuple[Hemisphere, ...]
    object_shape: ObjectShape

    def object_start_xyzquat(self) -> tuple[float, ...]:
        """The object start pose as (x, y, z, qx, qy, qz, qw)."""
        return tuple(float(v) for v in pin.SE3ToXYZQUAT(self.object_start))


def layout(scenario: Scenario) -> Layout:
    """Compute the object frame, the grasp offsets and the goal of ``scenario``."""
    model = YoubotModel()
    grasps, points = {}, []
    for robot in scenario.robots:
        model.update(start_configuration(robot))
        grasps[robot.name] = model.tool_placement()
        points.append(model.frame_placement(GRASP_LINK).translation)
    if scenario.object_position is not None:
        position = np.asarray(scenario.object_position, dtype=float)
    else:
        position = np.mean(points, axis=0)
    xyzquat = np.concatenate([position, np.asarray(scenario.object_quaternion, dtype=float)])
    obj = pin.XYZQUATToSE3(xyzquat)
    offsets = {
        name: tuple(float(v) for v in pin.SE3ToXYZQUAT(g.inverse() * obj))
        for name, g in grasps.items()
    }
    m = scenario.mission
    if m.goal_position is not None:
        goal = np.asarray(m.goal_position, dtype=float)
    else:
        goal = position + np.asarray(m.goal_offset or (0.0, 0.0, 0.0), dtype=float)
    turn = pin.Quaternion(obj.rotation @ pin.rpy.rpyToMatrix(*m.goal_rotation)).normalized()
    mission = MissionConfig(
        goal_position=(float(goal[0]), float(goal[1]), float(goal[2])),
        goal_quaternion=(float(turn.x), float(turn.y), float(turn.z), float(turn.w)),
        gain_linear=m.gain_linear,
        gain_angular=m.gain_angular,
        max_linear_speed=m.max_linear_speed,
        max_angular_speed=m.max_angular_speed,
        position_tolerance_m=m.position_tolerance_m,
        orientation_tolerance_rad=m.orientation_tolerance_rad,
    )
    obstacles = tuple(Hemisphere(o.center, o.radius) for o in scenario.obstacles)
    return Layout(obj, mission, offsets, obstacles, object_shape(scenario, obj, points))


def object_shape(scenario: Scenario, obj: pin.SE3, grasp_points: list[FloatArray]) -> ObjectShape:
    """The carried object's shape in the object frame: the scenario's box (half sizes), or
    a capsule of the scenario's radius between the two grasp points farthest apart."""
    if scenario.object_shape == "box":
        h = scenario.object_half_sizes
        return ObjectBox((h[0], h[1], h[2]))
    local = [obj.actInv(np.asarray(p, dtype=float)) for p in grasp_points]
    pairs = [(i, j) for i in range(len(local)) for j in range(i + 1, len(local))]
    i, j = max(pairs, key=lambda ij: float(np.linalg.norm(local[ij[0]] - local[ij[1]])))
    a, b = local[i], local[j]
    return ObjectCapsule(
        (float(a[0]), float(a[1]), float(a[2])),
        (float(b[0]), float(b[1]), float(b[2])),
        scenario.object_radius,
    )


def agent_params(scenario: Scenario, lay: Layout, robot: RobotSpec) -> AgentParams:
    """The agent parameters of ``robot`` in ``scenario``."""
    return AgentParams(
        agent_id=robot.agent_id,
        name=robot.name,
        arm_rate_hz=scenario.arm_rate_hz,
        base_rate_hz=scenario.base_rate_hz,
        coordinator_timeout_s=2.5 / scenario.base_rate_hz,
        tool_offset=lay.tool_offsets[robot.name],
        obstacles=lay.obstacles,
        object_shape=lay.object_shape,
        start_pose=robot.base_pose,  # the pre-motion check: MoCap must see it there
    )


def coordinator_config(
    scenario: Scenario, lay: Layout, addresses: dict[int, Address] | None = None
) -> CoordinatorConfig:
    """The coordinator's group, mission and rate."""
    addresses = addresses or {}
    agents = tuple(AgentEndpoint(r.agent_id, addresses.get(r.agent_id)) for r in scenario.robots)
    return CoordinatorConfig(agents=agents, mission=lay.goal, base_rate_hz=scenario.base_rate_hz)


def can_faults(scenario: Scenario) -> FaultConfig:
    """The per-frame CAN faults of the scenario's noise table."""
    n = scenario.noise
    return FaultConfig(
        drop=n.can_drop, delay=n.can_delay, duplicate=n.can_duplicate, corrupt=n.can_corrupt
    )


@dataclass
class RobotRig:
    """A simulated youBot with its driver devices on one virtual CAN bus."""

    spec: RobotSpec
    bus_url: str
    sim: SimulatedYoubot
    arm: Arm
    base: Base
    backend: str = "can-virtual"
    """How the driver reaches the simulated firmware (see :data:`BACKENDS`)."""


BACKENDS = ("auto", "direct", "can-virtual")
"""How the driver reaches the simulated firmware in lockstep: ``direct`` (the process image
straight into the firmware, sim_backend.direct), ``can-virtual`` (CAN frames on a python-can
virtual bus), ``auto`` (direct unless the scenario has per-frame CAN faults)."""


def robot_rig(
    scenario: Scenario, robot: RobotSpec, seed: int, now: float = 0.0, backend: str = "auto"
) -> RobotRig:
    """The robot's SimulatedYoubot and an Arm + Base reaching it through ``backend``."""
    if backend not in BACKENDS:
        raise ConfigError(f"backend {backend!r}: one of {', '.join(BACKENDS)}")
    faults = can_faults(scenario)
    if backend == "auto":
        backend = "can-virtual" if faults.per_frame else "direct"
    if backend == "direct" and faults.per_frame:
        raise ConfigError(
            f"scenario {scenario.name!r} drops, delays or garbles CAN frames: that needs the "
            "can-virtual backend (the direct one carries no frames)"
        )
    url = f"virtual:youbot-demo-{robot.name}-{uuid.uuid4().hex[:8]}"
    x, y, yaw = robot.base_pose
    sim = SimulatedYoubot(
        open_bus(url),
        arm_angles=robot.arm,
        base_pose=Pose2D(x, y, yaw),
        faults=faults,
        seed=seed,
        now=now,
        owns_bus=True,
    )
    if backend == "direct":
        arm = Arm(DirectTransport(sim))
        base = Base(DirectTransport(sim), config=BASE_CONFIG)
    else:
        arm = Arm(CanTransport(open_bus(url)))
        base = Base(CanTransport(open_bus(url)), config=BASE_CONFIG)
    return RobotRig(robot, url, sim, arm, base, backend)


def mocap_client(
    robot: RobotSpec, clock: Clock, server: tuple[str, int] | None = None
) -> NatNetClient:
    """A unicast NatNet client for the robot's body (id = agent id)."""
    host, port = server if server is not None else ("127.0.0.1", 1510)
    config = ClientConfig(
        server_address=host,
        multicast_group=None,
        command_port=port,
        bodies=(BodyMapping(robot.name, rigid_body_id=robot.agent_id),),
        transform=MOCAP_TRANSFORM,
        stale_after=0.1,
    )
    return NatNetClient(config, clock)


def estimator(clock: Clock, scenario: Scenario | None = None) -> PoseEstimator:
    """The base pose estimator: default tuning, its MoCap noise (hence its pose gate) no
    smaller than the scenario's."""
    if scenario is None:
        return PoseEstimator(clock)
    n, base = scenario.noise, EstimatorConfig()
    config = dataclasses.replace(
        base,
        mocap_sigma_xy=max(base.mocap_sigma_xy, n.mocap_position_m),
        mocap_sigma_yaw=max(base.mocap_sigma_yaw, n.mocap_orientation_rad),
    )
    return PoseEstimator(clock, config)


def mocap_bodies(scenario: Scenario) -> list[SimBody]:
    """One rigid body per robot (id = agent id) at its start pose, MoCap frame."""
    bodies = []
    for r in scenario.robots:
        p, q = body_pose(r.base_pose[0], r.base_pose[1], r.base_pose[2])
        bodies.append(SimBody(r.agent_id, r.name, p, q))
    return bodies


def body_pose(
    x: float, y: float, yaw: float
) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
    """The MoCap-frame pose of a base at (x, y, yaw) in the world."""
    return MOCAP_TRANSFORM.inverse_apply((x, y, MARKER_HEIGHT_M), quat_from_yaw(yaw))


def mocap_config(scenario: Scenario, seed: int) -> SimMocapConfig:
    """The simulated Motive's rate, latency and noise."""
    n = scenario.noise
    return SimMocapConfig(
        rate_hz=n.mocap_rate_hz,
        latency=n.mocap_latency_s,
        position_noise=n.mocap_position_m,
        orientation_noise=n.mocap_orientation_rad,
        dropout_probability=n.mocap_dropout,
        seed=seed,
    )


def truth_source(rigs: dict[int, SimulatedYoubot]) -> PoseSource:
    """Ground truth for the simulated Motive: each body's pose from its simulator."""

    def source(_t: float) -> dict[int, tuple[Vec3, Quat]]:
        out: dict[int, tuple[Vec3, Quat]] = {}
        for body_id, sim in rigs.items():
            pose = sim.base_pose()
            out[body_id] = body_pose(pose.x, pose.y, pose.yaw)
        return out

    return source
