"""The data_handle node's parameters as a gmapping or slam_toolbox user gives them:
their names whose meaning is ours are read as ours (nodes/params.py FOREIGN_NAMES), a
disagreement with our name is an error naming both, and the new node knobs are checked.
No ROS master needed."""
import pytest

from ndt2d_mapping.errors import ConfigError
from ndt2d_mapping.nodes.params import foreign_names, settings_from_params


def test_gmapping_and_slam_toolbox_names_are_read_as_ours():
    config = settings_from_params({"maxUrange": 12.0, "map_update_interval": 4.0, "delta": 0.1,
                                   "do_loop_closing": False})
    assert config.frontend.max_range == 12.0 and config.node.map_rate == 0.25
    assert config.node.map_resolution == 0.1 and config.loop_closure.enabled is False
    config = settings_from_params({"max_laser_range": 8.0, "resolution": 0.025})
    assert config.frontend.max_range == 8.0 and config.node.map_resolution == 0.025
    values, notes = foreign_names({"maxUrange": 12.0, "frontend": {"max_range": 12.0}})
    assert values == {"frontend": {"max_range": 12.0}} and notes == ["~maxUrange read as ~frontend/max_range = 12.0"]


@pytest.mark.parametrize("values, names", [
    ({"maxUrange": 12.0, "frontend": {"max_range": 10.0}}, ("~maxUrange", "~frontend/max_range")),
    ({"resolution": 0.1, "map_resolution": 0.05}, ("~resolution", "~map_resolution")),
    ({"map_update_interval": 0}, ("~map_update_interval",)),
    ({"map_update_interval": "often"}, ("~map_update_interval",)),
    ({"throttle_scans": 0}, ("~throttle_scans",)),
    ({"scan_topic": ""}, ("~scan_topic",)),
])
def test_bad_or_disagreeing_values_name_the_parameters(values, names):
    with pytest.raises(ConfigError) as error:
        settings_from_params(values)
    for name in names:
        assert name in str(error.value)


def test_scan_topic_and_throttle_scans():
    config = settings_from_params({"scan_topic": "/laser", "throttle_scans": 3})
    assert config.node.scan_topic == "/laser" and config.node.throttle_scans == 3
    assert settings_from_params({}).node.scan_topic == "scan"
