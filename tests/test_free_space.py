"""Free space in /map and the map_server export (ndt2d_mapping.occupancy.FreeSpace):
the pixels a ray passes are free, the pixel it ends in occupied, the cells' ellipses
occupied as before, everything else unknown - checked against an independent
computation (a slab test of every pixel against every segment), on a synthetic room
and on sessions with known poses and with SLAM.  No ROS master needed."""
from __future__ import annotations

import math

import numpy as np
import pytest

from ndt2d_mapping.laser_poses import FixedSource
from ndt2d_mapping.ndt import NDTGrid
from ndt2d_mapping.occupancy import (FREE, OCCUPIED, UNKNOWN, FreeSpace, ray_pixels, render_map,
                                     render_occupancy, write_map_server)
from ndt2d_mapping.presets import load_preset
from ndt2d_mapping.scan import ScanData
from ndt2d_mapping.session import Session

from helpers import room_ranges

RES = 0.05
HALF = 2.0          # the room's inner faces at x, y = ±2 m


def crossed(origins, ends, resolution, i_range, j_range):
    """(len(j_range), len(i_range)) bool: pixel (i, j) meets some segment - the slab test
    (Liang-Barsky) of every pixel square against every segment, written out here."""
    i = np.asarray(i_range, dtype=float)[None, None, :]
    j = np.asarray(j_range, dtype=float)[None, :, None]
    out = np.zeros((len(j_range), len(i_range)), dtype=bool)
    for start in range(0, len(origins), 64):
        a = np.asarray(origins[start:start + 64], dtype=float) / resolution
        b = np.asarray(ends[start:start + 64], dtype=float) / resolution
        t0 = np.zeros((len(a), len(j_range), len(i_range)))
        t1 = np.ones_like(t0)
        ok = np.ones(t0.shape, dtype=bool)
        for axis, low in ((0, i), (1, j)):
            p = a[:, axis][:, None, None]
            d = (b[:, axis] - a[:, axis])[:, None, None]
            with np.errstate(divide="ignore", invalid="ignore"):
                ta, tb = (low - p) / d, (low + 1 - p) / d
            flat = d == 0
            ok &= ~flat | ((low <= p) & (p <= low + 1))
            t0 = np.where(flat, t0, np.maximum(t0, np.minimum(ta, tb)))
            t1 = np.where(flat, t1, np.minimum(t1, np.maximum(ta, tb)))
        out |= (ok & (t0 <= t1)).any(axis=0)
    return out


def test_ray_pixels_are_the_pixels_each_segment_meets():
    rng = np.random.default_rng(3)
    origins = rng.uniform(-1.0, 1.0, (200, 2))
    ends = origins + rng.uniform(-0.8, 0.8, (200, 2))
    ends[:10, 0] = origins[:10, 0]            # vertical, horizontal and zero-length segments too
    ends[10:20, 1] = origins[10:20, 1]
    ends[20:25] = origins[20:25]
    i, j = ray_pixels(origins, ends, RES)
    i_range, j_range = np.arange(-40, 40), np.arange(-40, 40)
    expected = crossed(origins, ends, RES, i_range, j_range)
    got = np.zeros_like(expected)
    got[j + 40, i + 40] = True
    assert got.sum() > 1000
    assert np.array_equal(got, expected)


def room_scan(x, y, yaw, beams=720):
    """A 360 deg scan of the square room from the laser at (x, y, yaw): (ScanData, points
    (N, 2) in the laser frame)."""
    angles = -math.pi + np.arange(beams) * (2 * math.pi / beams)
    ranges = room_ranges(x, y, angles + yaw, HALF, HALF)
    scan = ScanData(1.0, ranges, angles[0], angles[-1], angles[1] - angles[0], range_min=0.1, range_max=30.0,
                    frame_id="laser")
    return scan, np.column_stack([ranges * np.cos(angles), ranges * np.sin(angles)])


def test_a_room_free_inside_occupied_walls_unknown_behind():
    pose = np.array([0.37, -0.21, 0.4])
    _, local = room_scan(*pose)
    c, s = math.cos(pose[2]), math.sin(pose[2])
    ends = local @ np.array([[c, s], [-s, c]]) + pose[:2]
    grid = NDTGrid(load_preset("known_poses").cells)
    grid.add_points(ends)
    grid.update()
    cells = grid.parameters()
    free_space = FreeSpace(RES)
    free_space.add(pose, local)
    bounds = (-2.6, -2.6, 2.6, 2.6)
    occupancy = render_map(cells, RES, 3.0, bounds, free_space)
    data = occupancy.data
    # Independently: which pixels the rays meet, which hold a ray's end, which an ellipse.
    i0 = int(round(occupancy.origin[0] / RES))
    j0 = int(round(occupancy.origin[1] / RES))
    assert occupancy.origin == pytest.approx((i0 * RES, j0 * RES))      # (bounds on the lattice here)
    i_range, j_range = np.arange(i0, i0 + occupancy.width), np.arange(j0, j0 + occupancy.height)
    met = crossed(np.repeat(pose[None, :2], len(ends), axis=0), ends, RES, i_range, j_range)
    hit = np.zeros_like(met)
    hit[np.floor(ends[:, 1] / RES).astype(int) - j0, np.floor(ends[:, 0] / RES).astype(int) - i0] = True
    ellipse = render_occupancy(cells, RES, 3.0, bounds).data == OCCUPIED
    assert np.array_equal(data == OCCUPIED, ellipse | hit)
    # (a ray that only touches a pixel's corner, to rounding: a pixel or two either way)
    assert ((data == FREE) != (met & ~ellipse & ~hit)).sum() <= 2 and (data == FREE).sum() > 5000
    assert ((data == UNKNOWN) != (~met & ~ellipse & ~hit)).sum() <= 2
    # And what that means in the room: its inside free, its walls occupied, behind them unknown.
    rows, cols = np.indices(data.shape)
    x, y = occupancy.origin[0] + (cols + 0.5) * RES, occupancy.origin[1] + (rows + 0.5) * RES
    inside = np.maximum(np.abs(x), np.abs(y)) < HALF - 0.15
    corner = np.minimum(np.abs(x), np.abs(y)) > HALF - 0.5       # a corner cell's ellipse reaches into the room
    behind = np.maximum(np.abs(x), np.abs(y)) > HALF + 0.15
    assert (data[inside & ~corner] == FREE).all()
    assert (data[inside & corner] == FREE).mean() > 0.8
    assert (data[behind] == UNKNOWN).mean() > 0.95     # (the rest: ellipses of cells with few points)
    assert not (data[np.maximum(np.abs(x), np.abs(y)) > HALF + RES] == FREE).any()    # no ray goes through a wall
    wall = np.abs(np.maximum(np.abs(x), np.abs(y)) - HALF) < RES / 2
    assert (data[wall] == OCCUPIED).mean() > 0.99


def layer(free_space, bounds=(-5.0, -5.0, 5.0, 5.0)):
    width = height = int(round((bounds[2] - bounds[0]) / RES))
    return free_space.sample(bounds[:2], width, height)


def keyframes_in_room(count=4):
    poses = np.array([[-1.0 + 0.6 * k, 0.3 * math.sin(k), 0.3 * k] for k in range(count)])
    return poses, [room_scan(*p)[1] for p in poses]


def test_keyframes_rebuild_when_one_moves_and_only_add_new_ones():
    poses, points = keyframes_in_room(4)
    free_space = FreeSpace(RES)
    assert free_space.update(poses[:3], points[:3]) is False
    assert free_space.update(poses, points) is False and free_space.rebuilds == 0    # one more: added
    fresh = FreeSpace(RES)
    fresh.update(poses, points)
    for mine, theirs in zip(layer(free_space), layer(fresh)):
        assert np.array_equal(mine, theirs)
    moved = poses.copy()
    moved[1, :2] += (0.3, -0.2)              # a loop closure moved keyframe 1
    assert free_space.update(moved, points) is True and free_space.rebuilds == 1
    fresh = FreeSpace(RES)
    fresh.update(moved, points)
    for mine, theirs in zip(layer(free_space), layer(fresh)):
        assert np.array_equal(mine, theirs)
    nudged = moved.copy()
    nudged[:, 0] += 0.004                    # less than half a pixel: no rebuild
    assert free_space.update(nudged, points) is False and free_space.rebuilds == 1
    assert free_space.update(moved[:2], points[:2]) is True     # fewer keyframes: a new map


def test_the_layer_grows_and_keeps_what_it_had():
    free_space = FreeSpace(RES, margin=0.5)
    _, local = room_scan(0.0, 0.0, 0.0)
    free_space.add((0.0, 0.0, 0.0), local)
    free_space.add((30.0, 20.0, 0.0), local)         # far away: the layer grows
    both = FreeSpace(RES, margin=50.0)
    both.add((0.0, 0.0, 0.0), local)
    both.add((30.0, 20.0, 0.0), local)
    for mine, theirs in zip(layer(free_space, (-3, -3, 33, 23)), layer(both, (-3, -3, 33, 23))):
        assert np.array_equal(mine, theirs) and mine.any()
    assert free_space.clipped == 0


def test_a_pixel_budget_clips_rays_instead_of_growing():
    free_space = FreeSpace(RES, max_pixels=100 * 100, margin=0.0)
    _, local = room_scan(0.0, 0.0, 0.0)
    free_space.add((0.0, 0.0, 0.0), local * 3.0)     # 12 m x 12 m of rays: 240 x 240 pixels
    free_space.sample((0.0, 0.0), 1, 1)              # (the scans added are traced when the layer is read)
    stats = free_space.statistics()
    assert stats["pixels"] <= 100 * 100 and stats["clipped_rays"] > 0 and stats["free_pixels"] > 0


def test_coarser_and_finer_rasters():
    free_space = FreeSpace(RES)
    _, local = room_scan(0.0, 0.0, 0.0)
    free_space.add((0.0, 0.0, 0.0), local)
    free, hit = free_space.sample((-2.5, -2.5), 50, 50, 0.1)         # 0.1 m pixels
    assert free[25, 25] and hit[int((2.0 + 2.5) / 0.1), 25] and not free[0, 0]
    free, hit = free_space.sample((-2.5, -2.5), 200, 200, 0.025)     # 0.025 m pixels
    assert free[100, 100] and not free[0, 0] and hit.sum() > 0


def test_the_map_server_export_writes_free_254_occupied_0_unknown_205(tmp_path):
    occupancy = render_map(NDTGrid(load_preset("known_poses").cells).parameters(), RES, 3.0, (-1, -1, 1, 1))
    occupancy.data[:] = UNKNOWN
    occupancy.data[5, 7] = FREE
    occupancy.data[10, 3] = OCCUPIED
    pgm = write_map_server(occupancy, str(tmp_path / "m.yaml"))
    with open(pgm, "rb") as stream:
        raw = stream.read()
    header, pixels = raw.rsplit(b"\n", 1)[0], raw[-occupancy.width * occupancy.height:]
    assert header.startswith(b"P5")
    image = np.frombuffer(pixels, dtype=np.uint8).reshape(occupancy.height, occupancy.width)[::-1]
    assert image[5, 7] == 254 and image[10, 3] == 0 and (np.delete(image.ravel(), [5 * 40 + 7, 10 * 40 + 3]) == 205).all()
    text = open(str(tmp_path / "m.yaml")).read()
    assert "occupied_thresh: 0.65" in text and "free_thresh: 0.196" in text and "negate: 0" in text
    # map_server's reading: p = (255 - v) / 255; occupied above 0.65, free below 0.196, else unknown
    p = (255.0 - np.array([254, 0, 205])) / 255.0
    assert p[0] < 0.196 and p[1] > 0.65 and 0.196 <= p[2] <= 0.65


def drive_scans(session, poses):
    for k, pose in enumerate(poses):
        scan, _ = room_scan(*pose)
        scan.stamp = 1.0 + 0.1 * k
        session.process(scan, FixedSource(tuple(pose)))


def test_known_poses_session_exports_free_space(tmp_path):
    session = Session(load_preset("known_poses"))
    poses = [(-0.8 + 0.05 * k, 0.1, 0.02 * k) for k in range(40)]
    drive_scans(session, poses)
    stats = session.free_space.statistics()
    assert 2 <= (stats["rays"] + stats["pending_rays"]) // 720 <= 8            # at the keyframes' spacing (0.5 m, 0.35 rad), not every scan
    grid, note = session.occupancy(0.05)
    assert note is None
    rows, cols = np.indices(grid.data.shape)
    x, y = grid.origin[0] + (cols + 0.5) * RES, grid.origin[1] + (rows + 0.5) * RES
    inside = (np.maximum(np.abs(x), np.abs(y)) < HALF - 0.15) & (np.minimum(np.abs(x), np.abs(y)) < HALF - 0.5)
    assert (grid.data[inside] == FREE).all()
    written = session.save(str(tmp_path / "room.yaml"), png=False)
    raw = open(written["occupancy_pgm"], "rb").read()
    image = np.frombuffer(raw[-grid.width * grid.height:], dtype=np.uint8).reshape(grid.height, grid.width)[::-1]
    assert np.array_equal(image == 254, grid.data == FREE) and np.array_equal(image == 0, grid.data == OCCUPIED)


def test_slam_session_free_space_follows_the_keyframes():
    pytest.importorskip("gtsam")
    session = Session(load_preset("default"))
    poses = [(-1.0 + 0.1 * k, 0.05 * math.sin(k / 3.0), 0.03 * k) for k in range(25)]
    drive_scans(session, poses)
    poses_now, points = session.keyframe_scans()
    assert len(poses_now) >= 3 and len(points) == len(poses_now)
    grid, _ = session.occupancy(0.05)
    fresh = FreeSpace(RES)
    fresh.update(poses_now, points)
    free, hit = fresh.sample(grid.origin, grid.width, grid.height)
    ellipse = render_occupancy(session.grid.parameters(), RES, session.settings.cells.ellipse_sigma,
                               (grid.origin[0], grid.origin[1], grid.origin[0] + grid.width * RES,
                                grid.origin[1] + grid.height * RES)).data == OCCUPIED
    assert np.array_equal(grid.data == OCCUPIED, ellipse | hit)
    assert np.array_equal(grid.data == FREE, free & ~ellipse & ~hit)
    assert (grid.data == FREE).sum() > 0.8 * (2 * (HALF - 0.15) / RES) ** 2


def test_a_rebuild_of_many_keyframes_traces_a_bounded_number_of_rays():
    poses, points = keyframes_in_room(12)
    free_space = FreeSpace(RES, max_rays=3 * 720)
    free_space.update(poses, points)
    assert free_space.rays <= 3 * 720 + 720 and free_space.statistics()["keyframes"] == 12
    more = np.vstack([poses, [[0.5, 0.5, 1.0]]])
    free_space.update(more, points + [room_scan(0.5, 0.5, 1.0)[1]])     # a new keyframe: traced in full
    assert free_space.rebuilds == 0 and free_space.rays <= 5 * 720


def test_a_raster_of_the_layers_resolution_is_a_shifted_slice_of_it():
    free_space = FreeSpace(RES)
    _, local = room_scan(0.3, -0.2, 0.1)
    free_space.add((0.3, -0.2, 0.1), local)
    for origin in ((-2.613, -2.377), (-2.6, -2.35), (-1.0, -0.5)):
        sliced = free_space.sample(origin, 90, 110)                      # the slice
        gathered = free_space.sample(origin, 90, 110, RES * (1 - 1e-7))  # each pixel's centre looked up
        for a, b in zip(sliced, gathered):
            assert np.array_equal(a, b) and a.any()
