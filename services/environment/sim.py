"""pybullet world of one TurtleBot 2: ground, robot, target marker, terrain patches and obstacles.

One DIRECT client per instance (pybullet does not scale with threads or clients in one process; use
processes). `build` rebuilds the whole world with `resetSimulation`, so an episode is a pure function
of (task, start, target, actions): bit-identical replays, no history carried between episodes.
"""

from __future__ import annotations

import contextlib
import math

import pybullet as pb

from schemas.messages import TaskSpec
from services.environment import robot
from services.environment.config import EnvConfig
from services.world_control.friction import SurfaceFriction, to_bullet
from services.world_control.tasks import friction_at

_PATCH_COLOURS = {"sand": (0.85, 0.75, 0.45, 1.0), "carpet": (0.6, 0.15, 0.15, 1.0), "custom": (0.3, 0.5, 0.8, 1.0)}


class TurtleBotSim:
    """A pybullet world built from an `EnvConfig` (already validated). Units: m, rad, s. Not thread-safe;
    one per process for throughput. Tasks are not checked here: `RescueEnvCore.set_task` does that."""

    def __init__(self, config: EnvConfig | None = None):
        self.config = c = config or EnvConfig()
        self.control_hz, self.substeps, self.motor_force = c.control_hz, c.substeps, c.motor_force
        self._client = pb.connect(pb.DIRECT)
        self.task: TaskSpec | None = None
        self._robot = -1
        self._wheels: tuple[int, int] = (-1, -1)
        self._wheel_mu: list[tuple[float, float] | None] = [None, None]

    # ------------------------------------------------------------------------------ lifecycle

    def close(self) -> None:
        """Disconnect; safe to call twice."""
        if self._client >= 0:
            pb.disconnect(physicsClientId=self._client)
            self._client = -1

    def __del__(self) -> None:
        with contextlib.suppress(Exception):  # interpreter shutdown: pybullet may already be gone
            self.close()

    @property
    def built(self) -> bool:
        return self._robot >= 0

    def build(self, task: TaskSpec, start: tuple[float, float, float], target: tuple[float, float]) -> None:
        """Rebuild the world for one episode: robot at start (x, y, yaw), target marker at (x, y)."""
        if self._client < 0:
            raise RuntimeError("simulator is closed")
        c, cid = self.config, self._client
        pb.resetSimulation(physicsClientId=cid)
        pb.setGravity(0.0, 0.0, -9.81, physicsClientId=cid)
        pb.setPhysicsEngineParameter(
            fixedTimeStep=1.0 / c.physics_hz, numSubSteps=0, deterministicOverlappingPairs=1, physicsClientId=cid
        )
        self.task = task
        friction = to_bullet(task.mu1, task.mu2, c.friction_mode, c.wheel_mu_cap)
        plane = pb.createMultiBody(
            0.0, pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=cid), physicsClientId=cid
        )
        self._apply(plane, -1, friction.ground)
        self._load_robot(start)
        # The base shell rides 15 mm above the ground on its casters and never touches it; skipping that
        # pair saves a cylinder-plane narrowphase test per substep.
        pb.setCollisionFilterPair(plane, self._robot, -1, -1, 0, physicsClientId=cid)
        self._wheel_mu = [None, None]
        self._update_wheel_friction(*start)
        self._add_target(target)
        for patch in task.patches:
            self._add_patch_visual(patch)
        for obstacle in task.obstacles:
            self._add_obstacle(obstacle)
        for _ in range(c.settle_substeps):
            pb.stepSimulation(physicsClientId=cid)

    def _load_robot(self, start: tuple[float, float, float]) -> None:
        cid = self._client
        x, y, yaw = start
        self._robot = pb.loadURDF(
            str(robot.URDF_PATH),
            (x, y, 0.0),
            pb.getQuaternionFromEuler((0.0, 0.0, yaw)),
            flags=pb.URDF_USE_INERTIA_FROM_FILE | pb.URDF_USE_IMPLICIT_CYLINDER,
            physicsClientId=cid,
        )
        infos = [
            pb.getJointInfo(self._robot, j, physicsClientId=cid)
            for j in range(pb.getNumJoints(self._robot, physicsClientId=cid))
        ]
        joints = {info[1].decode(): info[0] for info in infos}
        links = {info[12].decode(): info[0] for info in infos}
        self._wheels = (joints[robot.LEFT_WHEEL_JOINT], joints[robot.RIGHT_WHEEL_JOINT])
        # Motors at zero on every reset: a stale velocity target makes "identical" episodes diverge.
        pb.setJointMotorControlArray(
            self._robot,
            self._wheels,
            pb.VELOCITY_CONTROL,
            targetVelocities=(0.0, 0.0),
            forces=(self.motor_force, self.motor_force),
            physicsClientId=cid,
        )
        if self.task is not None and self.task.payload > 0:  # a load on the base (docs/family.md)
            mass = pb.getDynamicsInfo(self._robot, -1, physicsClientId=cid)[0]
            pb.changeDynamics(self._robot, -1, mass=mass + self.task.payload, physicsClientId=cid)
        for link in robot.CASTER_LINKS:  # Gazebo's casters have μ = 0; friction there biases turns
            pb.changeDynamics(
                self._robot,
                links[link],
                lateralFriction=0.0,
                rollingFriction=0.0,
                spinningFriction=0.0,
                physicsClientId=cid,
            )

    # ------------------------------------------------------------------------------- stepping

    def drive(self, left: float, right: float) -> None:
        """Hold wheel rates (rad/s) for one control period (physics_hz / control_hz substeps)."""
        if not self.built:
            raise RuntimeError("build() the world before driving")
        cid = self._client
        pb.setJointMotorControlArray(
            self._robot,
            self._wheels,
            pb.VELOCITY_CONTROL,
            targetVelocities=(left, right),
            forces=(self.motor_force, self.motor_force),
            physicsClientId=cid,
        )
        step = pb.stepSimulation
        for _ in range(self.substeps):
            step(physicsClientId=cid)
        if self.task is not None and self.task.patches:
            self._update_wheel_friction(*self.pose())

    def wheel_rates(self) -> tuple[float, float]:
        """(left, right) wheel rates now, rad/s: what the wheel encoders read."""
        left, right = (pb.getJointState(self._robot, j, physicsClientId=self._client)[1] for j in self._wheels)
        return left, right

    def pose(self) -> tuple[float, float, float]:
        """(x, y, yaw) of base_link on the ground, m and rad."""
        (cx, cy, _), (qx, qy, qz, qw) = pb.getBasePositionAndOrientation(self._robot, physicsClientId=self._client)
        yaw = robot.yaw_of(qx, qy, qz, qw)
        ox, oy, _ = robot.COM_OFFSET  # pybullet reports the centre of mass; tilt is negligible
        c, s = math.cos(yaw), math.sin(yaw)
        return cx - (c * ox - s * oy), cy - (s * ox + c * oy), yaw

    def orientation(self) -> tuple[float, float, float, float]:
        """The base's orientation as pybullet holds it, a quaternion (x, y, z, w): what an odometry message
        carries, from which `robot.yaw_of` gives `pose`'s yaw to the last bit."""
        return tuple(pb.getBasePositionAndOrientation(self._robot, physicsClientId=self._client)[1])  # type: ignore[return-value]

    # -------------------------------------------------------------------------------- helpers

    def _apply(self, body: int, link: int, f: SurfaceFriction) -> None:
        pb.changeDynamics(
            body,
            link,
            lateralFriction=f.lateral,
            anisotropicFriction=f.anisotropic,
            rollingFriction=0.0,
            spinningFriction=0.0,
            physicsClientId=self._client,
        )

    def _update_wheel_friction(self, x: float, y: float, yaw: float) -> None:
        """Give each wheel the friction of the ground under it (terrain patches), when it changes."""
        assert self.task is not None
        c, s = math.cos(yaw), math.sin(yaw)
        for i, (ox, oy) in enumerate(robot.WHEEL_OFFSETS):
            mu = friction_at(self.task, x + c * ox - s * oy, y + s * ox + c * oy)
            if mu != self._wheel_mu[i]:
                wheels = to_bullet(mu[0], mu[1], self.config.friction_mode, self.config.wheel_mu_cap).wheels
                self._apply(self._robot, self._wheels[i], wheels)
                self._wheel_mu[i] = mu

    def _add_target(self, target: tuple[float, float]) -> None:
        cid = self._client
        shape = pb.createVisualShape(
            pb.GEOM_CYLINDER, radius=0.08, length=0.4, rgbaColor=(1.0, 0.4, 0.0, 1.0), physicsClientId=cid
        )
        # Visual only: the target is a located victim, not something to collide with.
        pb.createMultiBody(0.0, -1, shape, (target[0], target[1], 0.2), physicsClientId=cid)

    def _add_patch_visual(self, patch) -> None:
        cid = self._client
        hx, hy = (patch.x_max - patch.x_min) / 2, (patch.y_max - patch.y_min) / 2
        shape = pb.createVisualShape(
            pb.GEOM_BOX, halfExtents=(hx, hy, 0.0005), rgbaColor=_PATCH_COLOURS[patch.kind], physicsClientId=cid
        )
        pb.createMultiBody(0.0, -1, shape, (patch.x_min + hx, patch.y_min + hy, 0.0005), physicsClientId=cid)

    def _add_obstacle(self, o) -> None:
        cid = self._client
        half = (o.length / 2, o.width / 2, o.height / 2)
        col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=cid)
        vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=(0.5, 0.5, 0.5, 1.0), physicsClientId=cid)
        body = pb.createMultiBody(
            0.0, col, vis, (o.x, o.y, o.height / 2), pb.getQuaternionFromEuler((0, 0, o.yaw)), physicsClientId=cid
        )
        pb.changeDynamics(body, -1, lateralFriction=0.5, physicsClientId=cid)
