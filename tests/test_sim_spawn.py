"""The spawn pose checked against the world (no ROS master): a robot that would start
inside or against a wall is refused with the nearest free spot, a spawn far outside
the world is warned about; checked against point-to-rectangle distances by hand."""
import math

import pybullet
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from helpers import box, box_room, exact_config, robot_urdf
from ndt2d_mapping.errors import ConfigError
from ndt2d_mapping.sim.simulation import Simulation
from ndt2d_mapping.sim.spawn import CLEARANCE, SEARCH_RADIUS, RobotExtent, check_spawn
from ndt2d_mapping.sim.world import World

# urdf/myrobot.xacro: the body 0.40 x 0.30 m, its centre 0.05 m behind the axle (so its
# far corners 0.25 m back, 0.15 m aside), the laser's top at 0.20 + 0.05 / 2 m.
ROBOT = RobotExtent(radius=math.hypot(0.25, 0.15), bottom=0.02, top=0.225)
HALF_X, HALF_Y, WALL = 4.0, 3.0, 0.2


def wall_gap(x, y):
    """Distance (m) from (x, y) to the nearest wall of box_room(4, 3) (0 inside one):
    point-to-rectangle distances of its four walls."""
    t = WALL
    walls = [(HALF_X + t / 2, 0, t, 2 * HALF_Y + 2 * t), (-HALF_X - t / 2, 0, t, 2 * HALF_Y + 2 * t),
             (0, HALF_Y + t / 2, 2 * HALF_X + 2 * t, t), (0, -HALF_Y - t / 2, 2 * HALF_X + 2 * t, t)]
    return min(math.hypot(max(abs(x - cx) - sx / 2, 0.0), max(abs(y - cy) - sy / 2, 0.0)) for cx, cy, sx, sy in walls)


def test_the_robots_extent_is_read_from_its_links():
    with Simulation(box_room(HALF_X, HALF_Y), robot_urdf(), exact_config(), spawn=(0.0, 0.0, 0.0)) as sim:
        extent = sim.robot_extent
        assert sim.spawn_warnings == []
    assert extent.radius == pytest.approx(ROBOT.radius, abs=2e-3)
    assert extent.top == pytest.approx(ROBOT.top, abs=2e-3)


def test_a_spawn_inside_a_wall_is_refused_naming_the_wall_and_the_nearest_free_spot():
    world = box_room(HALF_X, HALF_Y)
    with pytest.raises(ConfigError) as error:
        check_spawn(world, (HALF_X + 0.1, 0.5, 0.0), ROBOT, sight=30.0)
    message = str(error.value)
    assert "spawn (4.1, 0.5) in world box_room puts the robot's centre inside the static shape 'east'" in message
    assert "would start inside a wall" in message and "spawn_x / spawn_y" in message
    x, y = (float(v) for v in message.split("the nearest free spot is (")[1].rstrip(")").split(", "))
    # Free: clear of every wall by the robot's radius (and the margin); and nearest: the
    # closest such point is straight west, at x = 4 - radius - CLEARANCE (rings 0.1 m apart).
    assert wall_gap(x, y) >= ROBOT.radius + CLEARANCE - 0.005
    nearest = HALF_X + 0.1 - (HALF_X - ROBOT.radius - CLEARANCE)
    assert nearest <= math.hypot(x - HALF_X - 0.1, y - 0.5) <= nearest + 0.1 + 0.005


def test_a_spawn_whose_body_overlaps_a_wall_is_refused_with_the_gap():
    with pytest.raises(ConfigError, match=r"puts the robot's body \(radius 0.292 m\) into the static shape 'north' "
                                          r"\(its centre 0.15 m from it\)"):
        check_spawn(box_room(HALF_X, HALF_Y), (0.0, HALF_Y - 0.15, 1.0), ROBOT, sight=30.0)


@settings(max_examples=150, deadline=None)
@given(st.floats(-HALF_X - 1, HALF_X + 1), st.floats(-HALF_Y - 1, HALF_Y + 1))
def test_spawns_are_refused_exactly_where_the_robot_would_touch_a_wall(x, y):
    gap = wall_gap(x, y)
    if abs(gap - ROBOT.radius) < 1e-6:
        return                                              # on the boundary: either is right
    if gap < ROBOT.radius:
        with pytest.raises(ConfigError, match="would start inside a wall"):
            check_spawn(box_room(HALF_X, HALF_Y), (x, y, 0.0), ROBOT, sight=30.0)
    else:
        assert check_spawn(box_room(HALF_X, HALF_Y), (x, y, 0.0), ROBOT, sight=30.0) == []


def test_shapes_above_or_below_the_robot_and_movable_ones_do_not_block_it():
    table_top = box(0.0, 0.0, 1.0, 1.0, height=0.05)
    table_top.pose[2, 3] = 0.75                            # 0.725-0.775 m: above the robot's 0.225 m
    rug = box(0.0, 0.0, 2.0, 2.0, height=0.01)             # 0-0.01 m: under its wheels' 0.02 m
    chair = box(0.1, 0.0, 0.4, 0.4, name="chair")
    object.__setattr__(chair, "static", False)             # a movable model: pushed, not a wall
    world = World("furnished", [table_top, rug, chair])
    assert check_spawn(world, (0.0, 0.0, 0.0), ROBOT, sight=30.0) == []
    step = box(0.0, 0.0, 2.0, 2.0, height=0.05, name="step")        # 0-0.05 m: the body is in it
    with pytest.raises(ConfigError, match="inside the static shape 'step'"):
        check_spawn(World("step", [step]), (0.0, 0.0, 0.0), ROBOT, sight=30.0)


def test_no_free_spot_nearby_is_said_so():
    block = box(0.0, 0.0, 2 * SEARCH_RADIUS + 4, 2 * SEARCH_RADIUS + 4, name="solid")
    with pytest.raises(ConfigError, match="free spot: none found within 5 m"):
        check_spawn(World("solid", [block]), (0.0, 0.0, 0.0), ROBOT, sight=30.0)


def test_the_search_for_a_free_spot_in_a_dense_plan_gives_up_soon(monkeypatch):
    """Inside a one-pixel checkerboard (5 cm squares) nowhere is free: the search stops
    when its work runs out, and says how far it looked."""
    import ndt2d_mapping.sim.spawn as spawn

    squares = [box(0.05 * i + 0.025, 0.05 * j + 0.025, 0.05, 0.05) for i in range(120) for j in range(120)
               if (i + j) % 2 == 0]
    monkeypatch.setattr(spawn, "MAX_SEARCH_WORK", 300_000)
    with pytest.raises(ConfigError) as error:
        check_spawn(World("board", squares), (3.0, 3.0, 0.0), ROBOT, sight=30.0)
    searched = float(str(error.value).split("none found within ")[1].split(" m")[0])
    assert 0.0 <= searched < SEARCH_RADIUS


def test_a_spawn_far_outside_the_world_is_warned_about_and_one_in_sight_is_not():
    world = box_room(HALF_X, HALF_Y)
    (warning,) = check_spawn(world, (100.0, 0.0, 0.0), ROBOT, sight=30.0)
    assert warning.startswith("spawn (100, 0) lies 95.8 m outside world box_room (x -4.2..4.2, y -3.2..3.2 m), beyond "
                              "the laser's range_max of 30 m: the robot sees nothing there")
    assert check_spawn(world, (30.0, 10.0, 0.0), ROBOT, sight=30.0) == []       # 26.9 m away: in sight


@pytest.mark.parametrize("spawn, message", [
    ((1e300, 0.0, 0.0), r"spawn \(1e\+300, 0\) lies beyond 1e\+05 m from the origin of world box_room"),
    ((0.0, -2e5, 0.0), r"spawn \(0, -2e\+05\) lies beyond"),
    ((math.nan, 0.0, 0.0), "the spawn pose must be 3 finite numbers"),
    ((0.0, 0.0, math.inf), "the spawn pose must be 3 finite numbers"),
])
def test_absurd_spawn_poses_are_refused(spawn, message):
    with pytest.raises(ConfigError, match=message):
        check_spawn(box_room(HALF_X, HALF_Y), spawn, ROBOT, sight=30.0)


def test_the_simulation_refuses_a_spawn_in_a_wall_and_leaves_no_client(monkeypatch):
    clients = []
    connect = pybullet.connect

    def recording_connect(*args, **kwargs):
        clients.append(connect(*args, **kwargs))
        return clients[-1]

    monkeypatch.setattr(pybullet, "connect", recording_connect)
    with pytest.raises(ConfigError, match="inside the static shape 'west'"):
        Simulation(box_room(HALF_X, HALF_Y), robot_urdf(), exact_config(), spawn=(-HALF_X - 0.1, 0.0, 0.0))
    assert len(clients) == 1 and not pybullet.isConnected(physicsClientId=clients[0])
