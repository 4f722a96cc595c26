"""PyBullet's window (``gui: true``) made into what a Gazebo user expects: no debug
panels (synthetic camera RGB / depth / segmentation previews), a camera that follows the
robot or looks down on the whole world, and the laser's hits and some of its rays drawn
in the scene (red points, dotted rays).  No rospy: :class:`~ndt2d_mapping.sim.simulation.Simulation` owns a
:class:`GuiView` when ``gui`` is on and calls it after its steps.

Keys in the window: 1 the camera behind the robot, 2 the top view, 3 a free camera
(PyBullet's mouse controls move it), 4 the laser drawing on and off.
PyBullet's own keys stay (w wireframe, g its panels back, ...).  The camera behind the
robot is pulled in front of the first wall between it and the robot (a ray test), so it
never looks at the robot through a wall.  The panels are off from the moment the window
opens (:func:`hide_panels`; the simulation also stops drawing while it loads).
"""
from __future__ import annotations

import math
import time
from typing import Callable, Optional, Sequence, Tuple

import numpy as np

from .config import GUI_CAMERAS, GuiConfig

KEYS = {ord("1"): "follow", ord("2"): "top", ord("3"): "free"}
LASER_KEY = ord("4")
HELP = "PyBullet window keys: 1 camera behind the robot, 2 top view, 3 free camera (mouse), 4 laser drawing on/off"
# The follow camera stays this far (m) on the robot's side of the first wall between them.
CAMERA_WALL_MARGIN = 0.2
FOLLOW_TARGET_HEIGHT = 0.2   # m above base_footprint the follow camera looks at
HIT_COLOUR = (0.9, 0.05, 0.05)
RAY_COLOUR = (1.0, 0.45, 0.35)


def follow_camera(x: float, y: float, yaw: float, distance: float, pitch: float,
                  target_height: float = FOLLOW_TARGET_HEIGHT) -> dict:
    """Arguments of ``resetDebugVisualizerCamera`` for a camera ``distance`` m behind the
    robot at (x, y) facing ``yaw`` (rad), looking down by ``pitch`` (rad, negative)."""
    # PyBullet's camera yaw is in degrees and 0 looks along +y: facing yaw means yaw − 90°.
    return dict(cameraDistance=distance, cameraYaw=math.degrees(yaw) - 90.0, cameraPitch=math.degrees(pitch),
                cameraTargetPosition=[x, y, target_height])


def follow_eye(x: float, y: float, yaw: float, distance: float, pitch: float,
               target_height: float = FOLLOW_TARGET_HEIGHT) -> np.ndarray:
    """Where the follow camera of :func:`follow_camera` is (world, m): ``distance`` m back
    from the target along the robot's heading ``yaw``, raised by ``-pitch``."""
    back = distance * math.cos(pitch)
    return np.array([x - back * math.cos(yaw), y - back * math.sin(yaw), target_height - distance * math.sin(pitch)])


def clear_distance(distance: float, hit_fraction: Optional[float]) -> float:
    """The follow camera's distance (m) from the target: ``distance``, or in front of the
    first wall on the way back from the target (``hit_fraction`` of ``distance`` along;
    None: nothing there) - CAMERA_WALL_MARGIN m short of it, or half way when it is nearer
    than twice that, so the camera is always on the target's side of the wall."""
    if hit_fraction is None:
        return distance
    hit = hit_fraction * distance
    return min(distance, hit - min(CAMERA_WALL_MARGIN, hit / 2.0))


def hide_panels(pybullet, client: int) -> None:
    """No debug panels in the window (PyBullet's own controls, the synthetic camera's RGB,
    depth and segmentation previews): call right after connecting, before loading."""
    p = pybullet
    for flag in (p.COV_ENABLE_GUI, p.COV_ENABLE_RGB_BUFFER_PREVIEW, p.COV_ENABLE_DEPTH_BUFFER_PREVIEW,
                 p.COV_ENABLE_SEGMENTATION_MARK_PREVIEW):
        p.configureDebugVisualizer(flag, 0, physicsClientId=client)


def top_camera(bounds: Sequence[float], projection: Sequence[float], top: float = 0.0, margin: float = 0.05) -> dict:
    """Arguments of ``resetDebugVisualizerCamera`` for a view straight down on the
    rectangle ``bounds`` (xmin, ymin, xmax, ymax; m), x to the right and y up, whose
    geometry reaches ``top`` m above the floor, given the window's ``projection`` matrix
    (16 numbers, column-major, as PyBullet reports it)."""
    x0, y0, x1, y1 = bounds
    half_width, half_height = (x1 - x0) / 2 * (1 + margin), (y1 - y0) / 2 * (1 + margin)
    # projection[0] = 1 / (aspect · tan(fov/2)), projection[5] = 1 / tan(fov/2): the
    # distance at which a half extent fills half the window, horizontally or vertically.
    # The camera looks at the tops of the walls, so that they fit too (it is a perspective view).
    distance = max(half_width * projection[0], half_height * projection[5], 1.0)
    return dict(cameraDistance=distance, cameraYaw=0.0, cameraPitch=-89.99,
                cameraTargetPosition=[(x0 + x1) / 2, (y0 + y1) / 2, top])


def laser_drawing(true_poses: np.ndarray, ranges: np.ndarray, angle_min: float, angle_increment: float,
                  height: float, lines: int, spacing: float = 0.08) -> Tuple[np.ndarray, np.ndarray]:
    """What to draw of a scan: its hit points (H, 3), and ``lines`` of its rays as dots
    every ``spacing`` m from the laser to the hit (D, 3); world frame, at the scan plane's
    ``height`` (m).  ``true_poses``: (beams, 3) laser (x, y, yaw) per ray.  (Dots, not
    lines: PyBullet draws any number of points in one call, but a line per call, and in
    its window each call waits for a frame - 72 lines at 20 Hz made the simulation 9
    times slower.)"""
    beams = len(ranges)
    angles = true_poses[:, 2] + angle_min + angle_increment * np.arange(beams)
    finite = np.isfinite(ranges)
    cos, sin = np.cos(angles), np.sin(angles)
    hits = np.column_stack([true_poses[:, 0] + ranges * cos, true_poses[:, 1] + ranges * sin,
                            np.full(beams, height)])[finite]
    if lines <= 0:
        return hits, np.zeros((0, 3))
    chosen = np.unique(np.linspace(0, beams - 1, min(lines, beams)).round().astype(int))
    chosen = chosen[finite[chosen]]
    steps = np.arange(spacing, max(1e-9, ranges[chosen].max(initial=0.0)), spacing)
    reach = steps[None, :] < ranges[chosen][:, None]                   # (rays, steps): dots short of the hit
    ray, step = np.nonzero(reach)
    index, distance = chosen[ray], steps[step]
    dots = np.column_stack([true_poses[index, 0] + distance * cos[index], true_poses[index, 1] + distance * sin[index],
                            np.full(len(index), height)])
    return hits, dots


class GuiView:
    """The window's camera and drawings, kept up to date at ``refresh_rate`` (wall time)."""

    def __init__(self, pybullet, client: int, config: GuiConfig, world_bounds: Optional[Sequence[float]],
                 laser_height: float, world_top: float = 0.0, clock=time.monotonic,
                 ray_test: Optional[Callable[[Sequence[float], Sequence[float]], Optional[float]]] = None):
        """``ray_test(start, end)``: the fraction of the way at which the segment first
        meets a wall (None: none), so that the follow camera stays in front of walls."""
        self._p, self._client = pybullet, client
        self._ray_test = ray_test
        self.config = config
        self.camera = config.camera
        self.show_laser = config.show_laser
        self.world_bounds = world_bounds
        self.world_top = world_top
        self.laser_height = laser_height
        self._clock = clock
        self._period = 1.0 / config.refresh_rate
        self._next_camera = self._next_laser = -math.inf
        self._points_id = self._rays_id = None
        hide_panels(pybullet, client)
        self._camera_changed = True
        self._held = set()              # keys seen down and not yet released

    # ------------------------------------------------------------- keys and camera
    def _poll_keys(self) -> None:
        """The keys pressed since the last poll.  PyBullet keeps one event a key until it
        is polled, and a release overwrites the press: a key tapped between two polls
        (20 Hz) shows only as released, so a release whose press was not seen counts."""
        p = self._p
        events = p.getKeyboardEvents(physicsClientId=self._client)
        for key, state in events.items():
            pressed = bool(state & p.KEY_WAS_TRIGGERED) or bool(state & p.KEY_WAS_RELEASED and key not in self._held)
            if state & p.KEY_IS_DOWN:
                self._held.add(key)
            else:
                self._held.discard(key)
            if not pressed:
                continue
            if key in KEYS and KEYS[key] != self.camera:
                self.camera = KEYS[key]
                self._camera_changed = True
            elif key == LASER_KEY:
                self.show_laser = not self.show_laser
                if not self.show_laser:
                    self._clear_laser()

    def set_camera(self, mode: str) -> None:
        """Switch the camera (as the keys 1-3 do): follow, top or free."""
        if mode not in GUI_CAMERAS:
            raise ValueError("camera must be one of {}, got {!r}".format(", ".join(GUI_CAMERAS), mode))
        self._camera_changed = self._camera_changed or mode != self.camera
        self.camera = mode

    def update(self, pose: Tuple[float, float, float]) -> None:
        """After a physics step: keys, and the camera for the robot at ``pose`` (x, y, yaw)."""
        now = self._clock()
        if now < self._next_camera:
            return
        self._next_camera = now + self._period
        self._poll_keys()
        p, cid = self._p, self._client
        if self.camera == "follow":
            p.resetDebugVisualizerCamera(**self.follow_view(pose), physicsClientId=cid)
        elif self.camera == "top" and self._camera_changed:
            bounds = self.world_bounds or (pose[0] - 5.0, pose[1] - 5.0, pose[0] + 5.0, pose[1] + 5.0)
            projection = p.getDebugVisualizerCamera(physicsClientId=cid)[3]
            p.resetDebugVisualizerCamera(**top_camera(bounds, projection, self.world_top), physicsClientId=cid)
        self._camera_changed = False

    def follow_view(self, pose: Tuple[float, float, float]) -> dict:
        """The follow camera's arguments for the robot at ``pose``, pulled in front of the
        first wall on the way back from the robot to where the camera would be (a ray
        test from the robot: the camera never looks at it through a wall)."""
        x, y, yaw = pose
        distance, pitch = self.config.follow_distance, self.config.follow_pitch
        if self._ray_test is not None:
            target = (x, y, FOLLOW_TARGET_HEIGHT)
            eye = follow_eye(x, y, yaw, distance, pitch, FOLLOW_TARGET_HEIGHT)
            distance = clear_distance(distance, self._ray_test(target, eye.tolist()))
        return follow_camera(x, y, yaw, distance, pitch, FOLLOW_TARGET_HEIGHT)

    # ------------------------------------------------------------- laser
    def show_scan(self, scan, true_poses: np.ndarray) -> None:
        """Draw a finished scan's hits and rays (at most at ``refresh_rate``) from the
        true laser pose of each ray (``true_poses``: (beams, 3))."""
        if not self.show_laser:
            return
        now = self._clock()
        if now < self._next_laser:
            return
        self._next_laser = now + self._period
        hits, dots = laser_drawing(true_poses, scan.ranges, scan.angle_min, scan.angle_increment,
                                   self.laser_height, self.config.laser_lines)
        self._points_id = self._draw_points(self._points_id, hits, HIT_COLOUR, 4)
        self._rays_id = self._draw_points(self._rays_id, dots, RAY_COLOUR, 1.5)

    def _draw_points(self, item: Optional[int], points: np.ndarray, colour, size: float) -> Optional[int]:
        """Draw ``points`` (N, 3) in place of ``item``; the new item (None if nothing is drawn)."""
        p, cid = self._p, self._client
        if not len(points):
            if item is not None:
                p.removeUserDebugItem(item, physicsClientId=cid)
            return None
        kwargs = {} if item is None else {"replaceItemUniqueId": item}
        return p.addUserDebugPoints(points.tolist(), [colour] * len(points), pointSize=size, physicsClientId=cid,
                                    **kwargs)

    def _clear_laser(self) -> None:
        for item in (self._points_id, self._rays_id):
            if item is not None:
                self._p.removeUserDebugItem(item, physicsClientId=self._client)
        self._points_id = self._rays_id = None
