"""The launch files, read as XML (no roslaunch): every node clears its private
parameters (a stale one from an earlier run made later runs fail), the mapping takes
relative paths from the folder roslaunch was started in and saves to maps/ndt_map.yaml
there, and the scan topic is scan on both sides."""
import os
import xml.etree.ElementTree as ET

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
LAUNCH = sorted(os.path.join(ROOT, "launch", f) for f in os.listdir(os.path.join(ROOT, "launch")) if f.endswith(".launch"))


def args_of(root):
    return {a.get("name"): a.get("default") for a in root.iter("arg")}


@pytest.mark.parametrize("path", LAUNCH, ids=os.path.basename)
def test_every_node_clears_its_parameters(path):
    nodes = list(ET.parse(path).getroot().iter("node"))
    assert nodes or "demo" in path
    for node in nodes:
        assert node.get("clear_params") == "true", "{}: node {} keeps the parameters of an earlier run".format(
            os.path.basename(path), node.get("name"))


def test_mapping_launch_takes_paths_from_where_roslaunch_was_started():
    root = ET.parse(os.path.join(ROOT, "launch", "mapping.launch")).getroot()
    args = args_of(root)
    assert args["working_directory"] == "$(optenv PWD)"
    assert args["save_path"] == "maps/ndt_map.yaml" and not os.path.isabs(args["save_path"])
    node = next(root.iter("node"))
    params = {p.get("name"): p.get("value") for p in node.iter("param")}
    assert params["working_directory"] == "$(arg working_directory)"
    assert params["scan_topic"] == "$(arg scan_topic)" and args["scan_topic"] == "scan"


def test_the_simulator_publishes_scan():
    root = ET.parse(os.path.join(ROOT, "launch", "sim.launch")).getroot()
    assert args_of(root)["scan_topic"] == "scan"
    remaps = {r.get("from"): r.get("to") for r in next(root.iter("node")).iter("remap")}
    assert remaps == {"scan": "$(arg scan_topic)"}
