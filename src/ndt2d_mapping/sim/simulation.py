"""The simulator core: a differential-drive robot with a spinning 2D laser in a static
world, in PyBullet.  No rospy: the simulator node publishes what :meth:`Simulation.step`
reports, and the in-process experiments use the very same object.

Frames: ``world`` (the SDF world), ``odom`` (where odometry integrates; it starts at the
spawn pose, so it coincides with ``world`` while odometry is ideal) and
``base_footprint``.  Poses are (x, y, yaw) in m and rad.
"""
from __future__ import annotations

import contextlib
import math
import os
import tempfile
from dataclasses import dataclass
from operator import itemgetter
from typing import Iterator, List, Optional, Tuple

import numpy as np

from ..errors import ConfigError
from ..scan import ScanData
from ..se2 import quaternion_to_yaw
from .config import SimulatorConfig
from .gui import GuiView, hide_panels
from .robot_description import DriveGeometry, read_drive_geometry, with_root_inertia
from .spawn import RobotExtent, check_spawn
from .static_geometry import paused_gc, tile_meshes
from .world import PLANE, World

WORLD_GROUP = 0x2   # collision filter group of world geometry; laser rays hit only this
ROBOT_GROUP = 0x1
# The laser's first stage casts a ray to RAY_STAGE_FACTOR × its previous range +
# RAY_STAGE_MARGIN (m); a second stage starts RAY_STAGE_OVERLAP (m) before that end.
RAY_STAGE_FACTOR = 1.2
RAY_STAGE_MARGIN = 0.3
RAY_STAGE_OVERLAP = 1e-3
# m above the floor from which the robot's body is checked against the world at its spawn
# (below, the wheels and casters touch the floor by design).
SPAWN_CHECK_BOTTOM = 0.02


@contextlib.contextmanager
def _quiet_stdout():
    """Silence PyBullet's C-level chatter (build banner, URDF importer warnings)."""
    try:
        fd = os.dup(1)
    except OSError:  # no stdout at all
        yield
        return
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), 1)
            yield
    finally:
        os.dup2(fd, 1)
        os.close(fd)


@dataclass
class Odometry:
    """Odometry at one instant: pose in ``odom``, twist in ``base_footprint``.

    ``pose_covariance`` / ``twist_covariance``: 6×6 (x, y, z, roll, pitch, yaw) as
    in nav_msgs/Odometry; unobservable z/roll/pitch get a large variance."""

    stamp: float
    pose: Tuple[float, float, float]
    linear: float
    angular: float
    pose_covariance: np.ndarray
    twist_covariance: np.ndarray


@dataclass
class GroundTruth:
    """The true state of ``base_footprint`` in the ``world`` frame, in 3D.

    ``position``: (x, y, z) m; ``orientation``: quaternion (x, y, z, w), so pitch and
    roll show when the robot tilts; ``linear`` (m/s) and ``angular`` (rad/s): (x, y, z)
    velocities of the frame's origin, expressed in ``base_footprint`` itself (the child
    frame, as nav_msgs/Odometry wants its twist)."""

    stamp: float
    position: Tuple[float, float, float]
    orientation: Tuple[float, float, float, float]
    linear: Tuple[float, float, float]
    angular: Tuple[float, float, float]

    @property
    def pose(self) -> Tuple[float, float, float]:
        """The planar part (x, y, yaw): yaw is the rotation about z, whatever the tilt."""
        return self.position[0], self.position[1], quaternion_to_yaw(*self.orientation)


@dataclass
class StepOutput:
    """What became due during one physics step (all at ``time``).

    ``scan``: a finished laser revolution, stamped at its first ray, in the laser frame
    of the robot description; its ranges are float32 values (what a LaserScan carries),
    +inf where a ray hit nothing within range_max (REP 117).  ``scan_truth``: (beams, 3)
    the true laser pose (x, y, yaw) in ``world`` when each of its rays was cast, for
    scoring and tests."""

    time: float
    odometry: Optional[Odometry] = None
    scan: Optional[ScanData] = None
    scan_truth: Optional[np.ndarray] = None
    clock: bool = False


def _quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions (x, y, z, w) → (..., 3, 3) rotation matrices."""
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    m = np.empty(q.shape[:-1] + (3, 3))
    m[..., 0, 0] = 1 - 2 * (y * y + z * z)
    m[..., 0, 1] = 2 * (x * y - z * w)
    m[..., 0, 2] = 2 * (x * z + y * w)
    m[..., 1, 0] = 2 * (x * y + z * w)
    m[..., 1, 1] = 1 - 2 * (x * x + z * z)
    m[..., 1, 2] = 2 * (y * z - x * w)
    m[..., 2, 0] = 2 * (x * z - y * w)
    m[..., 2, 1] = 2 * (y * z + x * w)
    m[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return m


def _yaw_quat(yaw: float) -> List[float]:
    return [0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)]


class PyBulletClient:
    """Owns a PyBullet physics client (``self._p``, ``self._client``): :meth:`close`
    disconnects it, and the object is a context manager."""

    _p = None
    _client = None

    def close(self) -> None:
        if self._client is not None and self._client >= 0:
            try:
                self._p.disconnect(physicsClientId=self._client)
            except self._p.error:
                pass
        self._client = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class Simulation(PyBulletClient):
    """A robot described by URDF in a :class:`World`, stepped at ``physics_rate``.

    Use :meth:`set_command` for /cmd_vel and call :meth:`step` repeatedly; each call
    advances one physics step and returns what fell due (odometry, a finished scan,
    a /clock tick).
    """

    def __init__(self, world: World, urdf_xml: str, config: SimulatorConfig,
                 spawn: Optional[Tuple[float, float, float]] = None,
                 geometry: Optional[DriveGeometry] = None):
        import pybullet  # the simulator core needs it; the mapping core does not

        self._p = pybullet
        self.world = world
        self.config = config
        self.geometry = geometry or read_drive_geometry(urdf_xml)
        self.spawn = tuple(spawn if spawn is not None else config.spawn)
        self._noise = config.noise_for(self.geometry.wheel_separation)   # a level: from this robot's axle
        self._pose_covariance_template = np.diag([0.0, 0.0, 1e6, 1e6, 1e6, 0.0])
        v_var = max(self._noise.wheel_slip_stddev ** 2 * 0.02, 1e-9)
        w_var = max(2 * v_var / self.geometry.wheel_separation ** 2, 1e-9)
        self._twist_covariance_constant = np.diag([v_var, 1e6, 1e6, 1e6, 1e6, w_var])
        self._rng = np.random.default_rng(config.seed)
        with _quiet_stdout():
            self._client = pybullet.connect(pybullet.GUI if config.gui else pybullet.DIRECT)
        if self._client < 0:
            raise ConfigError("PyBullet could not connect ({} mode)".format("GUI" if config.gui else "DIRECT"))
        try:
            self._load(urdf_xml)
        except BaseException:
            self.close()            # no PyBullet client (and window) left behind by a world refused
            raise
        self._step_index = 0
        self._laser_dirs = None
        self._init_laser()
        self._init_schedules()
        self.reset()
        if self.view is not None:       # the window shows the robot from its first frame
            self.view.update(self.true_pose())

    # ------------------------------------------------------------------ loading
    def _load(self, urdf_xml: str) -> None:
        """World, robot, spawn check (``spawn_warnings``: what the node logs) and (gui)
        the window's view.  The window shows no panels from the start, and draws nothing
        while the world loads: its panels and previews showed for all of willow_garage's
        23 s of loading (on a busy 2-core machine), which drawing each new body slowed
        too - 8 s without."""
        p, cid, config = self._p, self._client, self.config
        if config.gui:
            hide_panels(p, cid)
            p.configureDebugVisualizer(p.COV_ENABLE_RENDERING, 0, physicsClientId=cid)
        p.setGravity(0, 0, -9.81, physicsClientId=cid)
        p.setTimeStep(1.0 / config.physics_rate, physicsClientId=cid)
        p.setPhysicsEngineParameter(numSolverIterations=20, physicsClientId=cid)
        self._world_bodies = self._load_world()
        self._robot = self._load_robot(urdf_xml)
        self.robot_extent = self._measure_robot()
        self.spawn_warnings = check_spawn(self.world, self.spawn, self.robot_extent, config.laser.range_max)
        self.view: Optional[GuiView] = None
        if config.gui:
            extent = self.world.extent()
            self.view = GuiView(p, cid, config.gui_view, extent[:4] if extent else None,
                                self.geometry.laser_offset[2], self._world_top, ray_test=self.camera_ray)
            p.configureDebugVisualizer(p.COV_ENABLE_RENDERING, 1, physicsClientId=cid)

    def _measure_robot(self) -> RobotExtent:
        """The robot's body from PyBullet's bounding boxes of its links (loaded at the
        origin, unturned): its reach from base_footprint and its top."""
        p, cid = self._p, self._client
        boxes = np.array([p.getAABB(self._robot, link, physicsClientId=cid)
                          for link in range(-1, p.getNumJoints(self._robot, physicsClientId=cid))])
        corners = np.abs(boxes[:, :, :2]).max(axis=1)            # (links, 2): farthest |x|, |y|
        return RobotExtent(radius=float(np.hypot(corners[:, 0], corners[:, 1]).max()),
                           bottom=SPAWN_CHECK_BOTTOM, top=float(boxes[:, 1, 2].max()))

    def camera_ray(self, start, end) -> Optional[float]:
        """Fraction (0..1) of the way from ``start`` to ``end`` (world, m) at which the
        segment first meets world geometry (not the robot), None if it meets none."""
        result = self._p.rayTestBatch([list(start)], [list(end)], collisionFilterMask=WORLD_GROUP,
                                      physicsClientId=self._client)[0]
        return float(result[2]) if result[0] >= 0 else None

    def _load_world(self) -> List[int]:
        p, cid = self._p, self._client
        bodies = []
        if not any(prim.kind == PLANE for prim in self.world.primitives):
            bodies.append(p.createMultiBody(0, p.createCollisionShape(p.GEOM_PLANE, physicsClientId=cid),
                                            physicsClientId=cid))
        for prim in self.world.primitives:
            if prim.kind == PLANE:
                shape = p.createCollisionShape(p.GEOM_PLANE, planeNormal=list(prim.size), physicsClientId=cid)
                pos = prim.pose[:3, 3].tolist()
                bodies.append(p.createMultiBody(0, shape, basePosition=pos, physicsClientId=cid))
        static = [prim for prim in self.world.primitives if prim.static and prim.kind != PLANE]
        self._world_top = 0.0          # m, the highest point of the static geometry
        with paused_gc():
            meshes = list(self._static_bodies(static))
        bodies += meshes
        self._dynamic_bodies = self._load_dynamic()
        for body in bodies + self._dynamic_bodies:
            p.setCollisionFilterGroupMask(body, -1, WORLD_GROUP, 0xFFFF, physicsClientId=cid)
            p.changeDynamics(body, -1, lateralFriction=0.8, physicsClientId=cid)
        return bodies

    def _static_bodies(self, static: List) -> Iterator[int]:
        """One static body per mesh of the static shapes (see :func:`tile_meshes`)."""
        p, cid = self._p, self._client
        for vertices, faces in tile_meshes(static, source=self.world.source or self.world.name):
            self._world_top = max(self._world_top, float(vertices[:, 2].max()))
            vertex_list, index_list = vertices.tolist(), faces.reshape(-1).tolist()
            shape = p.createCollisionShape(p.GEOM_MESH, vertices=vertex_list, indices=index_list,
                                           flags=p.GEOM_FORCE_CONCAVE_TRIMESH, physicsClientId=cid)
            visual = -1
            if self.config.gui:
                visual = p.createVisualShape(p.GEOM_MESH, vertices=vertex_list, indices=index_list,
                                             rgbaColor=[0.75, 0.75, 0.72, 1.0], physicsClientId=cid)
            yield p.createMultiBody(0, shape, visual, physicsClientId=cid)

    def _load_dynamic(self) -> List[int]:
        """Shapes of non-static models: one movable body per link (≤ 16 shapes each)."""
        p, cid = self._p, self._client
        links = {}
        for prim in self.world.primitives:
            if not prim.static and prim.kind != PLANE:
                links.setdefault(prim.body, []).append(prim)
        bodies = []
        for name, prims in links.items():
            if len(prims) > 16:
                raise ConfigError("{}: link {!r} has {} collisions; a movable link may have at most 16".format(
                    self.world.source, name, len(prims)))
            origin = prims[0].pose[:3, 3]
            kinds = {"box": p.GEOM_BOX, "cylinder": p.GEOM_CYLINDER, "sphere": p.GEOM_SPHERE}
            kw = dict(shapeTypes=[kinds[q.kind] for q in prims],
                      halfExtents=[list(np.asarray(q.size) / 2) if q.kind == "box" else [0, 0, 0] for q in prims],
                      radii=[q.size[0] if q.kind != "box" else 0 for q in prims],
                      lengths=[q.size[1] if q.kind == "cylinder" else 0 for q in prims],
                      collisionFramePositions=[(q.pose[:3, 3] - origin).tolist() for q in prims],
                      collisionFrameOrientations=[_matrix_to_quat(q.pose[:3, :3]) for q in prims])
            shape = p.createCollisionShapeArray(physicsClientId=cid, **kw)
            bodies.append(p.createMultiBody(prims[0].mass, shape, basePosition=origin.tolist(), physicsClientId=cid))
        return bodies

    def _load_robot(self, urdf_xml: str) -> int:
        p, cid = self._p, self._client
        handle, path = tempfile.mkstemp(suffix=".urdf", prefix="ndt2d_robot_")
        try:
            with os.fdopen(handle, "w") as stream:
                stream.write(with_root_inertia(urdf_xml))
            # Not URDF_MERGE_FIXED_LINKS: PyBullet 3.2 merges a fixed link's mass at the
            # link's frame and ignores its <inertial><origin>, which put the body's 4 kg on
            # the axle instead of 5 cm behind it - and braking at 1 m/s² tipped the robot
            # forward by 5-8 degrees.  Fixed links cost about 5 % more time per step.
            with _quiet_stdout():
                robot = p.loadURDF(path, [0, 0, 0], flags=p.URDF_USE_INERTIA_FROM_FILE | p.URDF_USE_IMPLICIT_CYLINDER,
                                   physicsClientId=cid)
        finally:
            os.unlink(path)
        joints = {p.getJointInfo(robot, j, physicsClientId=cid)[1].decode(): j
                  for j in range(p.getNumJoints(robot, physicsClientId=cid))}
        g = self.geometry
        try:
            self._wheels = [joints[g.left_wheel_joint], joints[g.right_wheel_joint]]
        except KeyError as exc:
            raise ConfigError("robot has no wheel joint {}".format(exc)) from None
        for link in [-1] + list(joints.values()):
            p.setCollisionFilterGroupMask(robot, link, ROBOT_GROUP, 0xFFFF, physicsClientId=cid)
        for j in joints.values():  # no default motors: only the wheels are driven
            p.setJointMotorControl2(robot, j, p.VELOCITY_CONTROL, force=0, physicsClientId=cid)
        # Only the wheels grip; every other link (the caster balls, the body) slides
        # without friction, as a caster does.
        for link in [-1] + list(joints.values()):
            p.changeDynamics(robot, link, lateralFriction=1.2 if link in self._wheels else 0.0,
                             rollingFriction=0.0, spinningFriction=0.0, physicsClientId=cid)
        info = p.getDynamicsInfo(robot, -1, physicsClientId=cid)
        # PyBullet reports the base's centre of mass; keep the URDF root frame's offset.
        self._root_to_com = (tuple(info[3]), tuple(info[4]))
        self._com_to_root = p.invertTransform(info[3], info[4])
        # With_root_inertia puts the root's inertia at its origin: then the base's centre
        # of mass is base_footprint itself, and the per-step transform can be skipped.
        self._root_is_com = (max(abs(v) for v in info[3]) < 1e-12
                             and abs(abs(info[4][3]) - 1.0) < 1e-12)
        return robot

    # ------------------------------------------------------------------ schedules
    def _init_schedules(self):
        rate = self.config.physics_rate
        self.dt = 1.0 / rate
        self._odom_period = rate / self.config.odom_rate       # in steps (may be fractional)
        self._clock_period = rate / self.config.clock_rate
        self._scan_period = 1.0 / self.config.laser.rate      # s

    def _due(self, period_steps: float, step: int) -> bool:
        """True at the first step at or after each multiple of ``period_steps``."""
        return math.floor((step - 1) / period_steps + 1e-9) < math.floor(step / period_steps + 1e-9)

    def _init_laser(self):
        laser = self.config.laser
        self.angle_increment = 2 * math.pi / laser.beams
        angles = laser.angle_min + self.angle_increment * np.arange(laser.beams)
        self._laser_dirs = np.column_stack([np.cos(angles), np.sin(angles), np.zeros(laser.beams)])
        self._laser_offset = np.asarray(self.geometry.laser_offset)

    # ------------------------------------------------------------------ state
    @property
    def time(self) -> float:
        """Simulated time (s) since the start."""
        return self._step_index * self.dt

    def reset(self):
        """Robot back to its spawn pose, at rest; odometry restarts there.  Time goes on
        (turning the clock back would break every tf listener)."""
        p, cid = self._p, self._client
        x, y, yaw = self.spawn
        base_pos, base_orn = p.multiplyTransforms([x, y, 0.001], _yaw_quat(yaw), *self._root_to_com)
        p.resetBasePositionAndOrientation(self._robot, base_pos, base_orn, physicsClientId=cid)
        p.resetBaseVelocity(self._robot, [0, 0, 0], [0, 0, 0], physicsClientId=cid)
        for wheel in self._wheels:
            p.resetJointState(self._robot, wheel, 0.0, 0.0, physicsClientId=cid)
        self._command = (0.0, 0.0)
        self._command_time = -math.inf
        self.command_timeouts = 0         # moving commands stopped by the cmd_timeout watchdog
        self._velocity = (0.0, 0.0)       # ramped (v, ω) being executed
        self._held_wheels = None          # wheel angles held while stopped (None: driving)
        # The motors hold the wheels at the reset angles from the first step (a motor left
        # holding the old angles would spin them back there).
        self._control(0.0)
        self._odom_pose = tuple(float(v) for v in self.spawn)
        self._odom_twist = (0.0, 0.0)
        self._odom_time = self.time
        self._odom_travel = 0.0
        self._wheel_angles = tuple(self.wheel_states()[0])
        self._scan = None
        self._previous_ranges = None       # (true ranges (beams,), yaw of the first ray) of the last scan
        self._next_scan_time = self.time + self._scan_period

    def _footprint_transform(self) -> Tuple[tuple, tuple]:
        """(position (3,), quaternion (4,)) of ``base_footprint`` in the world.

        PyBullet reports the base's centre of mass; the URDF root frame sits at a fixed
        offset from it (kept in ``self._com_to_root``)."""
        pos, orn = self._p.getBasePositionAndOrientation(self._robot, physicsClientId=self._client)
        if self._root_is_com:
            return pos, orn
        return self._p.multiplyTransforms(pos, orn, self._com_to_root[0], self._com_to_root[1])

    def true_pose(self) -> Tuple[float, float, float]:
        """Ground-truth (x, y, yaw) of ``base_footprint`` in the world."""
        position, (qx, qy, qz, qw) = self._footprint_transform()
        yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        return float(position[0]), float(position[1]), float(yaw)

    def true_twist(self) -> Tuple[float, float]:
        """Ground-truth forward speed (m/s, in the robot frame) and yaw rate (rad/s)."""
        truth = self.ground_truth()
        return truth.linear[0], truth.angular[2]

    def ground_truth(self) -> GroundTruth:
        """The true 3D pose and velocity of ``base_footprint`` now (see :class:`GroundTruth`)."""
        p, cid = self._p, self._client
        position, orientation = self._footprint_transform()
        com, _ = p.getBasePositionAndOrientation(self._robot, physicsClientId=cid)
        (vx, vy, vz), (wx, wy, wz) = p.getBaseVelocity(self._robot, physicsClientId=cid)
        # PyBullet gives the velocity of the base's centre of mass; the frame's origin
        # moves with v_com + ω × (origin − com) (the same rigid body).  Plain floats:
        # numpy costs more than the arithmetic on 3-vectors.
        rx, ry, rz = position[0] - com[0], position[1] - com[1], position[2] - com[2]
        vx, vy, vz = vx + wy * rz - wz * ry, vy + wz * rx - wx * rz, vz + wx * ry - wy * rx
        m = p.getMatrixFromQuaternion(orientation)     # row-major R (world ← base_footprint)
        linear = (m[0] * vx + m[3] * vy + m[6] * vz, m[1] * vx + m[4] * vy + m[7] * vz,
                  m[2] * vx + m[5] * vy + m[8] * vz)
        angular = (m[0] * wx + m[3] * wy + m[6] * wz, m[1] * wx + m[4] * wy + m[7] * wz,
                   m[2] * wx + m[5] * wy + m[8] * wz)
        return GroundTruth(self.time, tuple(position), tuple(orientation), linear, angular)

    def wheel_states(self) -> Tuple[np.ndarray, np.ndarray]:
        """Wheel joint angles (rad) and speeds (rad/s), left then right."""
        states = self._p.getJointStates(self._robot, self._wheels, physicsClientId=self._client)
        return np.array([s[0] for s in states]), np.array([s[1] for s in states])

    # ------------------------------------------------------------------ commands
    def set_command(self, linear: float, angular: float) -> Tuple[float, float]:
        """A /cmd_vel: forward speed (m/s) and yaw rate (rad/s), clamped to the drive's
        limits.  Non-finite values raise ValueError (the node ignores them with a
        warning).  Returns the clamped command."""
        if not (math.isfinite(linear) and math.isfinite(angular)):
            raise ValueError("non-finite command ({}, {})".format(linear, angular))
        drive = self.config.drive
        linear = max(-drive.max_linear_speed, min(drive.max_linear_speed, linear))
        angular = max(-drive.max_angular_speed, min(drive.max_angular_speed, angular))
        self._command = (linear, angular)
        self._command_time = self.time
        return self._command

    def _control(self, dt: float):
        """Ramp (v, ω) towards the command within the acceleration limits and set the
        wheel motors' target speeds."""
        drive = self.config.drive
        target = self._command
        if self.time - self._command_time > drive.cmd_timeout:
            if target != (0.0, 0.0):
                self.command_timeouts += 1     # a moving command expired: the watchdog stops the robot
                self._command = target = (0.0, 0.0)
            target = (0.0, 0.0)
        v, w = self._velocity
        dv = max(-drive.max_linear_acceleration * dt, min(drive.max_linear_acceleration * dt, target[0] - v))
        dw = max(-drive.max_angular_acceleration * dt, min(drive.max_angular_acceleration * dt, target[1] - w))
        self._velocity = (v + dv, w + dw)
        v, w = self._velocity
        g = self.geometry
        torque = min(drive.wheel_torque, g.wheel_effort_limit) if g.wheel_effort_limit > 0 else drive.wheel_torque
        if v == 0.0 and w == 0.0:
            # Stopped: hold the wheels where they are, as a motor controller with integral
            # action does.  PyBullet's velocity motor has none: under a zero target the
            # wheels crept at 0.0023 and 0.0008 rad/s, the robot forward 0.08 mm/s and
            # round 0.012 deg/s, and the odometry noise that travel brings (0.03 deg of
            # heading before the demo's first scan) became the map frame's error.
            # Friction anchors (positional friction correction) while stopped: without them
            # the robot slid on its held wheels, up to 0.09 mm/s and 0.005 deg/s (Bullet's
            # velocity-level friction lets contacts drift); off again while driving.
            if self._held_wheels is None:
                self._held_wheels = list(self.wheel_states()[0])
                self._p.setJointMotorControlArray(self._robot, self._wheels, self._p.POSITION_CONTROL,
                                                  targetPositions=self._held_wheels, targetVelocities=[0.0, 0.0],
                                                  forces=[torque, torque], physicsClientId=self._client)
                self._friction_anchors(True)
            return
        if self._held_wheels is not None:
            self._held_wheels = None
            self._friction_anchors(False)
        half = g.wheel_separation / 2.0
        speeds = [(v - w * half) / g.wheel_radius, (v + w * half) / g.wheel_radius]
        self._p.setJointMotorControlArray(self._robot, self._wheels, self._p.VELOCITY_CONTROL,
                                          targetVelocities=speeds, forces=[torque, torque],
                                          physicsClientId=self._client)

    def _friction_anchors(self, on: bool) -> None:
        for wheel in self._wheels:
            self._p.changeDynamics(self._robot, wheel, frictionAnchor=int(on), physicsClientId=self._client)

    # ------------------------------------------------------------------ odometry
    def _update_odometry(self) -> Odometry:
        """Integrate the wheel encoders since the last update (exact arcs), with noise."""
        if self.config.odometry_source == "world":
            return self._world_odometry()
        states = self._p.getJointStates(self._robot, self._wheels, physicsClientId=self._client)
        left, right = states[0][0], states[1][0]
        g = self.geometry
        travel_left = (left - self._wheel_angles[0]) * g.wheel_radius     # m
        travel_right = (right - self._wheel_angles[1]) * g.wheel_radius
        self._wheel_angles = (left, right)
        noise = self._noise
        if noise.scale_error or noise.radius_mismatch:
            # The radii the odometry assumes: both off by scale_error, the right one's
            # relative to the left's by radius_mismatch.
            travel_left *= 1.0 + noise.scale_error - noise.radius_mismatch / 2.0
            travel_right *= 1.0 + noise.scale_error + noise.radius_mismatch / 2.0
        if noise.wheel_slip_stddev > 0:
            slip_left, slip_right = self._rng.normal(0.0, noise.wheel_slip_stddev, 2)
            travel_left += slip_left * math.sqrt(abs(travel_left))
            travel_right += slip_right * math.sqrt(abs(travel_right))
        ds = (travel_left + travel_right) / 2.0
        dyaw = (travel_right - travel_left) / g.wheel_separation + noise.yaw_drift * abs(ds)
        x, y, yaw = self._odom_pose
        if abs(dyaw) < 1e-9:
            x += ds * math.cos(yaw + dyaw / 2)
            y += ds * math.sin(yaw + dyaw / 2)
        else:
            radius = ds / dyaw
            x += radius * (math.sin(yaw + dyaw) - math.sin(yaw))
            y -= radius * (math.cos(yaw + dyaw) - math.cos(yaw))
        yaw = math.remainder(yaw + dyaw, 2 * math.pi)
        self._odom_pose = (x, y, yaw)
        elapsed = self.time - self._odom_time
        self._odom_time = self.time
        self._odom_twist = (ds / elapsed, dyaw / elapsed) if elapsed > 0 else (0.0, 0.0)
        self._odom_travel += abs(ds)
        return Odometry(self.time, (x, y, yaw), self._odom_twist[0], self._odom_twist[1],
                        self._pose_covariance(), self._twist_covariance())

    def _world_odometry(self) -> Odometry:
        """Odometry that is the ground truth (Gazebo's diff drive with odometrySource world)."""
        pose = self.true_pose()
        self._odom_travel += float(np.hypot(pose[0] - self._odom_pose[0], pose[1] - self._odom_pose[1]))
        self._odom_pose = tuple(pose)
        self._odom_time = self.time
        self._odom_twist = self.true_twist()
        return Odometry(self.time, pose, self._odom_twist[0], self._odom_twist[1],
                        self._pose_covariance(), self._twist_covariance())

    def _pose_covariance(self) -> np.ndarray:
        """6×6 pose covariance: x, y and yaw grow with the distance travelled (random
        wheel slip, systematic drift); z, roll and pitch are not observed (1e6)."""
        noise = self._noise
        s = self._odom_travel
        slip_var = noise.wheel_slip_stddev ** 2 * s        # per wheel, m²
        cov = self._pose_covariance_template.copy()
        cov[0, 0] = cov[1, 1] = max(slip_var / 2.0 + (noise.scale_error * s) ** 2, 1e-9)
        yaw_rate = noise.yaw_drift + noise.radius_mismatch / self.geometry.wheel_separation
        cov[5, 5] = max(2.0 * slip_var / self.geometry.wheel_separation ** 2 + (yaw_rate * s) ** 2, 1e-9)
        return cov

    def _twist_covariance(self) -> np.ndarray:
        """6×6 twist covariance (constant; a copy)."""
        return self._twist_covariance_constant.copy()

    def odometry(self) -> Odometry:
        """The latest odometry (as of the last odometry update)."""
        x, y, yaw = self._odom_pose
        return Odometry(self._odom_time, (x, y, yaw), self._odom_twist[0], self._odom_twist[1],
                        self._pose_covariance(), self._twist_covariance())

    # ------------------------------------------------------------------ laser
    def _begin_scan(self):
        self._scan = {"start": self.time}
        # On the schedule, not from this start: scans begin at multiples of the period.
        while self._next_scan_time <= self.time + 1e-9:
            self._next_scan_time += self._scan_period

    def _laser_step(self, now) -> Optional[Tuple[ScanData, np.ndarray]]:
        """Advance the laser by the physics step just taken (``now``: base_footprint
        (position, quaternion)); a finished scan and its true laser pose per ray, or None.

        A non-rolling scan casts every ray at the instant it starts.  A rolling scan casts
        ray i from the pose the robot had at start + i·scan_time/beams, interpolated
        between the physics steps of the sweep; as the world's static geometry does not
        move, the rays are cast together once the sweep's last moment has passed."""
        laser = self.config.laser
        due = self.time + 1e-9 >= self._next_scan_time
        beams = laser.beams
        if not laser.rolling_scan:
            if not due:
                return None
            self._begin_scan()
            rot = _quat_to_matrix(np.asarray(now[1]))
            self._cast(np.repeat(np.asarray(now[0])[None], beams, 0), np.repeat(rot[None], beams, 0))
            return self._finish_scan(time_increment=0.0)
        finished = None
        scan = self._scan
        if scan is not None:
            scan["poses_t"].append(now)
            dt_ray = self._scan_period / beams
            if self.time + 1e-9 >= scan["start"] + (beams - 1) * dt_ray:
                positions = np.array([pose[0] for pose in scan["poses_t"]])
                quats = np.array([pose[1] for pose in scan["poses_t"]])
                # Keep consecutive quaternions in one hemisphere so that nlerp is short.
                signs = np.sign(np.sum(quats[1:] * quats[:-1], axis=1))
                quats[1:] *= np.cumprod(np.where(signs == 0, 1, signs))[:, None]
                where = np.arange(beams) * dt_ray / self.dt       # in steps since the start
                index = np.minimum(np.floor(where + 1e-9).astype(int), len(positions) - 2)
                alpha = (where - index)[:, None]
                pos = (1 - alpha) * positions[index] + alpha * positions[index + 1]
                quat = (1 - alpha) * quats[index] + alpha * quats[index + 1]
                self._cast(pos, _quat_to_matrix(quat))
                finished = self._finish_scan(time_increment=dt_ray)
        if self._scan is None and due:
            self._begin_scan()
            self._scan["poses_t"] = [now]
        return finished

    def _cast(self, positions: np.ndarray, rotations: np.ndarray):
        """Cast every ray, ray i from base_footprint at positions[i] (beams, 3) with
        rotations[i] (beams, 3, 3); store ranges (m, +inf on a miss) and laser poses.

        In two stages, with the ranges of one: each ray first only a little beyond the
        range its direction had in the previous scan, then the rays that hit nothing
        there over the rest of [range_min, range_max].  Bullet walks a ray's whole length
        through the world's BVH even after a hit, so a long ray in a large world costs
        far more than the few metres to the nearest wall (willow_garage: 1.6 → 1.2 ms
        per scan)."""
        laser = self.config.laser
        dirs = np.einsum("kij,kj->ki", rotations, self._laser_dirs)
        origins = positions + np.einsum("kij,j->ki", rotations, self._laser_offset)
        first_yaw = math.atan2(rotations[0, 1, 0], rotations[0, 0, 0])
        limit = self._ray_limits(first_yaw)
        # Rays start at range_min, outside the robot's own body.
        distance = self._ray_batch(origins, dirs, laser.range_min, limit)
        again = np.flatnonzero(~np.isfinite(distance) & (limit < laser.range_max))
        if len(again):
            # From just before the first stage's end, so that a surface right there is hit.
            near = np.maximum(limit[again] - RAY_STAGE_OVERLAP, laser.range_min)
            distance[again] = self._ray_batch(origins[again], dirs[again], near, laser.range_max)
        self._previous_ranges = (distance, first_yaw)
        hit = np.isfinite(distance)
        ranges = distance
        if laser.range_noise_stddev > 0:
            ranges = ranges + self._rng.normal(0.0, laser.range_noise_stddev, len(ranges))
        if laser.range_resolution > 0:
            ranges = np.round(ranges / laser.range_resolution) * laser.range_resolution
        ranges = np.clip(ranges, laser.range_min, laser.range_max)
        ranges[~hit] = np.inf
        yaws = np.arctan2(rotations[:, 1, 0], rotations[:, 0, 0])
        self._scan["ranges"] = ranges.astype(np.float32)
        self._scan["poses"] = np.column_stack([origins[:, :2], yaws])

    def _ray_limits(self, first_yaw: float) -> np.ndarray:
        """(beams,) how far the first stage casts each ray (m): its direction's range in
        the previous scan (beams shifted by the robot's turn since) plus a margin for
        the motion between scans; range_max without a previous scan or hit."""
        laser = self.config.laser
        limit = np.full(laser.beams, laser.range_max)
        if self._previous_ranges is None:
            return limit
        previous, previous_yaw = self._previous_ranges
        shift = int(round(math.remainder(first_yaw - previous_yaw, 2 * math.pi) / self.angle_increment))
        predicted = np.roll(previous, -shift)
        known = np.isfinite(predicted)
        limit[known] = np.minimum(laser.range_max, predicted[known] * RAY_STAGE_FACTOR + RAY_STAGE_MARGIN)
        return limit

    def _ray_batch(self, origins: np.ndarray, dirs: np.ndarray, near, far) -> np.ndarray:
        """Distances (m) from ``origins`` along unit ``dirs`` to the first world surface
        between ``near`` and ``far`` (scalars or per ray), +inf where there is none."""
        near = np.broadcast_to(np.asarray(near, dtype=float), (len(origins),))
        far = np.broadcast_to(np.asarray(far, dtype=float), (len(origins),))
        # (PyBullet reads numpy arrays directly, faster than from lists.)
        results = self._p.rayTestBatch(np.ascontiguousarray(origins + dirs * near[:, None]),
                                       np.ascontiguousarray(origins + dirs * far[:, None]),
                                       collisionFilterMask=WORLD_GROUP,
                                       numThreads=self.config.laser.ray_threads, physicsClientId=self._client)
        # PyBullet's tuples (object id, link, fraction, ...): id −1 where nothing was hit.
        hit = np.fromiter(map(itemgetter(0), results), dtype=np.int64, count=len(results)) >= 0
        fraction = np.fromiter(map(itemgetter(2), results), dtype=float, count=len(results))
        return np.where(hit, near + fraction * (far - near), np.inf)

    def _finish_scan(self, time_increment: float) -> Tuple[ScanData, np.ndarray]:
        laser = self.config.laser
        scan = self._scan
        self._scan = None
        ranges = scan["ranges"].astype(float)          # float32 values, in the float64 every ScanData holds
        return ScanData(stamp=scan["start"], ranges=ranges, angle_min=laser.angle_min,
                        angle_max=laser.angle_min + self.angle_increment * (len(ranges) - 1),
                        angle_increment=self.angle_increment, time_increment=time_increment,
                        scan_time=self._scan_period, range_min=laser.range_min, range_max=laser.range_max,
                        frame_id=self.geometry.laser_frame), scan["poses"]

    # ------------------------------------------------------------------ stepping
    def step(self) -> StepOutput:
        """Advance one physics step; report the odometry, scan and clock that fell due."""
        step = self._step_index + 1
        odom_due = self._due(self._odom_period, step)
        if odom_due or self._step_index == 0:
            self._control(self._odom_period * self.dt)
        self._p.stepSimulation(physicsClientId=self._client)
        self._step_index = step
        out = StepOutput(self.time)
        now = self._footprint_transform()
        finished = self._laser_step(now)
        if finished is not None:
            out.scan, out.scan_truth = finished
        if self.view is not None:
            self.view.update((now[0][0], now[0][1], quaternion_to_yaw(*now[1])))
            if out.scan is not None:
                self.view.show_scan(out.scan, out.scan_truth)
        if odom_due:
            out.odometry = self._update_odometry()
        out.clock = self._due(self._clock_period, step) or out.odometry is not None or out.scan is not None
        return out

    def run(self, seconds: float) -> List[StepOutput]:
        """Step for ``seconds`` of sim time; the outputs that carried something."""
        outputs = []
        for _ in range(int(round(seconds * self.config.physics_rate))):
            out = self.step()
            if out.odometry is not None or out.scan is not None:
                outputs.append(out)
        return outputs



def _matrix_to_quat(m: np.ndarray) -> List[float]:
    """3×3 rotation → quaternion [x, y, z, w]."""
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 0.5 / math.sqrt(trace + 1.0)
        w, x, y, z = 0.25 / s, (m[2, 1] - m[1, 2]) * s, (m[0, 2] - m[2, 0]) * s, (m[1, 0] - m[0, 1]) * s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        w, x, y, z = (m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        w, x, y, z = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        w, x, y, z = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s
    return [float(x), float(y), float(z), float(w)]
