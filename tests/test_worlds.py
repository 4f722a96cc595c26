"""The SDF world loader, map-image worlds, the shipped worlds (no ROS master)."""
import math
import os
import textwrap

import numpy as np
import pytest

from ndt2d_mapping.errors import ConfigError, WorldError
from ndt2d_mapping.sim.map_image import map_image_world, occupied_rectangles, read_map_yaml
from ndt2d_mapping.sim.sdf import load_sdf_world
from ndt2d_mapping.sim.world import BOX, CYLINDER, PLANE
from ndt2d_mapping.sim.worlds import resolve_world, shipped_worlds


def write(path, text):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as stream:
        stream.write(textwrap.dedent(text))
    return path


MODEL = """\
    <?xml version="1.0"?>
    <sdf version="1.6">
      <model name="post">
        <pose>5 5 5 0 0 0</pose>
        <link name="base">
          <pose>1 0 0 0 0 0</pose>
          <collision name="leg">
            <pose>0 0 0.5 0 0 0</pose>
            <geometry><cylinder><radius>0.1</radius><length>1.0</length></cylinder></geometry>
          </collision>
        </link>
      </model>
    </sdf>
"""
CONFIG = """\
    <?xml version="1.0"?>
    <model><name>post</name><version>1.0</version><sdf version="1.6">model.sdf</sdf></model>
"""


@pytest.fixture
def world_dir(tmp_path):
    write(str(tmp_path / "models/post/model.sdf"), MODEL)
    write(str(tmp_path / "models/post/model.config"), CONFIG)
    return tmp_path


def test_nested_poses_compose_model_link_collision(world_dir):
    path = write(str(world_dir / "nested.world"), """\
        <sdf version="1.6"><world name="w">
          <model name="outer">
            <static>true</static>
            <pose>10 0 0 0 0 1.5707963267948966</pose>
            <link name="l"><pose>2 0 0 0 0 0</pose>
              <collision name="c"><pose>1 0 0.5 0 0 0</pose>
                <geometry><box><size>1 2 1</size></box></geometry></collision>
            </link>
            <model name="inner"><pose>0 3 0 0 0 0</pose>
              <link name="l2"><collision name="c2"><pose>0 0 0.3 0 0 0</pose>
                <geometry><sphere><radius>0.25</radius></sphere></geometry></collision></link>
            </model>
          </model>
        </world></sdf>""")
    world = load_sdf_world(path)
    box, sphere = world.primitives
    # outer at (10, 0) turned 90 deg: its x axis points along world +y.
    # link at +2 along it -> (10, 2); collision +1 further -> (10, 3), z 0.5.
    np.testing.assert_allclose(box.pose[:3, 3], [10, 3, 0.5], atol=1e-12)
    np.testing.assert_allclose(box.pose[:3, 0], [0, 1, 0], atol=1e-12)
    # inner model at +3 along the outer model's y axis (world -x): (7, 0).
    np.testing.assert_allclose(sphere.pose[:3, 3], [7, 0, 0.3], atol=1e-12)
    assert box.static and sphere.static  # nested models inherit <static>
    footprint = world.footprint(0.2)
    assert len(footprint.polygons) == 1 and len(footprint.circles) == 1
    # The sphere (r 0.25 at z 0.3) cut at z 0.2: radius sqrt(0.25^2 - 0.1^2).
    np.testing.assert_allclose(footprint.circles[0], [7, 0, math.sqrt(0.25 ** 2 - 0.1 ** 2)], atol=1e-12)
    # The 1 x 2 box turned 90 deg covers x 9..11, y 2.5..3.5.
    np.testing.assert_allclose(sorted(footprint.polygons[0][:, 0]), [9, 9, 11, 11], atol=1e-9)
    np.testing.assert_allclose(sorted(footprint.polygons[0][:, 1]), [2.5, 2.5, 3.5, 3.5], atol=1e-9)


def test_include_pose_replaces_the_models_own_pose_and_static_applies(world_dir):
    path = write(str(world_dir / "inc.world"), """\
        <sdf version="1.6"><world name="w">
          <include><uri>model://ground_plane</uri></include>
          <include><uri>model://post</uri><name>post_a</name><pose>1 2 0 0 0 0</pose><static>true</static></include>
          <include><uri>model://post</uri><name>post_b</name></include>
        </world></sdf>""")
    world = load_sdf_world(path)
    posts = [p for p in world.primitives if p.kind == CYLINDER]
    planes = [p for p in world.primitives if p.kind == PLANE]
    assert len(planes) == 1 and len(posts) == 2
    a = next(p for p in posts if p.name.startswith("post_a"))
    b = next(p for p in posts if p.name.startswith("post_b"))
    # Include pose (1, 2, 0) replaces the model's (5, 5, 5); the link adds +1 in x.
    np.testing.assert_allclose(a.pose[:3, 3], [2, 2, 0.5], atol=1e-12)
    # Without an include pose the model's own pose holds.
    np.testing.assert_allclose(b.pose[:3, 3], [6, 5, 5.5], atol=1e-12)
    assert a.static and not b.static
    assert world.static_primitives() == [p for p in world.primitives if p.static]


@pytest.mark.parametrize("body, message", [
    ("<model name='m'><link name='l'><collision name='c'><geometry><box><size>1 2</size></box></geometry>"
     "</collision></link></model>", "model 'm' > link 'l' > collision 'c': <size> needs 3 numbers"),
    ("<model name='m'><pose>1 2 x 0 0 0</pose><link name='l'/></model>", "model 'm': <pose> must hold numbers"),
    ("<model name='m'><link name='l'><collision name='c'><geometry><box><size>1 -1 1</size></box></geometry>"
     "</collision></link></model>", "<box><size> must be positive"),
    ("<include><uri>model://nowhere</uri></include>", "cannot find 'model://nowhere'"),
    ("<model name='m'><link name='l'><collision name='c'><geometry><cone/></geometry></collision></link></model>",
     "unknown geometry <cone>"),
    ("<model name='m'><static>maybe</static><link name='l'/></model>", "<static> must be true or false"),
])
def test_malformed_worlds_name_the_file_and_the_element(world_dir, body, message):
    path = write(str(world_dir / "bad.world"), "<sdf version='1.6'><world name='w'>" + body
                 + "<model name='ok'><link name='l'><collision name='c'><geometry><sphere><radius>1</radius>"
                   "</sphere></geometry></collision></link></model></world></sdf>")
    with pytest.raises(WorldError) as error:
        load_sdf_world(path)
    assert str(path) in str(error.value) and message in str(error.value)


def test_broken_xml_reports_the_line(world_dir):
    path = write(str(world_dir / "broken.world"), "<sdf>\n<world name='w'>\n<model name='m'>\n</world></sdf>")
    with pytest.raises(WorldError, match=r"broken.world: not valid XML: .*line 4"):
        load_sdf_world(path)


def test_meshes_are_skipped_with_a_warning(world_dir):
    path = write(str(world_dir / "mesh.world"), """\
        <sdf version="1.6"><world name="w"><model name="m"><static>true</static><link name="l">
          <collision name="c"><geometry><mesh><uri>x.dae</uri></mesh></geometry></collision>
          <collision name="d"><geometry><box><size>1 1 1</size></box></geometry></collision>
        </link></model></world></sdf>""")
    world = load_sdf_world(path)
    assert [p.kind for p in world.primitives] == [BOX]
    assert len(world.warnings) == 1 and "<mesh>" in world.warnings[0] and "collision 'c'" in world.warnings[0]


def test_unknown_world_name_lists_the_shipped_worlds():
    with pytest.raises(ConfigError) as error:
        resolve_world("atlantis")
    for name in shipped_worlds():
        assert name in str(error.value)


@pytest.mark.parametrize("name", ["obstacles", "rooms", "willow_garage"])
def test_shipped_worlds_load_and_spawn_in_free_space(name):
    world, spawn = resolve_world(name)
    footprint = world.footprint(0.2)
    assert footprint.distance(np.array([spawn[:2]]))[0] >= 0.5
    xmin, ymin, xmax, ymax = footprint.bounds()
    size = {"obstacles": (10, 10), "rooms": (12, 5), "willow_garage": (45, 50)}[name]
    assert xmax - xmin >= size[0] and ymax - ymin >= size[1]


def pgm(path, pixels):
    with open(path, "wb") as stream:
        stream.write("P5\n{} {}\n255\n".format(pixels.shape[1], pixels.shape[0]).encode())
        stream.write(pixels.astype(np.uint8).tobytes())


def test_map_image_world_extrudes_exactly_the_occupied_pixels(tmp_path):
    rng = np.random.default_rng(3)
    image = np.full((40, 60), 254, dtype=np.uint8)
    image[rng.random((40, 60)) < 0.2] = 0          # occupied
    image[5:8, 10:30] = 0                           # a wall
    image[20:22, 40:50] = 205                       # unknown stays free of walls
    pgm(str(tmp_path / "m.pgm"), image)
    write(str(tmp_path / "m.yaml"), "image: m.pgm\nresolution: 0.1\norigin: [-2.0, 1.0, 0.0]\n"
                                     "negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n")
    world = map_image_world(str(tmp_path / "m.yaml"), wall_height=0.8)
    boxes = [p for p in world.primitives if p.kind == BOX]
    assert len(boxes) < (image == 0).sum()          # merged into rectangles
    # Rasterise the boxes back: pixel (row, col) centre is x = -2 + (col + 0.5) 0.1,
    # y = 1 + (40 - row - 0.5) 0.1.
    covered = np.zeros(image.shape, dtype=int)
    for b in boxes:
        cx, cy = b.pose[0, 3], b.pose[1, 3]
        sx, sy, sz = b.size
        assert sz == 0.8 and b.pose[2, 3] == pytest.approx(0.4)
        col0 = int(round((cx - sx / 2 + 2.0) / 0.1))
        col1 = int(round((cx + sx / 2 + 2.0) / 0.1))
        row1 = 40 - int(round((cy - sy / 2 - 1.0) / 0.1))
        row0 = 40 - int(round((cy + sy / 2 - 1.0) / 0.1))
        covered[row0:row1, col0:col1] += 1
    np.testing.assert_array_equal(covered, (image == 0).astype(int))   # each occupied pixel exactly once


def test_map_image_negate_and_errors(tmp_path):
    image = np.zeros((4, 4), dtype=np.uint8)
    image[1, 2] = 255
    pgm(str(tmp_path / "n.pgm"), image)
    write(str(tmp_path / "n.yaml"), "image: n.pgm\nresolution: 0.5\norigin: [0, 0, 0]\nnegate: 1\n")
    occupied = read_map_yaml(str(tmp_path / "n.yaml")).occupied
    assert occupied.sum() == 1 and occupied[1, 2]
    write(str(tmp_path / "bad.yaml"), "image: missing.pgm\nresolution: 0.5\norigin: [0, 0, 0]\n")
    with pytest.raises(WorldError, match="missing.pgm"):
        read_map_yaml(str(tmp_path / "bad.yaml"))
    write(str(tmp_path / "bad2.yaml"), "image: n.pgm\nresolution: -1\norigin: [0, 0, 0]\n")
    with pytest.raises(WorldError, match="resolution must be positive"):
        read_map_yaml(str(tmp_path / "bad2.yaml"))


def test_occupied_rectangles_cover_a_pattern_once():
    pattern = np.array([[1, 1, 0, 1], [1, 1, 0, 1], [0, 1, 1, 1]], dtype=bool)
    cover = np.zeros(pattern.shape, dtype=int)
    for r0, c0, r1, c1 in occupied_rectangles(pattern):
        cover[r0:r1, c0:c1] += 1
    np.testing.assert_array_equal(cover, pattern.astype(int))
