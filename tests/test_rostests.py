"""Runs every rostest launch file in tests/ (each starts its own master), so that one
pytest summary covers unit and integration tests.  Needs the ROS environment
(`make test` sources .build/env.sh)."""
import glob
import os
import re
import shutil
import subprocess
import xml.etree.ElementTree as ET

import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
TESTS = sorted(glob.glob(os.path.join(HERE, "*.test")))
NEEDS_DISPLAY = {"window.test"}          # run under xvfb-run (a TkAgg map window); skipped without it


def failures_in(results_dir):
    """The failure and error messages of rostest's JUnit XML files."""
    messages = []
    for path in glob.glob(os.path.join(results_dir, "**", "*.xml"), recursive=True):
        try:
            root = ET.parse(path).getroot()
        except ET.ParseError:
            continue
        for case in root.iter("testcase"):
            for bad in list(case.findall("failure")) + list(case.findall("error")):
                messages.append("{}: {}".format(case.get("name"), (bad.get("message") or bad.text or "").strip()[:2000]))
    return messages


@pytest.mark.rostest
@pytest.mark.parametrize("launch_file", TESTS, ids=[os.path.basename(t) for t in TESTS])
def test_rostest(launch_file, tmp_path):
    if shutil.which("rostest") is None:
        pytest.fail("rostest is not on PATH: run the tests through `make test` (it sources .build/env.sh)")
    env = dict(os.environ)
    env["ROS_HOME"] = str(tmp_path / "ros_home")            # logs and JUnit results of this run only
    env["ROS_TEST_RESULTS_DIR"] = str(tmp_path / "results")
    command = ["rostest", launch_file]
    if os.path.basename(launch_file) in NEEDS_DISPLAY:
        if shutil.which("xvfb-run") is None:
            pytest.skip("{} needs xvfb-run (apt-get install xvfb) for its display".format(os.path.basename(launch_file)))
        env.pop("DISPLAY", None)
        command = ["xvfb-run", "-a", "-s", "-screen 0 1024x768x24"] + command
    process = subprocess.run(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env, timeout=1500)
    output = process.stdout.decode(errors="replace")
    failures = failures_in(str(tmp_path / "results"))
    assert process.returncode == 0 and not failures, "rostest {} failed (exit {}):\n{}\n--- output (tail) ---\n{}".format(
        os.path.basename(launch_file), process.returncode, "\n".join(failures), output[-6000:])
    assert "RESULT: SUCCESS" in output
    # A test node killed with the launch (a required node died) reports nothing, and
    # rostest calls that a success: every test case must have reported.
    counted = re.search(r"\* TESTS: (\d+)", output)
    assert counted and int(counted.group(1)) > 0, "rostest {} ran no test case:\n{}".format(
        os.path.basename(launch_file), output[-6000:])
