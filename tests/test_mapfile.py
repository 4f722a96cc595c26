"""Unit tests of ndt2d_mapping.mapfile: save → load round trips of every cell_update,
malformed and truncated files, incompatible continuation, atomic writes.  No ROS master
needed."""
from __future__ import annotations

import math
import os

import numpy as np
import pytest
import yaml

import ndt2d_mapping.mapfile as mapfile
from ndt2d_mapping.errors import MapFileError
from ndt2d_mapping.mapfile import load_map, save_map
from ndt2d_mapping.frontend import FrontEndConfig
from ndt2d_mapping.presets import Settings
from ndt2d_mapping.ndt import NDTConfig, NDTGrid

MODES = {"exact": "pca", "thesis": "least_squares", "window": "pca"}


def config_for(mode, **ndt) -> Settings:
    ndt.setdefault("split_mixed_cells", False)
    return Settings(backend="known_poses", preset="test_" + mode,
                    cells=NDTConfig(cell_update=mode, line_fit=MODES[mode], window_size=3, **ndt)).validate()


def wall_batch(rng, n=120):
    """Noisy points along two walls crossing negative and positive cells."""
    t = rng.uniform(-1.2, 1.2, n)
    a = np.column_stack([t, 0.4 * t - 0.3 + rng.normal(0, 0.02, n)])
    b = np.column_stack([-0.7 + rng.normal(0, 0.02, n // 2), rng.uniform(-1.0, 1.4, n // 2)])
    return np.vstack([a, b])


def feed(grid, batches):
    for batch in batches:
        grid.add_points(batch)
        grid.update()


def assert_same_parameters(a: NDTGrid, b: NDTGrid, atol=1e-12):
    pa, pb = a.parameters(), b.parameters()
    oa, ob = np.lexsort(pa.index.T[::-1]), np.lexsort(pb.index.T[::-1])
    np.testing.assert_array_equal(pa.index[oa], pb.index[ob])
    np.testing.assert_array_equal(pa.n[oa], pb.n[ob])
    for name in ("mean", "sigma", "beta", "covariance"):
        np.testing.assert_allclose(getattr(pa, name)[oa], getattr(pb, name)[ob], atol=atol, rtol=0, err_msg=name)
    assert len(a) == len(b)


def saved_map(tmp_path, mode, seed=1, batches=4, name="map.yaml"):
    rng = np.random.default_rng(seed)
    config = config_for(mode)
    grid = NDTGrid(config.cells)
    data = [wall_batch(rng) for _ in range(batches)]
    feed(grid, data)
    grid.add_points(wall_batch(rng, 9))   # some points left pending in thesis/window cells
    path = str(tmp_path / name)
    size = save_map(path, grid, config, frame_id="map", statistics={"cells": len(grid), "scans_used": batches})
    assert size == os.path.getsize(path)
    return path, grid, config, rng


# ---------------------------------------------------------------- round trips
@pytest.mark.parametrize("mode", ["exact", "thesis", "window"])
def test_round_trip_keeps_every_parameter(tmp_path, mode):
    path, grid, config, rng = saved_map(tmp_path, mode)
    loaded = load_map(path)
    assert loaded.config == config
    assert loaded.frame_id == "map"
    assert loaded.statistics == {"cells": len(grid), "scans_used": 4}
    assert_same_parameters(grid, loaded.grid)
    if mode != "exact":
        state, back = grid.state(), loaded.grid.state()
        assert len(state["pending"]) > 0
        np.testing.assert_array_equal(state["pending"], back["pending"])
        np.testing.assert_array_equal(state["index"][state["pending_slot"]], back["index"][back["pending_slot"]])
        np.testing.assert_array_equal(state["fits"], back["fits"])
    # Continuing both the original and the loaded grid with MORE points gives the same map.
    more = [wall_batch(rng) for _ in range(4)]
    feed(grid, more)
    feed(loaded.grid, more)
    assert_same_parameters(grid, loaded.grid)


def test_exact_round_trip_then_more_points_equals_numpy(tmp_path):
    rng = np.random.default_rng(2)
    config = config_for("exact")
    first, second = rng.uniform(-1.0, 1.0, (800, 2)), rng.uniform(-1.0, 1.0, (800, 2))
    grid = NDTGrid(config.cells)
    grid.add_points(first)
    path = str(tmp_path / "exact.yaml")
    save_map(path, grid, config)
    loaded = load_map(path).grid
    loaded.add_points(second)
    # The restored running sums continue exactly: compare with numpy on all 1600 points.
    everything = np.vstack([first, second])
    cells = loaded.parameters()
    for i, (ix, iy) in enumerate(cells.index):
        inside = (np.floor(everything[:, 0] / 0.5) == ix) & (np.floor(everything[:, 1] / 0.5) == iy)
        pts = everything[inside]
        assert cells.n[i] == len(pts)
        np.testing.assert_allclose(cells.mean[i], pts.mean(axis=0), atol=1e-12, rtol=0)
        np.testing.assert_allclose(cells.covariance[i], np.cov(pts.T), atol=1e-12, rtol=0)


@pytest.mark.parametrize("mode", ["exact", "thesis", "window"])
def test_numbers_without_a_decimal_point_round_trip(tmp_path, mode):
    # repr(1e-05) is '1e-05', which YAML 1.1 (PyYAML) reads as a string, not a number.
    config = config_for(mode, min_points=2)
    grid = NDTGrid(config.cells)
    grid.add_points(np.array([[1e-05, 0.3], [1e-05, 0.3]]))      # μ = 2e-05 / 2 = 1e-05 exactly
    grid.update()
    grid.add_points(np.array([[0.75, 1e-05], [-2e-05, 0.1]]))   # cells (1, 0), (−1, 0); pending in thesis / window
    path = str(tmp_path / "small.yaml")
    save_map(path, grid, config)
    loaded = load_map(path)
    assert_same_parameters(grid, loaded.grid, atol=0.0)
    np.testing.assert_array_equal(loaded.grid.parameters().mean, [[1e-05, 0.3]])
    assert len(loaded.grid) == 3
    if mode != "exact":
        pending = loaded.grid.state()["pending"]
        assert sorted(map(tuple, pending.tolist())) == [(-2e-05, 0.1), (0.75, 1e-05)]


def test_straight_walls_with_singular_covariance_load(tmp_path):
    # Perfectly collinear points (a noise-free axis-aligned wall): the covariance is
    # singular and its computed determinant a rounding error of either sign.
    rng = np.random.default_rng(3)
    config = config_for("exact")
    path = str(tmp_path / "wall.yaml")
    for _ in range(30):
        grid = NDTGrid(config.cells)
        y = rng.uniform(0.0, 0.5)
        grid.add_points(np.column_stack([rng.uniform(0.01, 0.49, 20), np.full(20, y)]))
        grid.add_points(np.column_stack([np.full(20, y + 1.0), rng.uniform(0.01, 0.49, 20)]))
        save_map(path, grid, config)
        assert_same_parameters(grid, load_map(path).grid)


@pytest.mark.parametrize("mode", ["exact", "thesis", "window"])
def test_empty_map_round_trip(tmp_path, mode):
    config = config_for(mode)
    path = str(tmp_path / "empty.yaml")
    save_map(path, NDTGrid(config.cells), config)
    loaded = load_map(path)
    assert len(loaded.grid) == 0 and len(loaded.grid.parameters()) == 0
    loaded.grid.add_points(np.array([[0.1, 0.1]] * 6))
    loaded.grid.update()
    assert len(loaded.grid.parameters()) == 1


# ---------------------------------------------------------------- malformed files
def rewrite(path, change):
    with open(path) as stream:
        doc = yaml.safe_load(stream)
    change(doc)
    with open(path, "w") as stream:
        yaml.safe_dump(doc, stream, sort_keys=False, default_flow_style=None)


def set_item(key, value):
    def change(doc):
        doc[key] = value
    return change


def set_cell(row, column, value):
    def change(doc):
        doc["cells"][row][column] = value
    return change


def drop(key):
    return lambda doc: doc.pop(key)


def shorten_row(doc):
    doc["cells"][0] = doc["cells"][0][:-1]


def non_psd(doc):
    # Columns ix iy n mean_x mean_y cov_xx cov_xy cov_yy: |cov_xy| > √(cov_xx·cov_yy).
    row = doc["cells"][0]
    row[6] = 2.0 * math.sqrt(row[5] * row[7]) + 0.01


def mean_outside(doc):
    row = doc["cells"][0]
    row[3] = (row[0] + 2) * 0.5        # two cells to the right of cell ix


def duplicate_cell(doc):
    doc["cells"][1] = list(doc["cells"][0])


EXACT_DEFECTS = [
    (set_item("format", "some_other_map"), ["format"]),
    (set_item("version", 3), ["version 3"]),
    (drop("version"), ["version"]),
    (drop("cells"), ["missing 'cells'"]),
    (set_item("cells", {"a": 1}), ["'cells' must be a list"]),
    (shorten_row, ["cells row 1", "8 numbers"]),
    (set_cell(1, 3, "abc"), ["cells row 2", "'abc' is not a finite number"]),
    (set_cell(0, 4, float("nan")), ["cells row 1", "not a finite number"]),
    (set_cell(0, 2, -3), ["cells row 1", "n must be a positive integer"]),
    (set_cell(0, 2, 2.5), ["cells row 1", "n must be a positive integer"]),
    (set_cell(0, 0, 1.5), ["integers"]),
    (non_psd, ["cells row 1", "positive semi-definite"]),
    (mean_outside, ["cells row 1", "outside cell"]),
    (duplicate_cell, ["duplicate"]),
    (set_item("columns", ["ix", "iy", "n"]), ["columns"]),
    (set_item("cell_size", 0.25), ["cell_size"]),
    (set_item("config", {"cell_size": "red"}), ["bad 'config'", "cell_size"]),
    (set_item("config", {"line_fit": "ransac"}), ["bad 'config'", "line_fit"]),
    (set_item("rows", [1, 2]), ["'rows'"]),
]


@pytest.mark.parametrize("change, words", EXACT_DEFECTS)
def test_malformed_exact_files_refused(tmp_path, change, words):
    path, _, _, _ = saved_map(tmp_path, "exact")
    rewrite(path, change)
    before = open(path, "rb").read()
    with pytest.raises(MapFileError) as info:
        load_map(path)
    message = str(info.value)
    assert path in message
    for word in words:
        assert word in message
    assert open(path, "rb").read() == before       # loading never writes


def test_a_config_key_of_another_version_is_left_out(tmp_path):
    """A map written by a newer version (a config key this one does not know) loads with
    the rest of its configuration."""
    path, _, _, _ = saved_map(tmp_path, "exact")
    original = load_map(path).config
    rewrite(path, lambda doc: doc["config"].update(colour="red"))
    assert load_map(path).config == original


def unknown_pending_cell(doc):
    doc["pending"][0][0:2] = [999, 999]


def negative_sigma(doc):
    doc["cells"][0][6] = -0.1


def bad_history_slot(doc):
    doc["history"][0][2] = 7


@pytest.mark.parametrize("mode, change, words", [
    ("thesis", unknown_pending_cell, ["pending row 1", "(999, 999)"]),
    ("thesis", negative_sigma, ["sigma is negative"]),
    ("thesis", set_cell(0, 3, -1), ["cells row 1", "fits must be a non-negative integer"]),
    ("window", set_cell(1, 3, 1.5), ["cells row 2", "fits must be a non-negative integer"]),
    ("window", bad_history_slot, ["history slot"]),
    ("window", set_item("columns", mapfile.COLUMNS["exact"]), ["columns"]),
])
def test_malformed_thesis_and_window_files_refused(tmp_path, mode, change, words):
    path, _, _, _ = saved_map(tmp_path, mode)
    rewrite(path, change)
    with pytest.raises(MapFileError) as info:
        load_map(path)
    assert path in str(info.value)
    for word in words:
        assert word in str(info.value)


def test_unreadable_files_refused(tmp_path):
    missing = str(tmp_path / "nothing.yaml")
    with pytest.raises(MapFileError, match="no such map file"):
        load_map(missing)
    garbage = tmp_path / "garbage.yaml"
    garbage.write_bytes(b"\xff\xfe\x00binary")
    with pytest.raises(MapFileError, match="not a valid YAML") as info:
        load_map(str(garbage))
    assert str(garbage) in str(info.value)
    listing = tmp_path / "list.yaml"
    listing.write_text("- 1\n- 2\n")
    with pytest.raises(MapFileError, match="not an ndt2d_mapping map"):
        load_map(str(listing))


@pytest.mark.parametrize("mode", ["exact", "thesis", "window"])
def test_truncated_file_is_refused_or_complete(tmp_path, mode):
    """Cut the file anywhere: loading either refuses it or gives the whole map."""
    path, grid, _, _ = saved_map(tmp_path, mode, batches=1)
    text = open(path).read()
    ends = [i + 1 for i, ch in enumerate(text) if ch == "\n"]
    cuts = sorted(set(ends[:-1]) | set(range(1, len(text) - 1, 23)))
    cut_path = str(tmp_path / "cut.yaml")
    accepted = 0
    for cut in cuts:
        with open(cut_path, "w") as stream:
            stream.write(text[:cut])
        try:
            loaded = load_map(cut_path)
        except MapFileError as error:
            assert cut_path in str(error)
            continue
        accepted += 1
        # Accepted only when nothing was lost (e.g. cut after the last row's bracket).
        assert_same_parameters(grid, loaded.grid, atol=0.0)
        state, back = grid.state(), loaded.grid.state()
        for key in state:
            np.testing.assert_array_equal(state[key], back[key], err_msg=key)
    assert accepted < len(cuts) // 10
    # A cut at a line boundary inside the cells is named as a truncation.
    lines = text.splitlines(keepends=True)
    first_row = next(i for i, line in enumerate(lines) if line.startswith("cells:")) + 1
    with open(cut_path, "w") as stream:
        stream.write("".join(lines[:first_row + 2]))
    with pytest.raises(MapFileError, match="truncated"):
        load_map(cut_path)


# ---------------------------------------------------------------- continuing a map
def test_continuing_with_an_incompatible_config_refused(tmp_path):
    path, _, config, _ = saved_map(tmp_path, "exact")
    with pytest.raises(MapFileError) as info:
        load_map(path, expect=Settings(cells=NDTConfig(cell_size=0.25)))
    assert "cell_size" in str(info.value) and path in str(info.value)
    with pytest.raises(MapFileError) as info:
        load_map(path, expect=Settings(backend="known_poses", cells=NDTConfig(cell_update="thesis", line_fit="pca",
                                                                              split_mixed_cells=False)))
    assert "cell_update" in str(info.value) and "cannot be continued" in str(info.value)
    # Another line fit or gating does not change the stored state: accepted.
    other = Settings(cells=NDTConfig(line_fit="least_squares"), frontend=FrontEndConfig(gating="no_rotation"))
    assert len(load_map(path, expect=other).grid) > 0


# ---------------------------------------------------------------- atomic writes
def test_failed_state_leaves_the_old_file(tmp_path):
    path, grid, config, _ = saved_map(tmp_path, "exact")
    before = open(path, "rb").read()

    def broken():
        raise RuntimeError("state exploded")

    grid.state = broken
    with pytest.raises(RuntimeError):
        save_map(path, grid, config)
    assert open(path, "rb").read() == before
    assert sorted(os.listdir(tmp_path)) == ["map.yaml"]


@pytest.mark.parametrize("target", ["fsync", "replace"])
def test_failed_write_leaves_the_old_file_and_no_temporary(tmp_path, monkeypatch, target):
    path, grid, config, rng = saved_map(tmp_path, "thesis")
    before = open(path, "rb").read()
    grid.add_points(wall_batch(rng))
    grid.update()
    seen = []

    def fail(*args):
        seen.append(os.listdir(tmp_path))   # the temporary file exists at this point
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(mapfile.os, target, fail)
    with pytest.raises(OSError):
        save_map(path, grid, config)
    monkeypatch.undo()
    assert seen and len(seen[0]) == 2 and any(name.endswith(".tmp") for name in seen[0])
    assert open(path, "rb").read() == before
    assert sorted(os.listdir(tmp_path)) == ["map.yaml"]
    # The next save works and replaces the file.
    save_map(path, grid, config)
    assert open(path, "rb").read() != before
    assert_same_parameters(grid, load_map(path).grid)
    assert sorted(os.listdir(tmp_path)) == ["map.yaml"]
