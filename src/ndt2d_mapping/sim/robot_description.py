"""The robot description: xacro → URDF, and the drive geometry read back from it.

The simulator takes wheel radius, wheel separation and the laser mounting from the URDF
that ``robot_state_publisher`` also publishes, so the xacro file is the one source of
truth for the robot's dimensions.
"""
from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from typing import Dict, Optional, Tuple

import numpy as np

from ..resources import package_root
from ..errors import ConfigError

PACKAGE_ROOT = package_root()
DEFAULT_XACRO = os.path.join(PACKAGE_ROOT, "urdf", "myrobot.xacro")


def process_xacro(path: str = DEFAULT_XACRO) -> str:
    """Expand a xacro file into URDF XML text (either the ROS 1 or the PyPI xacro)."""
    try:
        import xacro  # noqa: WPS433 - optional until a description must be built
    except ImportError as exc:  # pragma: no cover - set-up problem
        raise ConfigError("xacro is not installed: run `make setup`") from exc
    if not os.path.isfile(path):
        raise ConfigError("robot description {!r} does not exist".format(path))
    doc = xacro.process_file(path)
    return doc.toprettyxml(indent="  ")


def _origin(element: Optional[ET.Element]) -> np.ndarray:
    """4×4 homogeneous transform of a URDF ``<origin xyz rpy>`` (identity if absent)."""
    if element is None:
        return np.eye(4)
    xyz = [float(v) for v in element.get("xyz", "0 0 0").split()]
    rpy = [float(v) for v in element.get("rpy", "0 0 0").split()]
    return transform_from_xyz_rpy(xyz, rpy)


def transform_from_xyz_rpy(xyz, rpy) -> np.ndarray:
    """4×4 transform from a translation and fixed-axis roll, pitch, yaw (URDF/SDF order)."""
    roll, pitch, yaw = rpy
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    rotation = np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])
    transform = np.eye(4)
    transform[:3, :3] = rotation
    transform[:3, 3] = xyz
    return transform


@dataclass(frozen=True)
class DriveGeometry:
    """What the simulator needs to know of the robot, read from its URDF.

    Lengths in metres; ``laser_offset`` is the laser frame in ``base_footprint``
    (x, y, z), assumed level and facing forward.
    """

    wheel_radius: float
    wheel_separation: float
    left_wheel_joint: str
    right_wheel_joint: str
    base_frame: str
    laser_frame: str
    laser_offset: Tuple[float, float, float]
    wheel_effort_limit: float
    base_height: float  # base_footprint → root link's child z (ground clearance of the axle)


def _link_transforms(robot: ET.Element) -> Tuple[str, Dict[str, np.ndarray], Dict[str, ET.Element]]:
    """Root link name, each link's pose in the root frame (joints at zero), joints by child."""
    joints_by_child = {}
    children = set()
    for joint in robot.findall("joint"):
        child = joint.find("child").get("link")
        joints_by_child[child] = joint
        children.add(child)
    links = [link.get("name") for link in robot.findall("link")]
    roots = [name for name in links if name not in children]
    if len(roots) != 1:
        raise ConfigError("the robot description must have exactly one root link, found {}".format(roots))
    poses: Dict[str, np.ndarray] = {roots[0]: np.eye(4)}

    def pose_of(name: str) -> np.ndarray:
        if name not in poses:
            joint = joints_by_child[name]
            parent = joint.find("parent").get("link")
            poses[name] = pose_of(parent) @ _origin(joint.find("origin"))
        return poses[name]

    for name in links:
        pose_of(name)
    return roots[0], poses, joints_by_child


def read_drive_geometry(urdf_xml: str, left_wheel_joint: str = "left_wheel_joint",
                        right_wheel_joint: str = "right_wheel_joint",
                        laser_frame: str = "laser") -> DriveGeometry:
    """Wheel radius (the wheel link's collision cylinder or sphere), separation (the distance
    between the wheel joints) and the laser pose, from URDF XML text."""
    try:
        robot = ET.fromstring(urdf_xml)
    except ET.ParseError as exc:
        raise ConfigError("robot_description is not valid XML: {}".format(exc)) from exc
    root, poses, joints_by_child = _link_transforms(robot)
    links = {link.get("name"): link for link in robot.findall("link")}
    joints = {joint.get("name"): joint for joint in robot.findall("joint")}
    wheel_info = []
    for name in (left_wheel_joint, right_wheel_joint):
        joint = joints.get(name)
        if joint is None:
            raise ConfigError("robot_description has no joint {!r} (wheel joints: set "
                              "left_wheel_joint / right_wheel_joint)".format(name))
        if joint.get("type") not in ("continuous", "revolute"):
            raise ConfigError("wheel joint {!r} must be continuous, not {!r}".format(name, joint.get("type")))
        child = joint.find("child").get("link")
        cylinder = links[child].find("collision/geometry/cylinder")
        if cylinder is None:
            cylinder = links[child].find("collision/geometry/sphere")
        if cylinder is None:
            raise ConfigError("wheel link {!r} needs a cylinder or sphere collision geometry".format(child))
        limit = joint.find("limit")
        effort = float(limit.get("effort")) if limit is not None and limit.get("effort") else 5.0
        wheel_info.append((float(cylinder.get("radius")), poses[child][:3, 3], effort))
    (radius_l, pos_l, effort_l), (radius_r, pos_r, effort_r) = wheel_info
    if abs(radius_l - radius_r) > 1e-9:
        raise ConfigError("left and right wheel radii differ: {} and {}".format(radius_l, radius_r))
    if laser_frame not in poses:
        raise ConfigError("robot_description has no link {!r} (laser_frame)".format(laser_frame))
    laser = poses[laser_frame][:3, 3]
    base_height = float(pos_l[2])
    return DriveGeometry(
        wheel_radius=radius_l,
        wheel_separation=float(np.linalg.norm(pos_l[:2] - pos_r[:2])),
        left_wheel_joint=left_wheel_joint,
        right_wheel_joint=right_wheel_joint,
        base_frame=root,
        laser_frame=laser_frame,
        laser_offset=(float(laser[0]), float(laser[1]), float(laser[2])),
        wheel_effort_limit=min(effort_l, effort_r),
        base_height=base_height,
    )


def with_root_inertia(urdf_xml: str, mass: float = 1e-3, inertia: float = 1e-6) -> str:
    """The URDF with a negligible ``<inertial>`` on a massless root link.

    ``base_footprint`` has no inertia by convention; Gazebo lumps it away, but PyBullet
    would give it 1 kg and a unit inertia tensor.
    """
    robot = ET.fromstring(urdf_xml)
    root, _, _ = _link_transforms(robot)
    link = next(l for l in robot.findall("link") if l.get("name") == root)
    if link.find("inertial") is None:
        inertial = ET.SubElement(link, "inertial")
        ET.SubElement(inertial, "mass", value=repr(mass))
        ET.SubElement(inertial, "inertia", ixx=repr(inertia), iyy=repr(inertia), izz=repr(inertia),
                      ixy="0", ixz="0", iyz="0")
    return ET.tostring(robot, encoding="unicode")
