"""Map files of SLAM maps (format version 2): keyframes and the pose graph round-trip,
a session continues them, version-1 files still load, hostile keyframe data is refused."""
import math
import re

import numpy as np
import pytest
import yaml

from helpers import furnished_room
from ndt2d_mapping import se2
from ndt2d_mapping.errors import MapFileError
from ndt2d_mapping.mapfile import load_map
from ndt2d_mapping.laser_poses import FixedSource
from ndt2d_mapping.presets import load_preset
from ndt2d_mapping.scan import ScanData
from ndt2d_mapping.session import Session


def scans_of(world, poses, seed=0):
    """LaserScans (720 beams over 360°, one instant) taken at ``poses``."""
    rng = np.random.default_rng(seed)
    angles = -math.pi + np.arange(720) * (2 * math.pi / 720)
    from helpers import cast_segments
    for k, pose in enumerate(poses):
        ranges = cast_segments(world, pose, angles) + rng.normal(0, 0.01, 720)
        yield ScanData(stamp=10.0 + 0.1 * k, ranges=ranges, angle_min=-math.pi, angle_max=angles[-1],
                       angle_increment=2 * math.pi / 720, range_min=0.1, range_max=30.0, frame_id="laser")


def slam_session(poses, odometry):
    session = Session(load_preset("default"), "map")
    for scan, odom in zip(scans_of(furnished_room(), poses), odometry):
        assert session.process(scan, FixedSource(odom)).reason is None
    return session


@pytest.fixture(scope="module")
def route():
    t = np.linspace(0, 1.5 * math.pi, 120)
    truth = np.column_stack([2.0 * np.cos(t), 1.3 * np.sin(t), t + math.pi / 2])
    odometry = [se2.compose(truth[0], se2.compose(se2.between(truth[0], p), (0.0, 0.0, 0.01 * k)))
                for k, p in enumerate(truth)]
    return truth, np.array(odometry)


def test_keyframes_and_pose_graph_round_trip(tmp_path, route):
    truth, odometry = route
    session = slam_session(truth, odometry)
    path = str(tmp_path / "slam.yaml")
    session.save(path, png=False, occupancy=False)
    text = open(path).read()
    assert re.search(r"^version: 2$", text, re.M) and "keyframe_points:" in text and "edges:" in text
    loaded = load_map(path)
    state, saved = loaded.slam_state, session.backend.state()
    assert loaded.version == 2 and state is not None
    np.testing.assert_allclose(state["poses"], saved["poses"], atol=1e-12)
    np.testing.assert_array_equal(state["point_counts"], saved["point_counts"])
    np.testing.assert_array_equal(state["points"], saved["points"])              # float32, exactly
    np.testing.assert_allclose(state["edges"], saved["edges"], rtol=1e-12, atol=1e-15)
    assert state["edge_kinds"] == saved["edge_kinds"]
    np.testing.assert_allclose(state["map_to_odom"], saved["map_to_odom"], atol=1e-12)
    # The map's points in the map frame are the keyframes' at their poses.
    assert len(loaded.keyframe_points()) == int(saved["point_counts"].sum())


def test_a_session_continues_a_saved_slam_map(tmp_path, route):
    truth, odometry = route
    half = len(truth) // 2
    first = slam_session(truth[:half], odometry[:half])
    path = str(tmp_path / "first.yaml")
    first.save(path, png=False, occupancy=False)
    old_cells = first.grid.parameters()
    session = Session.open(load_preset("default"), path, frame_id="map")
    for scan, odom in zip(list(scans_of(furnished_room(), truth))[half:], odometry[half:]):
        assert session.process(scan, FixedSource(odom)).reason is None
    session.update_map()
    stamps, poses = session.backend.trajectory()
    assert se2.distance(poses, truth[half:]).max() < 0.05
    cells = session.grid.parameters()
    old = {tuple(i) for i in old_cells.index}
    new = {tuple(i) for i in cells.index}
    assert len(old - new) <= 2 and len(new - old) > 0          # the old cells are there, new ones joined
    assert len(session.path) > len(first.path)                 # the old path kept, the new one after it


def test_slam_cannot_continue_a_map_without_keyframes(tmp_path, route):
    truth, _ = route
    known = Session(load_preset("known_poses"), "map")
    for scan, pose in zip(scans_of(furnished_room(), truth[:20]), truth[:20]):
        known.process(scan, FixedSource(pose))
    path = str(tmp_path / "known.yaml")
    known.save(path, png=False, occupancy=False)
    assert load_map(path).slam_state is None
    with pytest.raises(MapFileError, match="no keyframes"):
        Session.open(load_preset("default"), path, frame_id="map")


def test_version_1_files_still_load(tmp_path, route):
    truth, _ = route
    known = Session(load_preset("known_poses"), "map")
    for scan, pose in zip(scans_of(furnished_room(), truth[:20]), truth[:20]):
        known.process(scan, FixedSource(pose))
    path = tmp_path / "v1.yaml"
    known.save(str(path), png=False, occupancy=False)
    text = path.read_text().replace("version: 2", "version: 1")
    path.write_text(text)
    loaded = load_map(str(path))
    assert loaded.version == 1 and len(loaded.grid) == len(known.grid)


@pytest.mark.parametrize("damage, message", [
    (lambda t: re.sub(r"(keyframe_points:\n- ')([A-Za-z0-9+/]{8})", r"\1!!!!!!!!", t, count=1), "base64"),
    (lambda t: re.sub(r"(keyframe_points:\n- ')[A-Za-z0-9+/=]*'", r"\1AAAA'", t, count=1), "bytes where"),
    (lambda t: re.sub(r"(edges:\n- \[)\d+", r"\g<1>99999", t, count=1), "keyframe numbers"),
    (lambda t: t.replace("keyframe_points:\n", "keyframe_points: 7\nunused:\n", 1), "one string per keyframe"),
])
def test_damaged_keyframes_are_refused_with_a_message(tmp_path, route, damage, message):
    truth, odometry = route
    session = slam_session(truth[:40], odometry[:40])
    path = tmp_path / "m.yaml"
    session.save(str(path), png=False, occupancy=False)
    path.write_text(damage(path.read_text()))
    with pytest.raises(MapFileError, match=message):
        load_map(str(path))


def test_base64_keyframe_lines_have_their_own_size_budget(tmp_path, route, monkeypatch):
    """A map file's tables are limited (rows of numbers cost ~30 bytes of memory per byte
    to parse); its base64 keyframe points have a separate budget, so a long SLAM session
    can still be saved and loaded back.  Limits shrunk here to a few KB."""
    from ndt2d_mapping import mapfile, validation

    truth, odometry = route
    session = slam_session(truth, odometry)
    path = str(tmp_path / "slam.yaml")
    session.save(path, png=False, occupancy=False)
    data = open(path, "rb").read()
    blobs = sum(len(line) + 1 for line in data.split(b"\n") if re.fullmatch(rb"- '[A-Za-z0-9+/]{64,}={0,2}'", line))
    assert blobs > len(data) / 2                    # most of the file is keyframe points
    tables = len(data) - blobs
    monkeypatch.setattr(mapfile, "MAX_MAP_FILE_BYTES", tables + 100)
    monkeypatch.setattr(mapfile, "MAX_MAP_BLOB_BYTES", blobs)
    assert len(load_map(path).slam_state["poses"]) == session.statistics()["slam"]["keyframes"]
    # Bytes that are not base64 lines count against the tables' limit, whatever room is
    # left in the other.
    monkeypatch.setattr(mapfile, "MAX_MAP_BLOB_BYTES", 2 * blobs)
    padded = tmp_path / "padded.yaml"
    padded.write_bytes(data + b"# " + b"0, " * (blobs // 6) + b"\n")
    with pytest.raises(MapFileError, match="besides its base64 lines is larger than the limit"):
        load_map(str(padded))
    # And the base64 lines have a limit of their own.
    monkeypatch.setattr(mapfile, "MAX_MAP_BLOB_BYTES", blobs // 2)
    with pytest.raises(MapFileError, match="larger than the limit"):
        load_map(path)
    assert validation.MAX_KEYFRAME_BYTES * 4 // 3 < validation.MAX_MAP_BLOB_BYTES


def test_the_slam_mapper_stops_growing_at_what_a_file_holds(route):
    """Beyond the keyframe budget scans are skipped as map_full (never a map too large
    to save)."""
    truth, odometry = route
    session = Session(load_preset("default"), "map")
    session.backend.max_keyframe_bytes = 30_000
    reasons = [session.process(scan, FixedSource(odom)).reason
               for scan, odom in zip(scans_of(furnished_room(), truth), odometry)]
    assert "map_full" in reasons
    full = reasons.index("map_full")
    assert all(r == "map_full" for r in reasons[full:])
    stored = session.statistics()["slam"]["keyframe_bytes"]
    assert stored >= 30_000 > stored - 8_056
    assert session.statistics()["scans_skipped"].get("map_full") == len(reasons) - full


def test_a_long_path_is_thinned_in_the_file(tmp_path, monkeypatch):
    from ndt2d_mapping import mapfile
    from ndt2d_mapping.ndt import NDTGrid

    config = load_preset("known_poses")
    grid = NDTGrid(config.cells)
    grid.add_points(np.random.default_rng(0).uniform(0, 5, (500, 2)))
    monkeypatch.setattr(mapfile, "MAX_FILE_TRAJECTORY_ROWS", 1000)
    path = np.column_stack([np.linspace(0, 100, 4321), np.zeros(4321), np.zeros(4321)])
    mapfile.save_map(str(tmp_path / "m.yaml"), grid, config, trajectory=path)
    kept = load_map(str(tmp_path / "m.yaml")).trajectory
    assert 800 <= len(kept) <= 1000 and (np.diff(kept[:, 0]) > 0).all()
    np.testing.assert_allclose(kept[[0, -1]], path[[0, -1]])
    assert np.diff(kept[:, 0]).max() < 0.2                     # evenly thinned: ~5 rows in 1


def test_the_largest_map_the_mapper_can_hold_is_within_the_file_limits(tmp_path, route):
    """Per row of each table of a real SLAM map file, times the mapper's limits: the
    separators (commas, colons, line ends) and bytes stay within what loading accepts,
    so a map that was mapped can always be saved and loaded back."""
    from ndt2d_mapping import mapfile, validation as v

    truth, odometry = route
    session = slam_session(truth, odometry)
    path = str(tmp_path / "slam.yaml")
    session.save(path, png=False, occupancy=False)
    lines = open(path, "rb").read().split(b"\n")

    def rows(start):       # the rows of the table that follows the line `start:`
        i = lines.index(start + b":") + 1
        out = []
        while i < len(lines) and lines[i].startswith(b"- "):
            out.append(lines[i])
            i += 1
        return out

    def separators(row):
        return row.count(b",") + row.count(b":") + 1

    per = {name: max(separators(r) for r in rows(name)) for name in (b"cells", b"keyframes", b"edges", b"trajectory")}
    widest = {name: max(len(r) + 1 for r in rows(name)) for name in (b"cells", b"keyframes", b"edges", b"trajectory")}
    edges = 1.2 * v.MAX_KEYFRAMES            # odometry edges and loop closures (at most one per 10 keyframes)
    total = (v.MAX_CELLS * per[b"cells"] + v.MAX_KEYFRAMES * (per[b"keyframes"] + 1) + edges * per[b"edges"] +
             v.MAX_FILE_TRAJECTORY_ROWS * per[b"trajectory"] + 1000)
    assert total <= v.MAX_YAML_SEPARATORS
    # Bytes: cells rows of up to 125 bytes (7-digit coordinates), the others as wide as here.
    tables = (v.MAX_CELLS * max(widest[b"cells"], 125) + v.MAX_KEYFRAMES * widest[b"keyframes"] +
              edges * widest[b"edges"] + v.MAX_FILE_TRAJECTORY_ROWS * widest[b"trajectory"])
    assert tables <= v.MAX_MAP_FILE_BYTES
    # Base64 lines: the keyframes' points and every cell's quarters (split_mixed_cells).
    assert "quarters" in yaml.safe_load(open(path))
    quarter_lines = -(-v.MAX_CELLS // mapfile.QUARTER_CHUNK_CELLS)
    quarters = 4 * -(-v.MAX_CELLS * mapfile._QUARTER_RECORD.itemsize // 3) + 6 * quarter_lines
    assert (v.MAX_KEYFRAME_BYTES * 4) // 3 + 6 * v.MAX_KEYFRAMES + quarters <= v.MAX_MAP_BLOB_BYTES


def test_a_file_of_too_many_values_is_refused_before_parsing(tmp_path):
    from ndt2d_mapping.errors import UntrustedFileError
    from ndt2d_mapping.validation import safe_yaml_load

    path = tmp_path / "many.yaml"
    path.write_text("format: ndt2d_map\nx:\n" + "".join("  k{}: 0\n".format(i) for i in range(1000)))
    with pytest.raises(UntrustedFileError, match="commas, colons and line ends, more than the limit of 1,500"):
        safe_yaml_load(str(path), max_separators=1500)
    assert len(safe_yaml_load(str(path), max_separators=2100)["x"]) == 1000


def test_an_empty_slam_map_saves_loads_and_continues(tmp_path, route):
    """~save_map before the first scan, or after ~reset: a SLAM map of no keyframes is
    written, reads back, and a session continued from it maps as a new one would."""
    truth, odometry = route
    path = str(tmp_path / "empty.yaml")
    Session(load_preset("default"), "map").save(path, png=False, occupancy=False)
    loaded = load_map(path)
    assert len(loaded.grid) == 0 and len(loaded.slam_state["poses"]) == 0 and loaded.slam_state["edges"].shape == (0, 11)
    session = Session.open(load_preset("default"), path, frame_id="map")
    for scan, odom in zip(scans_of(furnished_room(), truth[:30]), odometry[:30]):
        assert session.process(scan, FixedSource(odom)).reason is None
    stamps, poses = session.backend.trajectory()
    assert len(poses) == 30 and se2.distance(poses, truth[:30]).max() < 0.05
