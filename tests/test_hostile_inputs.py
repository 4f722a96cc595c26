"""Fault injection, one test per class of issue 10 (hostile input never crashes a
process, never destroys a map): the commands run in subprocesses, so an abort
(SIGABRT from tf2) or a segfault shows as a return code and not as a dead test run;
memory is measured with resource.getrusage in the child, under an address-space limit
so that a regression fails the test rather than the machine.  No ROS master needed."""
from __future__ import annotations

import hashlib
import json
import math
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import rosbag
import rospy
from geometry_msgs.msg import TransformStamped
from sensor_msgs.msg import LaserScan
from tf2_msgs.msg import TFMessage

from ndt2d_mapping.errors import WriteRefused
from ndt2d_mapping.mapfile import load_map, save_map, session_path
from ndt2d_mapping.presets import load_preset
from ndt2d_mapping.nodes.conversions import yaw_to_quaternion
from ndt2d_mapping.session import Session

from test_build_map import room_log
from test_carmen import flaser_line, write_log

GIGABYTE = 1 << 30
# A child that runs a command's main() under an address-space limit and reports its
# exit code and peak memory (ru_maxrss, KiB) on the last line of stdout.
RUNNER = textwrap.dedent("""
    import json, resource, sys
    resource.setrlimit(resource.RLIMIT_AS, ({limit}, {limit}))
    import matplotlib
    matplotlib.use("Agg")
    from ndt2d_mapping.commands import {command} as command
    try:
        code = command.main({argv!r})
    except SystemExit as exit:
        code = exit.code
    except MemoryError:
        code = "MemoryError"
    sys.stdout.flush()
    print("\\nRESULT " + json.dumps({{"code": code, "max_rss_kib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}}))
""")


def run_command(command, argv, limit=3 * GIGABYTE, timeout=240):
    """(return code of the process, main()'s exit code or None, peak RSS bytes, stdout, stderr)."""
    code = RUNNER.format(limit=limit, command=command, argv=[str(a) for a in argv])
    process = subprocess.run([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             timeout=timeout)
    out, err = process.stdout.decode(errors="replace"), process.stderr.decode(errors="replace")
    result = {"code": None, "max_rss_kib": 0}
    if "RESULT " in out:
        result = json.loads(out.rsplit("RESULT ", 1)[1])
        out = out.rsplit("RESULT ", 1)[0]
    return process.returncode, result["code"], result["max_rss_kib"] * 1024, out, err


def digest(path) -> str:
    return hashlib.sha256(open(str(path), "rb").read()).hexdigest()


def good_map(tmp_path, name="good.yaml"):
    """A map built from the room log: the 'existing good map' that must survive."""
    target = tmp_path / name
    returncode, code, _, out, err = run_command("build_map", [room_log(tmp_path / "room.log"), "-o", target,
                                                              "--no-png"])
    assert returncode == 0 and code == 0, err
    assert len(load_map(str(target)).grid) > 30
    return target


# ------------------------------------------------------------------ bags with hostile scans
def scan_msg(t, frame="laser", beams=181, time_increment=1e-4, ranges=None):
    msg = LaserScan()
    msg.header.stamp = rospy.Time.from_sec(t)
    msg.header.frame_id = frame
    msg.angle_min, msg.angle_increment = -math.pi / 2, math.pi / (beams - 1)
    msg.angle_max = math.pi / 2
    msg.time_increment = time_increment
    msg.range_min, msg.range_max = 0.1, 30.0
    msg.ranges = list(ranges) if ranges is not None else [2.0 + 0.5 * math.sin(i / 10.0) for i in range(beams)]
    return msg


def static_tf(t, parent="odom", child="laser"):
    tf = TransformStamped()
    tf.header.stamp = rospy.Time.from_sec(t)
    tf.header.frame_id, tf.child_frame_id = parent, child
    tf.transform.rotation = yaw_to_quaternion(0.0)
    return TFMessage([tf])


def hostile_bag(path, hostile, good=20, t0=1000.0):
    """A bag with ``good`` scans of a laser fixed in odom (/tf), then the messages of
    ``hostile(t)`` → [(topic, msg)]."""
    with rosbag.Bag(str(path), "w") as bag:
        for k in range(good):
            t = t0 + 0.1 * k
            bag.write("/tf", static_tf(t), rospy.Time.from_sec(t))
            bag.write("/scan", scan_msg(t + 0.01), rospy.Time.from_sec(t + 0.01))
        t = t0 + 0.1 * good
        for topic, msg in hostile(t):
            bag.write(topic, msg, rospy.Time.from_sec(t))
        bag.write("/tf", static_tf(t + 1.0), rospy.Time.from_sec(t + 1.0))
    return str(path)


def test_a_scan_tf2_cannot_take_does_not_abort_build_map(tmp_path):
    """Issue 10.1: time_increment 1e9 put a time beyond 2^32 s into tf2 (SIGABRT, rc 134)."""
    bag = hostile_bag(tmp_path / "t.bag", lambda t: [("/scan", scan_msg(t, time_increment=1e9)),
                                                   ("/scan", scan_msg(t, time_increment=-1e9)),
                                                   ("/scan", scan_msg(t, time_increment=float("nan")))])
    returncode, code, _, out, err = run_command("build_map", [bag, "-o", tmp_path / "m.yaml", "--no-png", "--json"])
    assert returncode == 0 and code == 0, "rc {} / {}: {}".format(returncode, code, err[-2000:])
    summary = json.loads(out)
    assert summary["map"]["scans_used"] == 20
    # Refused by the front end's checks (before any time reaches tf2), counted once.
    assert summary["map"]["scans_skipped"] == {"bad_time": 2, "bad_header": 1}    # NaN: not a number
    assert summary["map"]["scans_received"] == 23
    assert len(load_map(str(tmp_path / "m.yaml")).grid) > 0


def test_a_nan_pose_in_a_log_is_skipped_and_counted(tmp_path):
    """Issue 10.2: a NaN pose in a CARMEN log gave a traceback / an unloadable map."""
    angles = np.radians(np.arange(-90, 91))
    lines = [flaser_line(2.0 + 0.1 * np.cos(angles), (0.1 * i, 0.0, 0.0), (0.1 * i, 0.0, 0.0), 100.0 + i)
             for i in range(10)]
    lines.insert(5, flaser_line(2.0 + 0.1 * np.cos(angles), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 50.0)
                 .replace(" 0.000000 0.000000 0.000000 0.000000 0.000000 0.000000 ", " nan 0.0 inf 0.0 0.0 0.0 ", 1))
    log = write_log(tmp_path / "nan.log", lines)
    returncode, code, _, out, err = run_command("build_map", [log, "-o", tmp_path / "m.yaml", "--no-png", "--json"])
    assert returncode == 0 and code == 0, err[-2000:]
    summary = json.loads(out)
    assert summary["invalid_records"] == {"bad_pose": 1} and summary["map"]["scans_used"] == 10
    loaded = load_map(str(tmp_path / "m.yaml"))
    assert np.isfinite(loaded.trajectory).all() and len(loaded.trajectory)


def test_far_returns_keep_the_raster_and_memory_bounded(tmp_path):
    """Issue 10.3: a few returns 2 km away made a 788 MB PGM and 3.2 GB of memory."""
    angles = np.radians(np.arange(-90, 91))
    lines = []
    for i in range(20):
        ranges = 2.0 + 0.1 * np.cos(angles)
        # inside max_extent (2000 m), each a reading of its own (one value repeated would
        # be a laser's no-return reading: carmen.saturation_range)
        ranges[[10, 90, 170]] = 1990.0 - 0.003 * i - np.array([0.0, 0.001, 0.002])
        lines.append(flaser_line(ranges, (0.05 * i, 0.0, 0.0), (0.05 * i, 0.0, 0.0), 100.0 + i))
    lines.insert(0, "PARAM robot_front_laser_max 5000 h 0")
    log = write_log(tmp_path / "far.log", lines)
    # known_poses: every scan's far returns reach the map (SLAM keeps keyframes only, too few for a cell there).
    returncode, code, rss, out, err = run_command("build_map", [log, "-o", tmp_path / "far.yaml", "--json",
                                                                "--preset", "known_poses"], limit=3 * GIGABYTE)
    assert returncode == 0 and code == 0, err[-2000:]
    assert rss <= GIGABYTE, "peak RSS {:.0f} MB".format(rss / 1e6)
    pgm = tmp_path / "far_occupancy.pgm"
    assert 0 < os.path.getsize(str(pgm)) <= 50_000_000
    summary = json.loads(out)
    assert any("cropped" in note for note in summary["notes"])
    # The export still shows where the robot was: the room's walls are in it.
    assert len(load_map(str(tmp_path / "far.yaml")).grid) > 10


# ------------------------------------------------------------------ hostile map files
ALIAS_BOMB = "format: ndt2d_map\nversion: 1\n" + "a0: &a0 [x, x, x, x, x, x, x, x, x]\n" + "".join(
    "a{}: &a{} [{}]\n".format(i, i, ", ".join(["*a{}".format(i - 1)] * 9)) for i in range(1, 10)) + \
    "config: {cell_size: *a9}\n"


@pytest.mark.parametrize("text, words", [
    (ALIAS_BOMB, "not allowed"),
    ("[" * 50000 + "]" * 50000, "nested deeper"),
    ("format: ndt2d_map\nversion: 1\nconfig: !!python/object/apply:os.system ['true']\n", "tag"),
    ("format: ndt2d_map\nversion: 1\nconfig: [1, 2]\ncells: []\n", "must be a mapping"),
    ("format: ndt2d_map\nversion: 1\nstatistics: [1]\ncells: []\n", "must be a mapping"),
], ids=["alias-bomb", "nested-brackets", "python-tag", "config-list", "statistics-list"])
def test_hostile_map_files_fail_fast_and_clearly(tmp_path, text, words):
    """Issue 10.4: an alias bomb took 19 GB and a minute; 50,000 brackets segfaulted."""
    path = tmp_path / "hostile.yaml"
    path.write_text(text)
    returncode, code, rss, out, err = run_command("evaluate_map", [path, "--world", "obstacles"], timeout=60)
    assert returncode == 0 and code == 2, "rc {} / {}: {}".format(returncode, code, err[-2000:])
    assert str(path) in err and words in err and len(err) < 2000
    assert rss <= GIGABYTE


def test_an_oversized_map_file_is_refused_before_parsing(tmp_path):
    """70 MB of rows: refused by its size at once (PyYAML needs GBs for it)."""
    path = tmp_path / "huge.yaml"
    with open(str(path), "w") as stream:
        stream.write("format: ndt2d_map\nversion: 1\ncells:\n")
        stream.write("- [0, 0, 1, 0.1, 0.1, 0.0, 0.0, 0.0]\n" * ((70 << 20) // 38))
    returncode, code, rss, out, err = run_command("evaluate_map", [path, "--world", "obstacles"], timeout=120)
    assert returncode == 0 and code == 2 and "larger than the limit" in err, err[-2000:]
    assert rss <= GIGABYTE


# ------------------------------------------------------------------ nothing mapped: exit 2, target untouched
@pytest.mark.parametrize("make_input", ["empty", "random-bytes", "wrong-fixed-frame", "only-garbage-lines"])
def test_unusable_input_exits_2_and_leaves_the_map(tmp_path, make_input):
    """Issue 10.5: an empty file, random bytes or a wrong --fixed-frame wrote a 0-cell
    map over an existing -o and exited 0."""
    target = good_map(tmp_path)
    before = digest(target)
    extra = []
    if make_input == "empty":
        source = tmp_path / "empty.log"
        source.write_bytes(b"")
    elif make_input == "random-bytes":
        source = tmp_path / "random.log"
        source.write_bytes(np.random.default_rng(1).integers(0, 256, 80_000, dtype=np.uint8).tobytes())
    elif make_input == "only-garbage-lines":
        source = tmp_path / "words.log"
        source.write_text("".join("WORD{} 1 2 3\n".format(i) for i in range(500)))
    else:
        source = hostile_bag(tmp_path / "b.bag", lambda t: [])
        extra = ["--fixed-frame", "map"]
    returncode, code, _, out, err = run_command("build_map", [source, "-o", target, "--no-png"] + extra)
    assert returncode == 0 and code == 2, "rc {} / {}: {}".format(returncode, code, err[-2000:])
    assert "nothing to map" in err and str(source) in err
    assert digest(target) == before
    assert len(out) + len(err) < 3000, "{} characters of output".format(len(out) + len(err))
    if make_input == "wrong-fixed-frame":
        assert "'map'" in err and "odom" in err     # names the frame asked for and those there are


def test_an_empty_map_never_replaces_one_with_cells(tmp_path):
    target = good_map(tmp_path)
    before = digest(target)
    empty = Session(load_preset("known_poses"))
    with pytest.raises(WriteRefused, match="empty"):
        empty.save(str(target), png=False)
    assert digest(target) == before
    empty.save(str(target), png=False, force=True)
    assert len(load_map(str(target)).grid) == 0


def test_a_save_that_does_not_load_back_replaces_nothing(tmp_path, monkeypatch):
    """Issue 10.2: ~save_map answered False but had already replaced the good map with
    one that did not load; every save is now loaded back before the rename."""
    target = good_map(tmp_path)
    before = digest(target)
    import ndt2d_mapping.mapfile as mapfile

    real = mapfile._number
    monkeypatch.setattr(mapfile, "_number", lambda v: "nan" if isinstance(v, float) else real(v))
    loaded = load_map(str(target))
    with pytest.raises(WriteRefused, match="does not read back"):
        save_map(str(target), loaded.grid, loaded.config, trajectory=loaded.trajectory)
    assert digest(target) == before
    assert [n for n in os.listdir(str(tmp_path)) if n.endswith(".tmp")] == []


def test_a_file_that_is_not_a_map_is_not_overwritten(tmp_path):
    notes = tmp_path / "notes.yaml"
    notes.write_text("shopping: [milk, eggs]\n")
    returncode, code, _, _, err = run_command("build_map", [room_log(tmp_path / "room.log"), "-o", notes, "--no-png"])
    assert code == 2 and "not an ndt2d_map map" in err
    assert notes.read_text() == "shopping: [milk, eggs]\n"


def test_a_symlink_target_is_not_written_through(tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("precious\n")
    link = tmp_path / "map.yaml"
    os.symlink(str(victim), str(link))
    session = Session(load_preset("known_poses"))
    session.grid.add_points(np.array([[0.1, 0.1]] * 10))
    with pytest.raises(WriteRefused, match="symbolic link"):
        session.save(str(link), png=False, occupancy=False)
    assert victim.read_text() == "precious\n" and os.path.islink(str(link))


# ------------------------------------------------------------------ corrupt bag message, interrupted saves
def test_a_corrupt_message_in_a_bag_is_a_clear_error(tmp_path):
    """Issue 10.6: a corrupt message gave a genpy.DeserializationError traceback."""
    path = hostile_bag(tmp_path / "c.bag", lambda t: [("/scan", scan_msg(t))] * 5, good=20)
    data = bytearray(open(path, "rb").read())
    # Corrupt the ranges' length field (a uint32 just before the ranges) of the 21st scan.
    marker = LaserScanBytes.of(scan_msg(0.0))
    at = -1
    for _ in range(21):
        at = data.find(marker, at + 1)
    assert at > 0
    data[at:at + 4] = b"\xff\xff\xff\x7f"
    corrupt = tmp_path / "corrupt.bag"
    corrupt.write_bytes(bytes(data))
    returncode, code, _, out, err = run_command("build_map", [corrupt, "-o", tmp_path / "m.yaml", "--no-png"])
    assert returncode == 0 and code == 2 and "Traceback" not in err, err[-2000:]
    assert "corrupt" in err and str(corrupt) in err
    returncode, code, _, out, err = run_command("build_map", [corrupt, "-o", tmp_path / "m.yaml", "--no-png",
                                                              "--keep-partial", "--json"])
    assert code == 0, err[-2000:]
    summary = json.loads(out)
    assert summary["map"]["scans_used"] == 20 and "corrupt" in summary["stopped_by"]


class LaserScanBytes:
    @staticmethod
    def of(msg) -> bytes:
        """The serialised ranges' length and first range, to find the message in a bag."""
        import struct

        return struct.pack("<I", len(msg.ranges)) + struct.pack("<f", msg.ranges[0])


def test_temporaries_of_a_killed_save_are_removed(tmp_path):
    """Issue 10.6: the temporary file of an interrupted PNG save was left behind."""
    session = Session(load_preset("known_poses"))
    session.grid.add_points(np.random.default_rng(0).uniform(0, 2, (400, 2)))
    session.grid.update()
    target = tmp_path / "m.yaml"
    # What a save killed half way leaves: one temporary per file, from a process gone.
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    stale = [tmp_path / ".m.png.{}.x1y2z3.tmp".format(gone.pid), tmp_path / ".m.yaml.{}.abcdef.tmp".format(gone.pid)]
    alive = tmp_path / ".m.png.{}.qwerty.tmp".format(os.getppid())    # a save still running elsewhere
    for path in stale + [alive]:
        path.write_bytes(b"\x89PNG half")
    session.save(str(target))
    assert not any(p.exists() for p in stale) and alive.exists()
    assert sorted(n for n in os.listdir(str(tmp_path)) if n.endswith(".tmp")) == [alive.name]


def test_a_killed_png_save_leaves_no_half_png_and_no_temporary_after_the_next_save(tmp_path):
    """A save killed (SIGKILL) while writing its PNG, then a normal save."""
    code = textwrap.dedent("""
        import os, signal, sys
        import matplotlib; matplotlib.use("Agg")
        import numpy as np
        from ndt2d_mapping import safe_write
        from ndt2d_mapping.presets import load_preset
        from ndt2d_mapping.session import Session
        session = Session(load_preset("known_poses"))
        session.grid.add_points(np.random.default_rng(0).uniform(0, 2, (400, 2)))
        session.grid.update()
        real = safe_write.check_png
        def killed(path):          # the PNG is written, not yet renamed: die here
            os.kill(os.getpid(), signal.SIGKILL)
        safe_write.check_png = killed
        session.save(sys.argv[1])
    """)
    target = tmp_path / "m.yaml"
    process = subprocess.run([sys.executable, "-c", code, str(target)], timeout=120)
    assert process.returncode == -9
    assert any(n.endswith(".tmp") for n in os.listdir(str(tmp_path)))   # what the kill left
    assert not (tmp_path / "m.png").exists()
    session = Session(load_preset("known_poses"))
    session.grid.add_points(np.random.default_rng(0).uniform(0, 2, (400, 2)))
    session.grid.update()
    session.save(str(target))
    assert [n for n in os.listdir(str(tmp_path)) if n.endswith(".tmp")] == []
    assert (tmp_path / "m.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# ------------------------------------------------------------------ where saving cannot
def test_save_path_problems_and_fallback(tmp_path, monkeypatch):
    """Issue 10.7: an unwritable save_path is found at start, and a fallback named."""
    from ndt2d_mapping.nodes import data_handle_node as node

    monkeypatch.setenv("ROS_HOME", str(tmp_path / "ros_home"))
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    bad = str(blocker / "maps" / "m.yaml")
    assert "cannot create the folder" in node.save_path_problem(bad)
    # named for this session, so that two sessions' fallbacks never replace each other
    assert node.fallback_save_path(bad) == session_path(str(tmp_path / "ros_home" / "ndt2d_mapping" / "m.yaml"))
    assert node.save_path_problem(str(tmp_path / "ok" / "m.yaml")) is None
    assert "not an ndt2d_map map" in node.save_path_problem(str(blocker))


def test_a_full_disk_leaves_the_old_map(tmp_path):
    """A save on a full file system fails with ENOSPC and leaves the old file whole
    (a 64 KiB tmpfs; skipped where mounting one is not allowed)."""
    mount = tmp_path / "small"
    mount.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(mount)],
                      stderr=subprocess.DEVNULL).returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    try:
        session = Session(load_preset("known_poses"))
        session.grid.add_points(np.array([[0.1, 0.1]] * 10))
        session.grid.update()
        target = mount / "m.yaml"
        session.save(str(target), png=False, occupancy=False)
        before = digest(target)
        session.grid.add_points(np.random.default_rng(0).uniform(-200, 200, (20000, 2)))
        session.grid.update()
        with pytest.raises(OSError):
            session.save(str(target), png=False, occupancy=False)
        assert digest(target) == before
        assert [n for n in os.listdir(str(mount)) if n.endswith(".tmp")] == []
        from ndt2d_mapping.safe_write import target_problem

        filler = mount / "filler"
        with open(str(filler), "wb") as stream:
            try:
                stream.write(b"\0" * (1 << 20))
            except OSError:
                pass
        assert "No space left" in (target_problem(str(mount / "other.yaml")) or "")
    finally:
        subprocess.run(["umount", str(mount)])


# ------------------------------------------------------------------ network defaults
def test_env_sh_defaults_to_loopback():
    """Issue 10.8: .build/env.sh sets ROS_IP=127.0.0.1 unless ROS_IP or ROS_HOSTNAME is set."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env_sh = os.path.join(root, ".build", "env.sh")
    if not os.path.isfile(env_sh):
        pytest.skip("no .build/env.sh (make setup writes it)")

    def ros_ip(**env):
        clean = {k: v for k, v in os.environ.items() if k not in ("ROS_IP", "ROS_HOSTNAME")}
        clean.update(env)
        return subprocess.run(["bash", "-c", ". '{}' >/dev/null 2>&1; printf %s \"$ROS_IP\"".format(env_sh)],
                              env=clean, stdout=subprocess.PIPE).stdout.decode()

    assert ros_ip() == "127.0.0.1"
    assert ros_ip(ROS_IP="10.0.0.7") == "10.0.0.7"
    assert ros_ip(ROS_HOSTNAME="robot.local") == ""


@pytest.mark.parametrize("launch", ["sim.launch", "mapping.launch", "demo.launch"])
def test_launch_files_put_every_node_on_loopback(launch, monkeypatch):
    """The launch files' nodes get ROS_IP=127.0.0.1 when the user set none."""
    import roslaunch.config

    monkeypatch.delenv("ROS_IP", raising=False)
    monkeypatch.delenv("ROS_HOSTNAME", raising=False)
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    config = roslaunch.config.load_config_default([os.path.join(root, "launch", launch)], None, verbose=False)
    assert config.nodes
    for node in config.nodes:
        assert ("ROS_IP", "127.0.0.1") in node.env_args, "{}: {}".format(node.name, node.env_args)
    monkeypatch.setenv("ROS_IP", "10.0.0.7")
    config = roslaunch.config.load_config_default([os.path.join(root, "launch", launch)], None, verbose=False)
    assert all(("ROS_IP", "10.0.0.7") in node.env_args for node in config.nodes)


def test_far_returns_keep_slam_memory_bounded(tmp_path):
    """The SLAM default on returns 1,990 m away: the matcher's dense NDT targets and loop
    rasters stay bounded (the local map is cut at local_map_radius)."""
    angles = np.radians(np.arange(-90, 91))
    lines = []
    for i in range(60):
        ranges = 2.0 + 0.1 * np.cos(angles)
        ranges[[10, 90, 170]] = 1990.0
        lines.append(flaser_line(ranges, (0.05 * i, 0.0, 0.0), (0.05 * i, 0.0, 0.0), 100.0 + i))
    lines.insert(0, "PARAM robot_front_laser_max 5000 h 0")
    log = write_log(tmp_path / "far.log", lines)
    returncode, code, rss, out, err = run_command("build_map", [log, "-o", tmp_path / "far.yaml", "--json"],
                                                  limit=3 * GIGABYTE)
    assert returncode == 0 and code == 0, err[-2000:]
    assert rss <= GIGABYTE, "peak RSS {:.0f} MB".format(rss / 1e6)
    assert json.loads(out)["map"]["scans_used"] == 60
