"""The robot description (one source of truth) and the simulator's parameter checks."""
import math
import re

import pytest

from ndt2d_mapping.errors import ConfigError
from ndt2d_mapping.sim.config import simulator_config_from_dict
from ndt2d_mapping.sim.robot_description import DEFAULT_XACRO, process_xacro, read_drive_geometry


def xacro_property(name):
    text = open(DEFAULT_XACRO).read()
    return float(re.search(r'<xacro:property name="{}" value="([^"]+)"'.format(name), text).group(1))


def test_drive_geometry_comes_from_the_xacro_properties():
    geometry = read_drive_geometry(process_xacro())
    assert geometry.wheel_radius == pytest.approx(xacro_property("wheel_radius"))
    assert geometry.wheel_separation == pytest.approx(xacro_property("wheel_separation"))
    assert geometry.laser_offset == pytest.approx((0.0, 0.0, xacro_property("laser_height")))
    assert geometry.base_frame == "base_footprint"


def test_urdf_has_the_frames_and_masses():
    urdf = process_xacro()
    for frame in ("base_footprint", "base_link", "left_wheel_link", "right_wheel_link", "front_caster_link",
                  "rear_caster_link", "laser"):
        assert 'link name="{}"'.format(frame) in urdf
    masses = [float(m) for m in re.findall(r'<mass value="([^"]+)"', urdf)]
    assert sum(masses) == pytest.approx(4.0 + 2 * 0.3 + 2 * 0.1 + 0.2)
    assert urdf.count('type="continuous"') == 2


@pytest.mark.parametrize("values, name", [
    ({"physics_rate": 0}, "physics_rate"),
    ({"real_time_factor": -1}, "real_time_factor"),
    ({"laser": {"beams": 2}}, "laser/beams"),
    ({"laser": {"range_min": 5.0, "range_max": 4.0}}, "laser/range_max"),
    ({"laser": {"rolling_scan": "sometimes"}}, "laser/rolling_scan"),
    ({"drive": {"max_linear_speed": float("nan")}}, "drive/max_linear_speed"),
    ({"drive": {"top_speed": 3}}, "drive/top_speed"),
    ({"odom_rate": 500.0}, "odom_rate"),
    ({"spawn": [1, 2]}, "spawn"),
    ({"gui_view": {"camera": "orbit"}}, "gui_view/camera"),
    ({"gui_view": {"follow_pitch": 0.5}}, "gui_view/follow_pitch"),
    ({"gui_view": {"laser_lines": -1}}, "gui_view/laser_lines"),
])
def test_invalid_parameters_name_the_parameter(values, name):
    with pytest.raises(ConfigError, match=re.escape(name)):
        simulator_config_from_dict(values)


def test_valid_parameters_are_typed():
    config = simulator_config_from_dict({"physics_rate": 480, "laser": {"beams": 360, "rolling_scan": "false"},
                                         "spawn": [1, 2, 0.5]})
    assert config.physics_rate == 480.0 and isinstance(config.physics_rate, float)
    assert config.laser.beams == 360 and config.laser.rolling_scan is False
    assert config.spawn == (1.0, 2.0, 0.5)
    assert config.laser.angle_min == pytest.approx(-math.pi)
