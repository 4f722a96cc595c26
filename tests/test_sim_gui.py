"""PyBullet's window (gui: true) without a window: the camera's geometry checked with
PyBullet's own view and projection maths, the laser drawing against analytic points,
keys and throttling with a stand-in for pybullet; and, where xvfb-run exists, the real
window under Xvfb."""
import json
import math
import os
import shutil
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pybullet
import pytest

from ndt2d_mapping.sim.config import GuiConfig
from ndt2d_mapping.sim.gui import LASER_KEY, GuiView, follow_camera, laser_drawing, top_camera

HERE = os.path.dirname(os.path.abspath(__file__))


def eye_of(camera: dict) -> np.ndarray:
    """The camera's position in the world, from PyBullet's view matrix for these arguments."""
    view = pybullet.computeViewMatrixFromYawPitchRoll(camera["cameraTargetPosition"], camera["cameraDistance"],
                                                      camera["cameraYaw"], camera["cameraPitch"], 0.0, 2)
    world_to_camera = np.array(view).reshape(4, 4).T           # PyBullet's matrices are column-major
    return np.linalg.inv(world_to_camera)[:3, 3]


@pytest.mark.parametrize("yaw", [0.0, 1.0, -2.5])
def test_the_follow_camera_is_behind_and_above_the_robot(yaw):
    camera = follow_camera(2.0, -1.0, yaw, distance=3.5, pitch=-0.95)
    eye = eye_of(camera)
    offset = eye - np.array([2.0, -1.0, 0.2])
    heading = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    assert np.linalg.norm(offset) == pytest.approx(3.5, abs=1e-6)
    assert offset[2] == pytest.approx(3.5 * math.sin(0.95), abs=1e-6)                 # looking down by 0.95 rad
    assert np.dot(offset, heading) == pytest.approx(-3.5 * math.cos(0.95), abs=1e-6)  # straight behind
    assert abs(np.cross(heading, offset)[2]) < 1e-6


def test_the_top_view_shows_the_whole_world_x_right_y_up():
    bounds = (-3.0, 5.0, 47.0, 61.0)                          # 50 m x 56 m
    projection = pybullet.computeProjectionMatrixFOV(35.0, 1024 / 768, 0.1, 1000.0)
    camera = top_camera(bounds, projection, top=1.0)
    view = pybullet.computeViewMatrixFromYawPitchRoll(camera["cameraTargetPosition"], camera["cameraDistance"],
                                                      camera["cameraYaw"], camera["cameraPitch"], 0.0, 2)
    transform = np.array(projection).reshape(4, 4).T @ np.array(view).reshape(4, 4).T

    def screen(x, y, z):
        clip = transform @ [x, y, z, 1.0]
        return clip[:2] / clip[3]

    corners = np.array([screen(x, y, 1.0) for x in bounds[0::2] for y in bounds[1::2]])   # the tops of the walls
    assert np.all(np.abs(corners) <= 1.0)                     # all inside the window ...
    assert np.abs(corners).max() > 0.9                        # ... and filling it in one direction
    centre = screen(22.0, 33.0, 0.0)
    assert screen(32.0, 33.0, 0.0)[0] > centre[0] and screen(22.0, 43.0, 0.0)[1] > centre[1]   # x right, y up


def test_the_laser_drawing_puts_hits_and_dots_on_the_rays():
    beams = 8
    poses = np.tile([1.0, 2.0, 0.5], (beams, 1))
    ranges = np.array([1.0, 2.0, np.inf, 0.5, 1.5, 3.0, np.inf, 2.5])
    hits, dots = laser_drawing(poses, ranges, -math.pi, 2 * math.pi / beams, height=0.2, lines=4, spacing=0.1)
    angles = 0.5 - math.pi + 2 * math.pi / beams * np.arange(beams)
    finite = np.isfinite(ranges)
    expected = np.column_stack([1.0 + ranges[finite] * np.cos(angles[finite]),
                                2.0 + ranges[finite] * np.sin(angles[finite])])
    np.testing.assert_allclose(hits[:, :2], expected, atol=1e-12)
    assert np.all(hits[:, 2] == 0.2)
    # Rays 0, 2 (a miss: not drawn), 5 and 7, dots every 0.1 m short of the hit.
    offsets = dots[:, :2] - [1.0, 2.0]
    distance = np.hypot(*offsets.T)
    direction = np.arctan2(offsets[:, 1], offsets[:, 0])
    for ray in (0, 5, 7):
        on_ray = np.abs(np.remainder(direction - angles[ray] + math.pi, 2 * math.pi) - math.pi) < 1e-9
        assert on_ray.sum() == int(np.ceil(ranges[ray] / 0.1)) - 1
        assert distance[on_ray].max() < ranges[ray]
    assert len(dots) == 9 + 29 + 24
    hits, dots = laser_drawing(poses, ranges, -math.pi, 2 * math.pi / beams, 0.2, lines=0)
    assert len(hits) == 6 and len(dots) == 0


class FakePyBullet:
    """Records the calls GuiView makes; keys to report are queued in ``keys``."""

    COV_ENABLE_GUI, COV_ENABLE_RGB_BUFFER_PREVIEW, COV_ENABLE_DEPTH_BUFFER_PREVIEW = 1, 2, 3
    COV_ENABLE_SEGMENTATION_MARK_PREVIEW = 4
    KEY_WAS_TRIGGERED = 2

    def __init__(self):
        self.calls, self.keys, self.items = [], [], 0

    def configureDebugVisualizer(self, flag, value, physicsClientId):
        self.calls.append(("configure", flag, value))

    def getKeyboardEvents(self, physicsClientId):
        return {self.keys.pop(0): self.KEY_WAS_TRIGGERED} if self.keys else {}

    def resetDebugVisualizerCamera(self, physicsClientId, **camera):
        self.calls.append(("camera", camera))

    def getDebugVisualizerCamera(self, physicsClientId):
        return (1024, 768, None, pybullet.computeProjectionMatrixFOV(35.0, 1024 / 768, 0.1, 1000.0))

    def addUserDebugPoints(self, points, colours, pointSize, physicsClientId, replaceItemUniqueId=None):
        self.items += replaceItemUniqueId is None
        self.calls.append(("points", len(points), replaceItemUniqueId))
        return replaceItemUniqueId if replaceItemUniqueId is not None else self.items

    def removeUserDebugItem(self, item, physicsClientId):
        self.calls.append(("remove", item))


def scan():
    return SimpleNamespace(true_poses=np.zeros((720, 3)), ranges=np.full(720, 2.0, dtype=np.float32),
                           angle_min=-math.pi, angle_increment=2 * math.pi / 720)


def test_panels_off_keys_switch_the_camera_and_the_laser_and_refreshes_are_throttled():
    fake, clock = FakePyBullet(), [0.0]
    view = GuiView(fake, 0, GuiConfig(refresh_rate=10.0), (-5.0, -5.0, 5.0, 5.0), 0.2, 1.0, clock=lambda: clock[0])
    assert [c for c in fake.calls if c[0] == "configure"] == [("configure", flag, 0) for flag in (1, 2, 3, 4)]
    fake.calls.clear()
    view.update((1.0, 2.0, 0.0))
    view.update((1.1, 2.0, 0.0))                   # within 0.1 s: nothing
    assert [c[0] for c in fake.calls] == ["camera"]
    assert fake.calls[0][1]["cameraTargetPosition"][:2] == [1.0, 2.0]
    fake.keys.append(ord("2"))
    clock[0] = 0.2
    view.update((1.2, 2.0, 0.0))
    assert view.camera == "top" and fake.calls[-1][1]["cameraTargetPosition"] == [0.0, 0.0, 1.0]
    calls = len(fake.calls)
    clock[0] = 0.4
    view.update((1.3, 2.0, 0.0))                   # the top view stays where it was put
    fake.keys.append(ord("3"))
    clock[0] = 0.6
    view.update((1.4, 2.0, 0.0))
    assert view.camera == "free" and len(fake.calls) == calls
    view.show_scan(scan())
    assert [c[:2] for c in fake.calls[calls:]] == [("points", 720), ("points", 48 * 24)]
    fake.keys.append(LASER_KEY)
    clock[0] = 0.8
    view.update((1.5, 2.0, 0.0))
    assert not view.show_laser and [c[0] for c in fake.calls[-2:]] == ["remove", "remove"]
    calls = len(fake.calls)
    clock[0] = 1.0
    view.show_scan(scan())
    assert len(fake.calls) == calls                # laser off: nothing drawn


WINDOW_PROBE = """
import json, sys, time
sys.path.insert(0, {tests!r})
from helpers import box_room, robot_urdf
from ndt2d_mapping.sim.config import simulator_config_from_dict
from ndt2d_mapping.sim.simulation import Simulation
config = simulator_config_from_dict({{"gui": True, "gui_view": {{"refresh_rate": 1000.0}}}})
with Simulation(box_room(4, 3), robot_urdf(), config, spawn=(1.0, -0.5, 0.7)) as sim:
    p, cid = sim._p, sim._client
    sim.run(0.5)
    follow = p.getDebugVisualizerCamera(physicsClientId=cid)
    sim.view.set_camera("top")
    sim.run(0.1)
    time.sleep(1.0)           # the window takes the new camera with its next frame
    top = p.getDebugVisualizerCamera(physicsClientId=cid)
    print(json.dumps({{"pose": sim.true_pose(), "follow": [follow[8], follow[9], follow[10], follow[11]],
                      "top": [top[9], top[11]], "laser_items": [sim.view._points_id, sim.view._rays_id]}}))
"""


@pytest.mark.skipif(shutil.which("xvfb-run") is None, reason="xvfb-run is not installed (apt-get install xvfb)")
def test_the_window_under_xvfb_follows_the_robot_and_shows_the_world_from_above():
    process = subprocess.run(["xvfb-run", "-a", "-s", "-screen 0 1280x800x24", sys.executable, "-c",
                              WINDOW_PROBE.format(tests=HERE)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                             timeout=120, universal_newlines=True)
    lines = [line for line in process.stdout.splitlines() if line.startswith("{")]
    assert process.returncode == 0 and lines, process.stdout[-3000:]
    result = json.loads(lines[-1])
    x, y, yaw = result["pose"]
    camera_yaw, pitch, distance, target = result["follow"]
    assert target[:2] == pytest.approx([x, y], abs=0.01)
    assert camera_yaw == pytest.approx(math.degrees(yaw) - 90.0, abs=0.5)
    assert pitch == pytest.approx(math.degrees(-0.95), abs=0.5) and distance == pytest.approx(3.5, abs=0.01)
    top_pitch, top_target = result["top"]
    assert top_pitch < -89.0 and top_target[:2] == pytest.approx([0.0, 0.0], abs=0.01)
    assert all(item is not None for item in result["laser_items"])
