"""The robot stays level, as a real one does (issue 9): its true 3D orientation while it
accelerates, brakes, reverses and turns, its centre of mass against the robot
description, and the ground truth's pitch and roll on a slope.  No ROS master."""
import math
import re

import numpy as np
import pybullet
import pytest

from helpers import box_room, exact_config, robot_urdf
from ndt2d_mapping.sim.robot_description import DEFAULT_XACRO
from ndt2d_mapping.sim.simulation import Simulation
from ndt2d_mapping.sim.world import PLANE, Primitive, World

MAX_TILT_DEG = 0.5

# (name, phases of (linear m/s, angular rad/s, seconds)); every phase ends abruptly: the
# next command is sent at once and the drive ramps at its acceleration limits
# (1.0 m/s², 3.0 rad/s²), as when a key is released.
MOTIONS = [
    ("full acceleration to 1.0 m/s", [(1.0, 0.0, 2.0)]),
    ("abrupt stop from 0.3 m/s", [(0.3, 0.0, 2.0), (0.0, 0.0, 1.5)]),
    ("abrupt stop from 0.5 m/s", [(0.5, 0.0, 2.0), (0.0, 0.0, 1.5)]),
    ("abrupt stop from 1.0 m/s", [(1.0, 0.0, 2.0), (0.0, 0.0, 1.5)]),
    ("reversing at -0.5 m/s, then a stop", [(-0.5, 0.0, 2.0), (0.0, 0.0, 1.5)]),
    ("1.0 m/s forward straight to 1.0 m/s backward", [(1.0, 0.0, 2.0), (-1.0, 0.0, 2.5), (0.0, 0.0, 1.5)]),
    ("turning on the spot at 2 rad/s, either way", [(0.0, 2.0, 1.5), (0.0, -2.0, 1.5), (0.0, 0.0, 1.0)]),
    ("arc 0.5 m/s, 1 rad/s, then a stop", [(0.5, 1.0, 2.5), (0.0, 0.0, 1.5)]),
    ("arc 1.0 m/s, 2 rad/s (2 m/s² sideways), then a stop", [(1.0, 2.0, 2.5), (0.0, 0.0, 1.5)]),
]


def roll_pitch_deg(quaternion):
    """Roll and pitch (degrees) of a quaternion (x, y, z, w), from PyBullet's rotation
    matrix (not the simulator's own conversions): R = Rz(yaw)·Ry(pitch)·Rx(roll)."""
    r = np.array(pybullet.getMatrixFromQuaternion(quaternion)).reshape(3, 3)
    return math.degrees(math.atan2(r[2, 1], r[2, 2])), math.degrees(-math.asin(max(-1.0, min(1.0, r[2, 0]))))


def drive_phases(sim, phases):
    """Send each phase's command every 0.1 s (a teleop's repeat rate) for its duration;
    the largest |roll| and |pitch| (degrees) of any physics step."""
    worst_roll = worst_pitch = 0.0
    for linear, angular, seconds in phases:
        for i in range(int(round(seconds * sim.config.physics_rate))):
            if i % 24 == 0:
                sim.set_command(linear, angular)
            sim.step()
            roll, pitch = roll_pitch_deg(sim.ground_truth().orientation)
            worst_roll, worst_pitch = max(worst_roll, abs(roll)), max(worst_pitch, abs(pitch))
    return worst_roll, worst_pitch


@pytest.mark.parametrize("name, phases", MOTIONS, ids=[m[0] for m in MOTIONS])
def test_the_robot_stays_level(name, phases):
    with Simulation(box_room(15, 15), robot_urdf(), exact_config()) as sim:
        sim.run(0.5)
        roll, pitch = drive_phases(sim, phases)
        truth = sim.ground_truth()
    # Measured before the fix: 4.8 deg after 0.3 m/s, 7.8 deg after 0.5 and 1.0 m/s and
    # reversing (nose down until the body's front edge touched the floor).
    assert pitch <= MAX_TILT_DEG, "{}: pitch reached {:.2f} deg".format(name, pitch)
    assert roll <= MAX_TILT_DEG, "{}: roll reached {:.2f} deg".format(name, roll)
    assert abs(truth.position[2]) < 0.002   # base_footprint stays on the floor


def xacro_properties():
    """The plain numbers among urdf/myrobot.xacro's properties, by name (text)."""
    text = open(DEFAULT_XACRO).read()
    return {m.group(1): m.group(2) for m in re.finditer(r'<xacro:property name="(\w+)" value="([^"$]+)"', text)}


def test_the_simulated_centre_of_mass_is_the_descriptions():
    """PyBullet's URDF_MERGE_FIXED_LINKS put each merged link's mass at its link frame,
    ignoring <inertial><origin>: the body's 4 kg sat on the axle instead of 5 cm behind
    it, and braking at 1 m/s² tipped the robot forward.  The whole robot's centre of
    mass in PyBullet must be the one the xacro properties give."""
    k = {name: float(value) for name, value in xacro_properties().items()}
    parts = [  # (mass, x, z) in base_footprint, from the xacro's properties
        (k["body_mass"], k["body_offset_x"], k["body_clearance"] + k["body_height"] / 2),
        (2 * k["wheel_mass"], 0.0, k["wheel_radius"]),
        (k["caster_mass"], k["rear_caster_x"], k["caster_radius"]),
        (k["caster_mass"], k["front_caster_x"], k["caster_radius"] + k["front_caster_clearance"]),
        (k["laser_mass"], 0.0, k["laser_height"]),
    ]
    total = sum(m for m, _, _ in parts)
    expected_x = sum(m * x for m, x, _ in parts) / total
    expected_z = sum(m * z for m, _, z in parts) / total
    with Simulation(box_room(4, 4), robot_urdf(), exact_config(), spawn=(0.0, 0.0, 0.0)) as sim:
        sim.run(1.0)   # at rest on the floor
        p, robot, cid = sim._p, sim._robot, sim._client
        bodies = [(p.getDynamicsInfo(robot, -1, physicsClientId=cid)[0],
                   p.getBasePositionAndOrientation(robot, physicsClientId=cid)[0])]
        for link in range(p.getNumJoints(robot, physicsClientId=cid)):
            bodies.append((p.getDynamicsInfo(robot, link, physicsClientId=cid)[0],
                           p.getLinkState(robot, link, physicsClientId=cid)[0]))   # the link's centre of mass
        truth = sim.ground_truth()
    mass = sum(m for m, _ in bodies)
    rotation = np.array(pybullet.getMatrixFromQuaternion(truth.orientation)).reshape(3, 3)
    com = rotation.T @ (sum(m * np.asarray(c) for m, c in bodies) / mass - np.asarray(truth.position))
    assert mass == pytest.approx(total, abs=0.002)      # (+ the 1 g of base_footprint)
    assert com[0] == pytest.approx(expected_x, abs=1e-3)
    assert com[1] == pytest.approx(0.0, abs=1e-4)
    assert com[2] == pytest.approx(expected_z, abs=1e-3)


def test_the_robot_rests_on_its_wheels_and_the_rear_caster():
    """Static equilibrium about the rear caster: the wheels carry W·(x_com − x_rear) /
    (0 − x_rear), the rear caster the rest, the front caster (1 mm up) nothing - so the
    driven wheels keep their grip and the encoders their exactness."""
    k = {name: float(value) for name, value in xacro_properties().items()}
    with Simulation(box_room(4, 4), robot_urdf(), exact_config(), spawn=(0.0, 0.0, 0.0)) as sim:
        sim.run(1.0)
        p, robot, cid = sim._p, sim._robot, sim._client
        names = {p.getJointInfo(robot, j, physicsClientId=cid)[12].decode(): j
                 for j in range(p.getNumJoints(robot, physicsClientId=cid))}
        loads = {}
        for contact in p.getContactPoints(bodyA=robot, physicsClientId=cid):
            loads[contact[3]] = loads.get(contact[3], 0.0) + contact[9]    # link, normal force (N)
        masses = [p.getDynamicsInfo(robot, link, physicsClientId=cid)[0] for link in [-1] + list(names.values())]
        states = [p.getLinkState(robot, link, physicsClientId=cid)[0] for link in names.values()]
        com_x = (sum(m * s[0] for m, s in zip(masses[1:], states)) / sum(masses))   # base_footprint: 1 g at x = 0
    weight = sum(masses) * 9.81
    wheels = weight * (com_x - k["rear_caster_x"]) / (0.0 - k["rear_caster_x"])
    left, right = loads.get(names["left_wheel_link"], 0.0), loads.get(names["right_wheel_link"], 0.0)
    assert left + right == pytest.approx(wheels, rel=0.02)
    assert left == pytest.approx(right, rel=0.01)
    assert loads.get(names["rear_caster_link"], 0.0) == pytest.approx(weight - wheels, rel=0.05)
    assert loads.get(names["front_caster_link"], 0.0) == 0.0


def slope(pitch: float = 0.0, roll: float = 0.0) -> World:
    """A floor through the origin tilted by ``pitch`` about y and ``roll`` about x (rad)."""
    normal = (np.array(pybullet.getMatrixFromQuaternion(pybullet.getQuaternionFromEuler([roll, pitch, 0.0])))
              .reshape(3, 3) @ [0.0, 0.0, 1.0])
    return World("slope", [Primitive(PLANE, tuple(normal), np.eye(4), "slope")])


@pytest.mark.parametrize("pitch_deg, roll_deg", [(-3.0, 0.0), (0.0, 2.0)])
def test_ground_truth_carries_the_tilt_of_a_slope(pitch_deg, roll_deg):
    """/ground_truth/odom is 3D: standing on a slope (wheels braked by their motors) the
    true orientation is the slope's and base_footprint lies on it."""
    with Simulation(slope(math.radians(pitch_deg), math.radians(roll_deg)), robot_urdf(), exact_config(),
                    spawn=(0.0, 0.0, 0.0)) as sim:
        sim.run(2.0)
        truth = sim.ground_truth()
    roll, pitch = roll_pitch_deg(truth.orientation)
    assert pitch == pytest.approx(pitch_deg, abs=0.1) and roll == pytest.approx(roll_deg, abs=0.1)
    # base_footprint's origin lies on the plane: z = x·tan(-pitch)... as n·p = 0.
    normal = slope(math.radians(pitch_deg), math.radians(roll_deg)).primitives[0].size
    assert float(np.dot(normal, truth.position)) == pytest.approx(0.0, abs=0.002)
    assert np.linalg.norm(truth.linear) < 0.01 and np.linalg.norm(truth.angular) < 0.01
    assert truth.pose[2] == pytest.approx(0.0, abs=0.01)


def test_ground_truth_twist_is_in_the_child_frame():
    """Spawned facing +y, driving forward at 0.5 m/s: the true twist is +x of base_footprint."""
    with Simulation(box_room(8, 8), robot_urdf(), exact_config(), spawn=(0.0, -2.0, math.pi / 2)) as sim:
        sim.run(0.3)
        for i in range(240 * 2):
            if i % 24 == 0:
                sim.set_command(0.5, 0.2)
            sim.step()
        truth = sim.ground_truth()
        planar = sim.true_twist()
    assert truth.linear == pytest.approx((0.5, 0.0, 0.0), abs=0.01)
    assert truth.angular == pytest.approx((0.0, 0.0, 0.2), abs=0.01)
    assert planar == pytest.approx((truth.linear[0], truth.angular[2]))


def test_ground_truth_message_is_3d():
    from ndt2d_mapping.nodes.conversions import ground_truth_msg
    from ndt2d_mapping.sim.simulation import GroundTruth

    q = pybullet.getQuaternionFromEuler([0.02, -0.03, 1.0])
    msg = ground_truth_msg(GroundTruth(12.5, (1.0, 2.0, 0.003), q, (0.5, 0.01, -0.02), (0.1, -0.2, 0.3)),
                           "world", "base_footprint")
    assert msg.header.stamp.to_sec() == 12.5
    assert (msg.header.frame_id, msg.child_frame_id) == ("world", "base_footprint")
    pose, twist = msg.pose.pose, msg.twist.twist
    assert (pose.position.x, pose.position.y, pose.position.z) == (1.0, 2.0, 0.003)
    roll, pitch = roll_pitch_deg((pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w))
    assert roll == pytest.approx(math.degrees(0.02)) and pitch == pytest.approx(math.degrees(-0.03))
    assert (twist.linear.x, twist.linear.y, twist.linear.z) == (0.5, 0.01, -0.02)
    assert (twist.angular.x, twist.angular.y, twist.angular.z) == (0.1, -0.2, 0.3)
    assert not any(msg.pose.covariance) and not any(msg.twist.covariance)
