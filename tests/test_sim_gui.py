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
import time

import numpy as np
import pybullet
import pytest

from hypothesis import given, settings
from hypothesis import strategies as st

from helpers import box, box_room, exact_config, robot_urdf
from ndt2d_mapping.sim.config import GuiConfig, simulator_config_from_dict
from ndt2d_mapping.sim.gui import (CAMERA_WALL_MARGIN, FOLLOW_TARGET_HEIGHT, LASER_KEY, GuiView, follow_camera,
                                   follow_eye, laser_drawing, top_camera)
from ndt2d_mapping.sim.simulation import Simulation
from ndt2d_mapping.sim.world import World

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


@settings(max_examples=40, deadline=None)
@given(st.floats(-20, 20), st.floats(-20, 20), st.floats(-math.pi, math.pi), st.floats(0.5, 10),
       st.floats(-1.5, -0.05))
def test_follow_eye_is_where_pybullet_puts_the_follow_camera(x, y, yaw, distance, pitch):
    np.testing.assert_allclose(follow_eye(x, y, yaw, distance, pitch),
                               eye_of(follow_camera(x, y, yaw, distance, pitch)), atol=1e-4)


def tall_room(half_x=4.0, half_y=3.0, height=2.5, thickness=0.2):
    """box_room's walls 2.5 m tall, as the shipped worlds' (the camera, 2.9 m up, cannot
    look over them)."""
    t = thickness
    return World("tall_room", [
        box(half_x + t / 2, 0, t, 2 * half_y + 2 * t, height, name="east"),
        box(-half_x - t / 2, 0, t, 2 * half_y + 2 * t, height, name="west"),
        box(0, half_y + t / 2, 2 * half_x + 2 * t, t, height, name="north"),
        box(0, -half_y - t / 2, 2 * half_x + 2 * t, t, height, name="south")])


def test_the_follow_camera_is_pulled_in_front_of_a_wall_behind_the_robot():
    """The robot 1 m from the west wall facing east: 3.5 m back the camera would be 1.03 m
    beyond the wall (outside the room, the wall between it and the robot).  The ray from
    the target back to it meets the wall's inner face x = -4 where the camera is set,
    CAMERA_WALL_MARGIN in front; in the middle of the room nothing moves it."""
    with Simulation(tall_room(), robot_urdf(), exact_config(), spawn=(0.0, 0.0, 0.0)) as sim:
        fake = FakePyBullet()
        view = GuiView(fake, 0, GuiConfig(), None, 0.2, 2.5, clock=lambda: 0.0, ray_test=sim.camera_ray)
        camera = view.follow_view((-3.0, 0.5, 0.0))
        free = view.follow_view((1.0, 0.5, 0.3))
    back = 3.5 * math.cos(0.95)                               # horizontal run of the full distance
    hit = 3.5 * (1.0 / back)                                  # along the ray to x = -4: 1 m of the run
    assert camera["cameraDistance"] == pytest.approx(hit - CAMERA_WALL_MARGIN, abs=1e-3)
    assert eye_of(camera)[0] > -4.0 + 0.1                     # in the room, in front of the wall
    assert free["cameraDistance"] == 3.5 and camera["cameraTargetPosition"] == [-3.0, 0.5, FOLLOW_TARGET_HEIGHT]


@pytest.fixture(scope="module")
def room_sim():
    with Simulation(tall_room(), robot_urdf(), exact_config(), spawn=(0.0, 0.0, 0.0)) as sim:
        yield sim


@settings(max_examples=80, deadline=None)
@given(st.floats(-3.6, 3.6), st.floats(-2.6, 2.6), st.floats(-math.pi, math.pi))
def test_the_follow_camera_never_looks_at_the_robot_through_a_wall(room_sim, x, y, yaw):
    view = GuiView(FakePyBullet(), 0, GuiConfig(), None, 0.2, 2.5, clock=lambda: 0.0, ray_test=room_sim.camera_ray)
    camera = view.follow_view((x, y, yaw))
    eye = eye_of(camera)
    assert room_sim.camera_ray([x, y, FOLLOW_TARGET_HEIGHT], eye.tolist()) is None
    inside = abs(eye[0]) < 4.0 and abs(eye[1]) < 3.0
    assert (inside or eye[2] > 2.5) and 0.0 < camera["cameraDistance"] <= 3.5     # in the room, or over its walls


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
    KEY_IS_DOWN, KEY_WAS_TRIGGERED, KEY_WAS_RELEASED = pybullet.KEY_IS_DOWN, pybullet.KEY_WAS_TRIGGERED, \
        pybullet.KEY_WAS_RELEASED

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
    from ndt2d_mapping.scan import ScanData

    step = 2 * math.pi / 720
    return ScanData(stamp=1.0, ranges=np.full(720, 2.0), angle_min=-math.pi, angle_max=math.pi - step,
                    angle_increment=step, frame_id="laser")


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
    view.show_scan(scan(), np.zeros((720, 3)))
    assert [c[:2] for c in fake.calls[calls:]] == [("points", 720), ("points", 48 * 24)]
    fake.keys.append(LASER_KEY)
    clock[0] = 0.8
    view.update((1.5, 2.0, 0.0))
    assert not view.show_laser and [c[0] for c in fake.calls[-2:]] == ["remove", "remove"]
    calls = len(fake.calls)
    clock[0] = 1.0
    view.show_scan(scan(), np.zeros((720, 3)))
    assert len(fake.calls) == calls                # laser off: nothing drawn


def test_a_key_tapped_between_two_polls_counts_once():
    """PyBullet keeps one event a key until it is polled, and a release overwrites its
    press: a tap between two polls shows only as released, and counts; a press seen and
    then its release count once."""
    fake, clock = FakePyBullet(), [0.0]
    view = GuiView(fake, 0, GuiConfig(refresh_rate=10.0), (-5.0, -5.0, 5.0, 5.0), 0.2, 1.0, clock=lambda: clock[0])
    events = [{ord("2"): pybullet.KEY_WAS_RELEASED},                                       # a tap
              {LASER_KEY: pybullet.KEY_IS_DOWN | pybullet.KEY_WAS_TRIGGERED},              # a press ...
              {LASER_KEY: pybullet.KEY_IS_DOWN},                                           # ... held ...
              {LASER_KEY: pybullet.KEY_WAS_RELEASED},                                      # ... released
              {ord("1"): pybullet.KEY_WAS_TRIGGERED | pybullet.KEY_WAS_RELEASED}]          # a tap seen pressed
    fake.getKeyboardEvents = lambda physicsClientId: events.pop(0) if events else {}
    seen = []
    for step in range(5):
        clock[0] = 0.2 * (step + 1)
        view.update((0.0, 0.0, 0.0))
        seen.append((view.camera, view.show_laser))
    assert seen == [("top", True), ("top", False), ("top", False), ("top", False), ("follow", False)]


def test_the_window_has_no_panels_and_draws_nothing_while_the_world_loads(monkeypatch):
    """The order of PyBullet calls of a gui simulation (connected in DIRECT mode here): the
    panels and previews off and drawing off before the first body, drawing on after the
    last, and the camera on the robot before the first step."""
    calls = []
    real = {name: getattr(pybullet, name) for name in ("connect", "configureDebugVisualizer", "createCollisionShape",
                                                       "createMultiBody", "loadURDF", "resetDebugVisualizerCamera")}

    def recorder(name):
        def call(*args, **kwargs):
            calls.append((name,) + args[:2])
            return real[name](*args, **kwargs)
        return call

    for name in real:
        monkeypatch.setattr(pybullet, name, recorder(name))
    monkeypatch.setattr(pybullet, "connect", lambda *args, **kwargs: real["connect"](pybullet.DIRECT))
    config = simulator_config_from_dict({"gui": True})
    with Simulation(box_room(4, 3), robot_urdf(), config, spawn=(1.0, -0.5, 0.7)):
        pass
    configure = [c[1:] for c in calls if c[0] == "configureDebugVisualizer"]
    first_body = next(i for i, c in enumerate(calls) if c[0] in ("createCollisionShape", "loadURDF"))
    last_body = max(i for i, c in enumerate(calls) if c[0] in ("createMultiBody", "loadURDF"))
    before = [c[1:] for c in calls[:first_body] if c[0] == "configureDebugVisualizer"]
    off = [(flag, 0) for flag in (pybullet.COV_ENABLE_GUI, pybullet.COV_ENABLE_RGB_BUFFER_PREVIEW,
                                  pybullet.COV_ENABLE_DEPTH_BUFFER_PREVIEW,
                                  pybullet.COV_ENABLE_SEGMENTATION_MARK_PREVIEW)]
    assert before == off + [(pybullet.COV_ENABLE_RENDERING, 0)]
    on = calls.index(("configureDebugVisualizer", pybullet.COV_ENABLE_RENDERING, 1))
    assert on > last_body and configure.count((pybullet.COV_ENABLE_RENDERING, 1)) == 1
    assert (pybullet.COV_ENABLE_GUI, 1) not in configure
    assert any(c[0] == "resetDebugVisualizerCamera" for c in calls[on:])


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


needs_a_display = pytest.mark.skipif(shutil.which("xvfb-run") is None,
                                     reason="xvfb-run is not installed (apt-get install xvfb)")

KEYS_PROBE = """
import json, subprocess, sys, time
sys.path.insert(0, {tests!r})
from helpers import box_room, robot_urdf
from ndt2d_mapping.sim.config import simulator_config_from_dict
from ndt2d_mapping.sim.simulation import Simulation
config = simulator_config_from_dict({{"gui": True}})
with Simulation(box_room(4, 3), robot_urdf(), config, spawn=(1.0, -0.5, 0.7)) as sim:
    sim.run(0.2)
    seen = []
    for key in ["2", "3", "4", "4", "1"]:
        # A tap as xdotool types it: press and release within microseconds, between two polls.
        subprocess.run(["xdotool", "mousemove", "512", "384", "key", key], check=True)
        before, end = (sim.view.camera, sim.view.show_laser), time.monotonic() + 5.0
        while time.monotonic() < end and (sim.view.camera, sim.view.show_laser) == before:
            sim.step()
            time.sleep(0.002)
        seen.append([sim.view.camera, sim.view.show_laser])
    print(json.dumps(seen))
"""


@needs_a_display
@pytest.mark.skipif(shutil.which("xdotool") is None, reason="xdotool is not installed (apt-get install xdotool)")
def test_the_documented_keys_work_in_the_window_under_xvfb():
    process = subprocess.run(["xvfb-run", "-a", "-s", "-screen 0 1280x800x24", sys.executable, "-c",
                              KEYS_PROBE.format(tests=HERE)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                             timeout=180, universal_newlines=True)
    lines = [line for line in process.stdout.splitlines() if line.startswith("[")]
    assert process.returncode == 0 and lines, process.stdout[-3000:]
    assert json.loads(lines[-1]) == [["top", True], ["free", True], ["free", False], ["free", True],
                                     ["follow", True]]


ROOMS_PROBE = """
import json, sys, time
sys.path.insert(0, {tests!r})
from helpers import robot_urdf
from ndt2d_mapping.sim.config import simulator_config_from_dict
from ndt2d_mapping.sim.simulation import Simulation
from ndt2d_mapping.sim.worlds import resolve_world
world, spawn = resolve_world("rooms")
with Simulation(world, robot_urdf(), simulator_config_from_dict({{"gui": True}}), spawn=spawn) as sim:
    time.sleep(1.0)           # no step yet: the window takes the camera set at the start with its next frame
    camera = sim._p.getDebugVisualizerCamera(physicsClientId=sim._client)
    print(json.dumps({{"spawn": spawn, "yaw": camera[8], "pitch": camera[9], "distance": camera[10],
                      "target": camera[11], "extent": world.extent()}}))
"""


@needs_a_display
def test_the_window_opens_on_the_robot_at_the_rooms_spawn_in_front_of_its_outer_wall():
    """At the rooms world's spawn (1.3, 1.7) facing east, 3.5 m back the camera was 0.7 m
    beyond the outer west wall (x = -0.075 m) and the window showed the wall."""
    process = subprocess.run(["xvfb-run", "-a", "-s", "-screen 0 1280x800x24", sys.executable, "-c",
                              ROOMS_PROBE.format(tests=HERE)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                             timeout=180, universal_newlines=True)
    lines = [line for line in process.stdout.splitlines() if line.startswith("{")]
    assert process.returncode == 0 and lines, process.stdout[-3000:]
    result = json.loads(lines[-1])
    x, y, yaw = result["spawn"]
    assert result["target"][:2] == pytest.approx([x, y], abs=1e-3)
    eye = eye_of(dict(cameraTargetPosition=result["target"], cameraDistance=result["distance"],
                      cameraYaw=result["yaw"], cameraPitch=result["pitch"]))
    # The wall's inner face at x = 0.075: the ray back from the target meets it 1.225 m
    # into its 3.5 cos(0.95) m run; the camera stands CAMERA_WALL_MARGIN in front.
    hit = 3.5 * (x - 0.075) / (3.5 * math.cos(0.95))
    assert result["distance"] == pytest.approx(hit - CAMERA_WALL_MARGIN, abs=0.01)
    assert eye[0] > 0.075 and result["extent"][0] < 0.0
