"""The thesis's experiments, in-process: the very same simulator, route follower and
mapping code as the nodes, stepped in one loop without a ROS master (deterministic,
faster than real time), then scored against the world's true surfaces.

What reaches the mapper mirrors the ROS pipeline: scans as the simulator publishes
them; laser poses per ray interpolated from the 50 Hz odometry (as the data_handle
node does from tf) or, for ``pose_source: odom``, the odometry of the tick the scan
was published; gating from the odometry history; route commands at 20 Hz from the true pose (as
drive_route follows /ground_truth/odom).  :func:`run_commands` drives a scripted
command sequence instead of a route (teleop-like: abrupt stops, reversing, turns on
the spot).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from . import laser_poses, se2
from .laser_poses import HistorySource
from .presets import Settings, load_preset
from .metrics import GroundTruthScores, score_against_truth, visible_surface_samples
from .poses import PoseHistory
from .route import RouteConfig, RouteFollower, load_route
from .se2 import quaternion_tilt
from .session import Session
from .sim.config import SimulatorConfig
from .sim.raycast import RayCaster, subsample_path
from .sim.robot_description import process_xacro, read_drive_geometry
from .sim.simulation import Simulation
from .sim.worlds import resolve_world

PRESETS = ("thesis_unconstrained", "thesis_constrained", "thesis_stationary", "known_poses", "default")
# Odometry of a run: world (the true pose, as the thesis's Gazebo) or a level of
# odometry_noise.LEVELS (the wheel encoders with that noise; ideal, realistic: aliases).
ODOMETRY = ("world", "none", "low", "moderate", "bad", "ideal", "realistic")
WORLDS = ("obstacles", "rooms", "willow_garage")
CONTROL_RATE = 20.0   # Hz, as drive_route


def stops_for(preset: str) -> bool:
    """The thesis's protocol: stop-and-scan for the stationary preset, continuous motion
    (with real turns) for the others."""
    return preset == "thesis_stationary"


@dataclass
class RunResult:
    world: str
    preset: str
    stop_and_scan: bool
    route_time: float                 # s of sim time to drive the route (mapping time)
    finished: bool
    scores: GroundTruthScores
    session: Session
    true_path: np.ndarray             # (P, 3) ground-truth poses along the route
    wall_time: float                  # s the run took
    stats: Dict[str, object] = field(default_factory=dict)
    odometry: str = "world"
    ate: float = math.nan             # m, RMS error of the estimated laser poses (world frame, no alignment)
    ate_max: float = math.nan
    loops_closed: int = 0

    @property
    def real_time_factor(self) -> float:
        return self.route_time / self.wall_time if self.wall_time else math.nan


def odometry_config(odometry: str, seed: int = 0, base: Optional[SimulatorConfig] = None) -> SimulatorConfig:
    """The simulator configuration for an :data:`ODOMETRY` choice."""
    if odometry not in ODOMETRY:
        raise ValueError("odometry must be one of {}, got {!r}".format(", ".join(ODOMETRY), odometry))
    base = base or SimulatorConfig()
    if odometry == "world":
        return replace(base, odometry_source="world", seed=seed)
    return replace(base, odometry_source="encoders", odometry_level=odometry, seed=seed)


def run_mapping(world: str, preset, *, route: Optional[str] = None, seed: int = 0, stop_and_scan: Optional[bool] = None,
                sim_config: Optional[SimulatorConfig] = None, route_config: Optional[RouteConfig] = None,
                max_sim_time: float = 3600.0, max_waypoints: Optional[int] = None,
                progress: Optional[Callable[[float], None]] = None, odometry: str = "world") -> RunResult:
    """Drive ``route`` (default: the world's) through ``world`` and map it with ``preset``
    (a name, a path or a Settings).  ``sim_config`` defaults to the simulator's
    defaults with the ``odometry`` choice (default world: the true pose, as the thesis's
    Gazebo diff drive reported it) and ``seed``."""
    config: Settings = preset if isinstance(preset, Settings) else load_preset(preset)
    stop_and_scan = stops_for(config.preset) if stop_and_scan is None else stop_and_scan
    world_obj, spawn = resolve_world(world)
    _, waypoints = load_route(route or world)
    if max_waypoints is not None:
        waypoints = waypoints[:max_waypoints]
    follower = RouteFollower(waypoints, replace(route_config or RouteConfig(), stop_and_scan=stop_and_scan))
    return _drive_and_map(world, world_obj, spawn, config, follower, stop_and_scan, seed,
                          sim_config or odometry_config(odometry, seed), max_sim_time, progress)


class CommandScript:
    """A scripted drive, as a person at the keyboard gives it: ``segments`` of (linear
    m/s, angular rad/s, duration s), each command held for its duration, the next one
    given at once (a released key is an abrupt (0, 0): the drive then brakes at its
    acceleration limit).  The same interface as :class:`~ndt2d_mapping.route.RouteFollower`:
    :meth:`command` at the control rate, :attr:`done` after the last segment."""

    def __init__(self, segments: Sequence[Tuple[float, float, float]]):
        segments = [tuple(float(v) for v in segment) for segment in segments]
        for index, segment in enumerate(segments):
            if len(segment) != 3 or not all(math.isfinite(v) for v in segment) or segment[2] < 0:
                raise ValueError("segment {} must be (linear, angular, duration >= 0), all finite; got {!r}".format(
                    index, segment))
        self.segments = segments
        self.ends = np.cumsum([segment[2] for segment in segments])
        self.start: Optional[float] = None
        self.elapsed = 0.0
        self.done = not segments

    @property
    def progress(self) -> float:
        """Share of the script's time driven, 0 to 1."""
        return 1.0 if self.done else min(1.0, self.elapsed / max(float(self.ends[-1]), 1e-9))

    def command(self, t: float, pose: Sequence[float] = None) -> Tuple[float, float]:
        """(linear, angular) at time ``t`` (s; the script starts at the first call)."""
        if self.start is None:
            self.start = t
        self.elapsed = t - self.start
        index = int(np.searchsorted(self.ends, self.elapsed, side="right"))
        if index >= len(self.segments):
            self.done = True
            return 0.0, 0.0
        linear, angular, _ = self.segments[index]
        return linear, angular


def run_commands(world, preset, segments: Sequence[Tuple[float, float, float]], *,
                 spawn: Optional[Tuple[float, float, float]] = None, seed: int = 0,
                 sim_config: Optional[SimulatorConfig] = None, settle: float = 2.0, odometry: str = "world") -> RunResult:
    """Map ``world`` (a name, a world file or a :class:`~ndt2d_mapping.sim.world.World`)
    with ``preset`` while driving a :class:`CommandScript` of ``segments`` from ``spawn``
    (default: the world's); ``settle`` s at rest after the last segment.  Defaults as
    :func:`run_mapping` (``odometry``: the true pose, or a level of the wheel encoders)."""
    config: Settings = preset if isinstance(preset, Settings) else load_preset(preset)
    if isinstance(world, str):
        world_obj, world_spawn = resolve_world(world)
    else:
        world_obj, world_spawn = world, None
    spawn = spawn if spawn is not None else (world_spawn if world_spawn is not None else (0.0, 0.0, 0.0))
    script = CommandScript(list(segments) + [(0.0, 0.0, settle)])
    return _drive_and_map(world_obj.name, world_obj, spawn, config, script, False, seed,
                          sim_config or odometry_config(odometry, seed),
                          max_sim_time=1.0 + float(script.ends[-1]) + 5.0, progress=None)


def _drive_and_map(name: str, world_obj, spawn, config: Settings, driver, stop_and_scan: bool, seed: int,
                   sim_config: Optional[SimulatorConfig], max_sim_time: float,
                   progress: Optional[Callable[[float], None]]) -> RunResult:
    """Step the simulator, steer it with ``driver`` (``command(t, true pose)``, ``done``,
    ``progress``) from the true pose at CONTROL_RATE and map every scan; then score."""
    started = time.perf_counter()
    sim_config = replace(sim_config, real_time_factor=0.0)
    urdf = process_xacro()
    geometry = read_drive_geometry(urdf)
    laser_offset = (geometry.laser_offset[0], geometry.laser_offset[1], 0.0)
    session = Session(config, "odom")
    history = PoseHistory(max_age=5.0)
    source = HistorySource(history, laser_offset)
    truth_history = PoseHistory(max_age=1e9, capacity=1 << 16)   # the true laser pose, for the ATE
    true_path: List[tuple] = []
    max_tilt = 0.0
    with Simulation(world_obj, urdf, sim_config, spawn=spawn, geometry=geometry) as sim:
        control_every = max(1, int(round(sim_config.physics_rate / CONTROL_RATE)))
        latest = None
        waiting = []
        finish_time = None
        step = 0
        while sim.time < max_sim_time:
            step += 1
            out = sim.step()
            if out.odometry is not None:
                odom = out.odometry
                latest = odom
                history.append(odom.stamp, odom.pose, (odom.linear, odom.angular))
            if step % control_every == 0 and latest is not None:
                truth = sim.ground_truth()
                max_tilt = max(max_tilt, quaternion_tilt(*truth.orientation))
                if sim.time > 1.0:   # as drive_route: a moment for the mapper to start, then follow the truth
                    sim.set_command(*driver.command(sim.time, truth.pose))
                true_path.append(truth.pose)
                truth_history.append(sim.time, tuple(laser_poses.mounted(truth.pose, laser_offset)))
                if progress is not None and step % (control_every * 20) == 0:
                    progress(driver.progress)
            if out.scan is not None:
                waiting.append(out.scan)
            # As the node waits for tf, a scan waits until odometry covers its last ray.
            # (and, de-skewing with smoothed motion, half the window beyond it)
            while waiting and latest is not None and latest.stamp + 1e-9 >= waiting[0].stamp + \
                    waiting[0].time_increment * (len(waiting[0].ranges) - 1) + config.frontend.deskew_window / 2:
                session.process(waiting.pop(0), source)
            if driver.done:
                if finish_time is None:
                    finish_time = sim.time
                elif sim.time >= finish_time + 1.0:
                    break
        route_time = finish_time if finish_time is not None else sim.time
    path = np.array(true_path).reshape(-1, 3)
    session.update_map()
    scores = score_world(session.grid, config, world_obj, path, geometry.laser_offset[2])
    stats = session.statistics()
    stats["max_tilt_deg"] = math.degrees(max_tilt)
    result = RunResult(name, config.preset, stop_and_scan, route_time, finish_time is not None, scores, session, path,
                       time.perf_counter() - started, stats,
                       odometry="world" if sim_config.odometry_source == "world" else sim_config.odometry_level or "custom")
    result.ate, result.ate_max = trajectory_error(session, truth_history)
    result.loops_closed = stats.get("slam", {}).get("loops_closed", 0)
    return result


def trajectory_error(session: Session, truth: PoseHistory) -> Tuple[float, float]:
    """(RMS, max) distance [m] between the estimated laser pose of every scan and the true
    one at its stamp, in the world frame (no alignment: the map frame starts at the spawn
    pose, which is the world's)."""
    stamps, poses = session.backend.trajectory()
    inside = (stamps >= truth.times[0]) & (stamps <= truth.times[-1]) if len(truth) else np.zeros(0, dtype=bool)
    if not inside.any():
        return math.nan, math.nan
    error = se2.distance(poses[inside], truth.interpolate(stamps[inside]))
    return float(np.sqrt(np.mean(error ** 2))), float(error.max())


def score_world(grid, config: Settings, world, true_path: np.ndarray, laser_height: float,
                pose_spacing: float = 0.5) -> GroundTruthScores:
    """Score a map (its NDT ``grid``, built with ``config``) against ``world``: coverage
    from ray casts at the true poses every ``pose_spacing`` m of the path."""
    footprint = world.footprint(laser_height)
    poses = subsample_path(true_path, pose_spacing) if len(true_path) else np.zeros((0, 3))
    with RayCaster(world) as caster:
        hits = caster.cast(poses[:, :2], laser_height) if len(poses) else np.zeros((0, 2))
    visible = visible_surface_samples(hits)
    cells = grid.parameters()
    return score_against_truth(cells, config.cells.cell_size, footprint, visible, grid.nbytes(),
                               config.cells.ellipse_sigma)
