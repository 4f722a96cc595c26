"""Worlds within budgets (no ROS master): map images refused past their pixel and shape
budgets, resolution and origin checked, occupied pixels merged into few rectangles, the
static meshes split within PyBullet's limits of one mesh, a busy plan loading within
seconds and 1 GB (measured in a child process), SDF includes kept inside the world's
folders."""
import json
import math
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ndt2d_mapping.errors import WorldError
from ndt2d_mapping.sim import map_image, sdf, static_geometry
from ndt2d_mapping.sim.map_image import map_image_world, occupied_rectangles, read_map_yaml
from ndt2d_mapping.sim.sdf import load_sdf_world
from ndt2d_mapping.sim.static_geometry import (MAX_MESH_TRIANGLES, MAX_MESH_VERTICES, box_meshes, primitive_mesh,
                                               tile_meshes)
from ndt2d_mapping.sim.world import BOX, Primitive, slice_primitives

HERE = os.path.dirname(os.path.abspath(__file__))
FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def pgm(path, pixels):
    with open(str(path), "wb") as stream:
        stream.write("P5\n{} {}\n255\n".format(pixels.shape[1], pixels.shape[0]).encode())
        stream.write(pixels.astype(np.uint8).tobytes())


def map_yaml(folder, image, name="m", resolution="0.05", origin="[0.0, 0.0, 0.0]", extra=""):
    """A map_server YAML beside ``image`` (an (H, W) uint8 array, or a file name)."""
    if isinstance(image, np.ndarray):
        pgm(folder / (name + ".pgm"), image)
        image = name + ".pgm"
    path = folder / (name + ".yaml")
    path.write_text("image: {}\nresolution: {}\norigin: {}\nnegate: 0\noccupied_thresh: 0.65\n"
                    "free_thresh: 0.196\n{}".format(image, resolution, origin, extra))
    return str(path)


def walled(height, width):
    """A free image with a one-pixel wall round its border."""
    image = np.full((height, width), 254, dtype=np.uint8)
    image[0], image[-1], image[:, 0], image[:, -1] = 0, 0, 0, 0
    return image


def checkerboard(size, square):
    rows, cols = np.indices((size, size)) // square
    return np.where((rows + cols) % 2 == 0, 0, 254).astype(np.uint8)


# ---------------------------------------------------------------------- pixel budget
def test_an_image_too_large_for_pil_is_refused_from_its_header(tmp_path):
    """F5: a 20000 x 20000 PGM raised PIL's DecompressionBombError (a traceback).  Its
    header alone (the pixels are never decoded) is enough for a clear refusal."""
    (tmp_path / "huge.pgm").write_bytes(b"P5\n20000 20000\n255\n" + bytes(1000))
    path = map_yaml(tmp_path, "huge.pgm")
    with pytest.raises(WorldError) as error:
        map_image_world(path)
    message = str(error.value)
    assert message.startswith(path) and "huge.pgm" in message and "64,000,000" in message
    assert "crop it" in message and "400000000" in message       # PIL's count of its pixels


@FUZZ
@given(width=st.integers(1, 60), height=st.integers(1, 60))
def test_images_past_the_pixel_budget_are_refused_and_those_within_load(tmp_path, monkeypatch, width, height):
    monkeypatch.setattr(map_image, "MAX_MAP_PIXELS", 600)
    image = np.zeros((height, width), dtype=np.uint8)           # all occupied: never "no occupied pixels"
    path = map_yaml(tmp_path, image)
    if width * height <= 600:
        assert read_map_yaml(path).occupied.shape == (height, width)
    else:
        with pytest.raises(WorldError, match=r"is {} x {} pixels, more than the 600 a map image may have".format(
                width, height)):
            read_map_yaml(path)


# ---------------------------------------------------------------------- resolution, origin and the other keys
@pytest.mark.parametrize("resolution, origin, extra, message", [
    ("1e-300", "[0, 0, 0]", "", "'resolution' is 1e-300: the resolution must be positive, from 0.001 to 10"),
    ("0", "[0, 0, 0]", "", "'resolution' is 0: the resolution must be positive"),
    ("1e300", "[0, 0, 0]", "", "'resolution' is 1e+300"),
    (".nan", "[0, 0, 0]", "", "'resolution' must be finite"),
    ("fine", "[0, 0, 0]", "", "'resolution' must be a number, got 'fine'"),
    ("0.05", "[1e300, 0, 0]", "", "'origin' [1e+300, 0] lies beyond 1e+05 m"),
    ("0.05", "[0, -2e5, 0]", "", "'origin' [0, -2e+05] lies beyond 1e+05 m"),
    ("0.05", "[0, .inf, 0]", "", "'origin' must be finite"),
    ("0.05", "[0, 0]", "", "'origin' must be [x, y, yaw], got [0, 0]"),
    ("0.05", "origin", "", "'origin' must be [x, y, yaw], got 'origin'"),
    ("0.05", "[0, 0, 7.0]", "", "'origin' yaw must lie within"),
    ("10", "[99990, 0, 0]", "", "the map reaches 1e+05 m from the world's origin (8 x 8 pixels at 10 m"),
    ("0.05", "[0, 0, 0]", "mode: fancy\n", "'mode' must be one of trinary, scale, raw, got 'fancy'"),
    ("0.05", "[0, 0, 0]", "negate: 2\n", "'negate' must be 0 or 1, got 2"),
])
def test_resolution_origin_and_keys_are_checked_naming_the_key_and_the_file(tmp_path, resolution, origin, extra,
                                                                             message):
    path = map_yaml(tmp_path, walled(8, 8), resolution=resolution, origin=origin, extra=extra)
    with pytest.raises(WorldError) as error:
        map_image_world(path)
    assert str(error.value).startswith(path + ": ") and message in str(error.value)


SCALARS = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10 ** 400, 10 ** 400),
                    st.text(max_size=8), st.none(), st.booleans(), st.lists(st.floats(), max_size=4))


@FUZZ
@given(resolution=SCALARS, origin=st.one_of(st.lists(SCALARS, max_size=4), SCALARS), negate=SCALARS,
       thresh=SCALARS)
def test_any_yaml_values_either_load_or_give_a_world_error(tmp_path, resolution, origin, negate, thresh):
    """Never a traceback of another kind, whatever the YAML holds."""
    pgm(tmp_path / "m.pgm", walled(6, 6))
    (tmp_path / "m.yaml").write_text(yaml.safe_dump({"image": "m.pgm", "resolution": resolution, "origin": origin,
                                                     "negate": negate, "occupied_thresh": thresh}))
    try:
        world = map_image_world(str(tmp_path / "m.yaml"))
    except WorldError as error:
        assert str(error).startswith(str(tmp_path / "m.yaml"))
    else:
        assert 0.001 <= float(resolution) <= 10 and len(world.primitives) > 1


def test_an_oversized_yaml_is_refused_before_it_is_parsed(tmp_path):
    path = tmp_path / "big.yaml"
    path.write_text("image: m.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n# " + "x" * (1 << 20) + "\n")
    with pytest.raises(WorldError, match="more than the 1048576 a map YAML may have"):
        map_image_world(str(path))


# ---------------------------------------------------------------------- merging and the shape budget
@FUZZ
@given(st.integers(1, 40), st.integers(1, 40), st.floats(0.0, 1.0), st.integers(0, 2 ** 32 - 1))
def test_rectangles_cover_every_occupied_pixel_once_and_merge_runs(height, width, density, seed):
    occupied = np.random.default_rng(seed).random((height, width)) < density
    rectangles = occupied_rectangles(occupied)
    cover = np.zeros(occupied.shape, dtype=int)
    for row0, col0, row1, col1 in rectangles:
        assert row0 < row1 and col0 < col1
        cover[row0:row1, col0:col1] += 1
    np.testing.assert_array_equal(cover, occupied.astype(int))
    # Never more rectangles than the runs of the rows, nor than those of the columns.
    row_runs = int((np.diff(np.pad(occupied.astype(np.int8), ((0, 0), (1, 0))), axis=1) == 1).sum())
    column_runs = int((np.diff(np.pad(occupied.astype(np.int8), ((1, 0), (0, 0))), axis=0) == 1).sum())
    assert len(rectangles) <= min(row_runs, column_runs)


@pytest.mark.parametrize("name, pattern, count", [
    ("a filled block", np.pad(np.ones((5, 7), dtype=bool), 2), 1),
    ("a vertical wall of varying rows", np.pad(np.ones((30, 2), dtype=bool), 1), 1),
    ("a horizontal wall", np.pad(np.ones((2, 30), dtype=bool), 1), 1),
    ("an L", np.pad(np.block([[np.ones((6, 2)), np.zeros((6, 4))], [np.ones((2, 6))]]).astype(bool), 1), 2),
    ("a 4-pixel checkerboard of 40 x 40", checkerboard(40, 4) == 0, 50),     # (40 / 4)^2 / 2 squares
])
def test_walls_become_as_few_boxes_as_their_shapes_need(name, pattern, count):
    assert len(occupied_rectangles(pattern)) == count, name


def test_a_plan_past_the_shape_budget_is_refused_with_its_counts(tmp_path, monkeypatch):
    """A one-pixel checkerboard merges into nothing: 800 pixels, 800 boxes, past a budget
    of 500; the same area in 4-pixel squares is 50 boxes and loads."""
    monkeypatch.setattr(map_image, "MAX_STATIC_SHAPES", 500)
    path = map_yaml(tmp_path, checkerboard(40, 1), name="fine")
    with pytest.raises(WorldError) as error:
        map_image_world(path)
    message = str(error.value)
    assert message.startswith(path) and "800 occupied pixels make 800 walls" in message and "500" in message
    assert "median filter" in message
    world = map_image_world(map_yaml(tmp_path, checkerboard(40, 4), name="coarse"))
    assert sum(p.kind == BOX for p in world.primitives) == 50


def test_a_one_pixel_checkerboard_of_a_million_pixels_is_refused_quickly(tmp_path):
    """The busy plan of the finding at a quarter of its area: 500,000 walls, refused (not
    110 s and 1.6 GB, then createCollisionShape failed)."""
    path = map_yaml(tmp_path, checkerboard(1000, 1))
    with pytest.raises(WorldError, match="500,000 occupied pixels make 500,000 walls .* more than the 100,000"):
        map_image_world(path)


# ---------------------------------------------------------------------- meshes within PyBullet's limits
def box_at(x, y, sx, sy, height=1.0, z=None, yaw=0.0, name="b"):
    pose = np.eye(4)
    c, s = math.cos(yaw), math.sin(yaw)
    pose[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    pose[:3, 3] = (x, y, height / 2 if z is None else z)
    return Primitive(BOX, (sx, sy, height), pose, name)


def test_many_boxes_in_one_tile_are_split_into_meshes_pybullet_takes():
    """30,000 isolated boxes in one 16 m tile: 240,000 vertices, past PyBullet's 131,072
    of one mesh (createCollisionShape failed); now meshes within the limits that hold
    every box's triangles: 10 each standing on the floor (no bottom), 12 raised."""
    boxes = [box_at(0.1 * (i % 150), 0.1 * (i // 150), 0.05, 0.05) for i in range(30000)]
    boxes += [box_at(1.0, 1.0, 0.5, 0.5, height=0.1, z=0.7, name="table top")]
    meshes = list(tile_meshes(boxes))
    assert len(meshes) >= 2
    for vertices, faces in meshes:
        assert len(vertices) <= MAX_MESH_VERTICES and len(faces) <= MAX_MESH_TRIANGLES
        assert len(np.unique(np.round(vertices, 9), axis=0)) == len(vertices)       # each vertex once
    assert sum(len(f) for _, f in meshes) == 30000 * 10 + 12
    assert sum(len(v) for v, _ in meshes) == 30001 * 8                              # none shared here


@FUZZ
@given(st.floats(-50, 50), st.floats(-50, 50), st.floats(0.01, 5), st.floats(0.01, 5), st.floats(0.01, 3),
       st.floats(-math.pi, math.pi), st.floats(-1, 2))
def test_boxes_meshed_together_are_the_boxes_meshed_one_by_one(x, y, sx, sy, sz, yaw, z):
    box = box_at(x, y, sx, sy, height=sz, z=z, yaw=yaw)
    vertices, faces = box_meshes([box])
    single_vertices, single_faces = primitive_mesh(box)
    np.testing.assert_allclose(vertices, single_vertices, atol=1e-12)
    grounded = z - sz / 2 <= 1e-9
    expected = [f for i, f in enumerate(single_faces.tolist()) if not (grounded and i in (8, 9))]  # the bottom's
    assert faces.tolist() == expected
    if grounded:
        assert np.all(vertices[single_faces[8:10]][..., 2] == pytest.approx(z - sz / 2))


@FUZZ
@given(st.floats(-50, 50), st.floats(-50, 50), st.floats(0.01, 5), st.floats(0.01, 5),
       st.floats(-math.pi, math.pi), st.floats(0.0, 1.2), st.booleans())
def test_upright_boxes_cut_together_give_their_rectangles(x, y, sx, sy, yaw, height, flipped):
    """The vectorised cut of upright boxes against the rectangle computed by hand: its
    four corners, counter-clockwise, from the lowest x (then y) one, as the general cut
    orders them; nothing where the plane misses the box (walls 1 m tall)."""
    box = box_at(x, y, sx, sy, yaw=yaw)
    if flipped:        # upside down (roll pi): the same rectangle
        box.pose[:3, :3] = box.pose[:3, :3] @ np.diag([1.0, -1.0, -1.0])
    footprint = slice_primitives([box], height)
    if height > 1.0:
        assert footprint.polygons == []
        return
    (polygon,) = footprint.polygons
    c, s = math.cos(yaw), math.sin(yaw)
    corners = np.array([[x + c * u - s * v, y + s * u + c * v] for u in (-sx / 2, sx / 2) for v in (-sy / 2, sy / 2)])
    assert polygon.shape == corners.shape
    assert np.abs(polygon[:, None, :] - corners[None, :, :]).max(axis=2).min(axis=1).max() < 1e-9
    area = 0.5 * np.sum(polygon[:, 0] * np.roll(polygon[:, 1], -1) - np.roll(polygon[:, 0], -1) * polygon[:, 1])
    assert area == pytest.approx(sx * sy, rel=1e-9)                                 # counter-clockwise
    assert tuple(polygon[0]) == min(map(tuple, polygon))


def test_the_triangle_budget_is_checked_before_any_mesh(monkeypatch):
    monkeypatch.setattr(static_geometry, "MAX_WORLD_TRIANGLES", 100)
    boxes = [box_at(i, 0.0, 0.5, 0.5) for i in range(9)]                       # 108 triangles
    with pytest.raises(WorldError, match=r"plan.world: its shapes make 108 triangles, more than the 100"):
        next(tile_meshes(boxes, source="plan.world"))


# ---------------------------------------------------------------------- a busy plan, measured
BUSY_PLAN = """
import json, resource, sys, time
sys.path.insert(0, {tests!r})
from helpers import exact_config, robot_urdf
from ndt2d_mapping.sim.simulation import Simulation
from ndt2d_mapping.sim.worlds import resolve_world
started = time.monotonic()
world, _ = resolve_world({path!r})
with Simulation(world, robot_urdf(), exact_config(rolling_scan=False), spawn=(40.0, {y!r}, 0.0)) as sim:
    loaded = time.monotonic() - started
    while True:
        out = sim.step()
        if out.scan is not None:
            break
print(json.dumps({{"boxes": len(world.primitives) - 1, "seconds": loaded, "ranges": out.scan.ranges.tolist(),
                  "angle_min": out.scan.angle_min, "increment": out.scan.angle_increment,
                  "peak_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}}))
"""


def test_a_busy_plan_loads_in_seconds_under_1_gb_and_the_laser_sees_it(tmp_path):
    """A 1000 x 1000 map at 5 cm: border walls and a 500 x 300 one-pixel checkerboard
    (75,000 walls, 35,000 of them in one 16 m tile: createCollisionShape failed there),
    free space east of it.  Loaded in a child process, whose peak memory is measured;
    the ray due west from the spawn meets the board's east edge at the analytic range."""
    image = walled(1000, 1000)
    image[100:400, 50:550] = checkerboard(500, 1)[:300]
    path = map_yaml(tmp_path, image)
    # Row 251's last board pixel (251 - 100 + 549 - 50 even) is occupied; free east of it.
    row = 251
    assert image[row, 549] == 0 and np.all(image[row, 550:999] == 254)
    y = (1000 - row - 0.5) * 0.05                            # that row's centre line
    process = subprocess.run([sys.executable, "-c", BUSY_PLAN.format(tests=HERE, path=path, y=y)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, universal_newlines=True, timeout=300)
    assert process.returncode == 0, process.stderr[-3000:]
    result = json.loads(process.stdout.strip().splitlines()[-1])
    assert result["boxes"] == 150000 // 2 + 4             # the board's pixels one by one, the 4 border walls
    assert result["seconds"] < 60.0 and result["peak_kb"] < 1_000_000
    west = int(round((math.pi - result["angle_min"]) / result["increment"])) % len(result["ranges"])
    # The board's east edge: x = 550 * 0.05 = 27.5 m; the laser is at x = 40 m (on the axle).
    assert result["ranges"][west] == pytest.approx(40.0 - 27.5, abs=2e-3)


# ---------------------------------------------------------------------- SDF: includes stay in the world's folders
MODEL = """<?xml version="1.0"?>
<sdf version="1.6"><model name="post"><static>true</static><link name="l">
  <collision name="c"><geometry><box><size>1 1 1</size></box></geometry></collision></link></model></sdf>
"""
CONFIG = '<?xml version="1.0"?><model><name>post</name><sdf version="1.6">{}</sdf></model>'


def world_with(folder, uri):
    path = folder / "w.world"
    path.write_text('<sdf version="1.6"><world name="w"><include><uri>{}</uri></include></world></sdf>'.format(uri))
    return str(path)


@pytest.fixture
def outside(tmp_path):
    """A world folder and, beside it (outside), a valid model a world must not include."""
    (tmp_path / "world" / "models").mkdir(parents=True)
    (tmp_path / "elsewhere" / "post").mkdir(parents=True)
    (tmp_path / "elsewhere" / "post" / "model.sdf").write_text(MODEL)
    (tmp_path / "elsewhere" / "post" / "model.config").write_text(CONFIG.format("model.sdf"))
    (tmp_path / "elsewhere" / "secret.txt").write_text("not a model")
    return tmp_path


@pytest.mark.parametrize("uri", [
    "file://{elsewhere}/post/model.sdf", "{elsewhere}/post/model.sdf", "../elsewhere/post/model.sdf",
    "file://../elsewhere/post", "{elsewhere}/secret.txt", "file:///etc/passwd", "model://../../elsewhere/post",
])
def test_includes_that_resolve_outside_the_worlds_folders_are_refused(outside, monkeypatch, uri):
    monkeypatch.delenv("GAZEBO_MODEL_PATH", raising=False)
    path = world_with(outside / "world", uri.format(elsewhere=outside / "elsewhere"))
    with pytest.raises(WorldError) as error:
        load_sdf_world(path)
    message = str(error.value)
    assert message.startswith(path) and "outside the folders a world may include from" in message
    assert "refused" in message and str(outside / "world") in message and "GAZEBO_MODEL_PATH" in message


def test_a_link_out_of_the_worlds_folder_and_a_config_pointing_out_are_refused(outside, monkeypatch):
    monkeypatch.delenv("GAZEBO_MODEL_PATH", raising=False)
    models = outside / "world" / "models"
    os.symlink(str(outside / "elsewhere" / "post"), str(models / "post"))
    with pytest.raises(WorldError, match="resolves to {}".format(outside / "elsewhere" / "post")):
        load_sdf_world(world_with(outside / "world", "model://post"))
    (models / "sneaky").mkdir()
    (models / "sneaky" / "model.config").write_text(CONFIG.format("../../../elsewhere/post/model.sdf"))
    with pytest.raises(WorldError, match="outside the folders"):
        load_sdf_world(world_with(outside / "world", "model://sneaky"))


def test_includes_inside_the_world_folder_and_gazebo_model_path_load(outside, monkeypatch):
    models = outside / "world" / "models" / "post"
    models.mkdir(parents=True)
    (models / "model.sdf").write_text(MODEL)
    (models / "model.config").write_text(CONFIG.format("model.sdf"))
    assert len(load_sdf_world(world_with(outside / "world", "model://post")).primitives) == 1
    assert len(load_sdf_world(world_with(outside / "world", "models/post/model.sdf")).primitives) == 1
    monkeypatch.setenv("GAZEBO_MODEL_PATH", str(outside / "elsewhere"))     # the user's own choice
    world = load_sdf_world(world_with(outside / "world", "file://{}/post".format(outside / "elsewhere")))
    assert [p.name for p in world.primitives] == ["post/l/c"]


@FUZZ
@given(st.lists(st.sampled_from(["..", ".", "world", "elsewhere", "post", "models", "model.sdf"]), min_size=1,
                max_size=6), st.sampled_from(["", "file://", "model://"]))
def test_no_include_reads_a_model_outside_the_worlds_folder(outside, monkeypatch, parts, scheme):
    monkeypatch.delenv("GAZEBO_MODEL_PATH", raising=False)
    uri = scheme + "/".join(parts)
    try:
        world = load_sdf_world(world_with(outside / "world", uri))
    except WorldError:
        return
    assert not world.primitives or all(p.name != "post/l/c" for p in world.primitives)


def test_sdf_files_and_nesting_are_bounded(tmp_path, monkeypatch):
    body = "".join("<model name='m{}'>".format(i) for i in range(20)) + (
        "<link name='l'><collision name='c'><geometry><box><size>1 1 1</size></box></geometry></collision>"
        "</link>") + "</model>" * 20
    deep = tmp_path / "deep.world"
    deep.write_text("<sdf version='1.6'><world name='w'>" + body + "</world></sdf>")
    with pytest.raises(WorldError, match="models nested more than 16 deep"):
        load_sdf_world(str(deep))
    boxes = "".join("<model name='b{}'><static>true</static><link name='l'><collision name='c'><geometry><box>"
                    "<size>1 1 1</size></box></geometry></collision></link></model>".format(i) for i in range(5))
    many = tmp_path / "many.world"
    many.write_text("<sdf version='1.6'><world name='w'>" + boxes + "</world></sdf>")
    assert len(load_sdf_world(str(many)).primitives) == 5
    monkeypatch.setattr(sdf, "MAX_STATIC_SHAPES", 3)
    with pytest.raises(WorldError, match="many.world: world 'w' > model 'b3' > link 'l' > collision 'c': the world "
                                         "has more than 3 collision shapes"):
        load_sdf_world(str(many))
    monkeypatch.setattr(sdf, "MAX_SDF_BYTES", 100)
    with pytest.raises(WorldError, match=r"many.world: \d[\d,]* bytes, more than the 100 an SDF file may have"):
        load_sdf_world(str(many))
    fifo = tmp_path / "pipe.world"
    os.mkfifo(str(fifo))                  # never opened: it would block the loader
    with pytest.raises(WorldError, match="pipe.world: not a regular file"):
        load_sdf_world(str(fifo))
