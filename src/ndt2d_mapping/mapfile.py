"""NDT map files: versioned, human-readable YAML, written atomically.

Format ``ndt2d_map`` version 2 (documented in the README, "Map file format"; version-1
files, which have no keyframes, still load)::

    format: ndt2d_map
    version: 2
    frame_id: odom
    cell_size: 0.5
    config: {...}          # the Settings the map was built with (a preset's keys)
    statistics: {...}      # cells, points, scans used and skipped (informative)
    columns: [ix, iy, n, ...]
    rows: {cells: 2, ...}  # rows of each table below (optional; detects a truncated file)
    cells:                 # one row per cell, in the order of `columns`
    - [ix, iy, n, ...]

Columns by ``config.cells.cell_update``:

* ``exact``: ix iy n mean_x mean_y cov_xx cov_xy cov_yy - the exact mean and the
  sample covariance (n − 1 in the denominator; zeros when n = 1) of every point seen,
  from which the running sums are restored exactly;
* ``thesis``: ix iy n fits mean_x mean_y sigma_along sigma_across beta, plus
  ``pending: [[ix, iy, x, y], ...]`` (points not yet fitted);
* ``exact`` with ``split_mixed_cells`` (the default preset) adds ``quarters``: the
  running sums of each cell's four quarters, which decide whether it is mixed (drawn as
  its quarters), as base64 strings of little-endian records, one record per row of
  ``cells`` in order (up to 4,096 a string): n of quarters 0-3 (uint32), then for each
  quarter its mean_x, mean_y relative to the cell's corner and its cov_xx, cov_xy,
  cov_yy about that mean (n in the denominator) (float32).  A file without them loads;
  its cells then stay whole;
* every mode may end with ``trajectory: [[x, y, yaw], ...]``, the laser's path while
  mapping (every 5 cm), which ``evaluate_map`` uses to know what the laser could see;
* ``window``: as thesis, plus ``history: [[ix, iy, slot, mean_x, mean_y, sigma_along,
  sigma_across, beta], ...]`` (the last window_size fits).

Maps built with SLAM (version 2) also hold what continuing them needs: ``map_to_odom``
(the correction when saved), ``keyframes`` (stamp, pose, odometry pose, travel, point
count), ``keyframe_points`` (each keyframe's points in its own frame: base64 of
little-endian float32 x, y pairs) and the pose graph's ``edges`` (i, j, the relative
pose, its covariance's upper triangle, loop 0/1).

Every write goes through :mod:`ndt2d_mapping.safe_write`: a temporary file in the same
folder, loaded back with :func:`load_map` before it is renamed over the target, and
never over a better file (:func:`refuse_replacing_map`: an empty map does not replace
one with cells, nor any file that is not a map of this format).  A crash never leaves
a half-written map; a refused save raises :class:`~ndt2d_mapping.errors.WriteRefused`
and leaves the target as it was.

Loading reads the file under limits before parsing anything (size, nesting, no
aliases, standard tags only: :func:`ndt2d_mapping.validation.safe_yaml_load`), checks
everything and raises :class:`MapFileError` naming the file (and row) at fault; it
never writes.
"""
from __future__ import annotations

import base64
import datetime
import math
import os
import re
import secrets
from dataclasses import dataclass, field
from typing import Any, Dict, Optional

import numpy as np
import yaml

from .errors import ConfigError, MapFileError, UntrustedFileError
from . import se2
from .presets import Settings, settings_as_dict, settings_from_dict
from .ndt import NDTGrid
from .safe_write import write_checked
from .validation import (MAX_CELLS, MAX_FILE_TRAJECTORY_ROWS, MAX_FRAME_ID_LENGTH, MAX_KEYFRAMES, MAX_MAP_BLOB_BYTES,
                         MAX_MAP_FILE_BYTES, MAX_YAW, covariance_problem, safe_yaml_load, shorten)

FORMAT = "ndt2d_map"
VERSION = 2              # 2: maps built with SLAM also hold their keyframes and pose graph
READABLE_VERSIONS = (1, 2)
COLUMNS = {
    "exact": ["ix", "iy", "n", "mean_x", "mean_y", "cov_xx", "cov_xy", "cov_yy"],
    "thesis": ["ix", "iy", "n", "fits", "mean_x", "mean_y", "sigma_along", "sigma_across", "beta"],
    "window": ["ix", "iy", "n", "fits", "mean_x", "mean_y", "sigma_along", "sigma_across", "beta"],
}
HISTORY_COLUMNS = ["ix", "iy", "slot", "mean_x", "mean_y", "sigma_along", "sigma_across", "beta"]
PENDING_COLUMNS = ["ix", "iy", "x", "y"]
TRAJECTORY_COLUMNS = ["x", "y", "yaw"]
KEYFRAME_COLUMNS = ["stamp", "x", "y", "yaw", "odom_known", "odom_x", "odom_y", "odom_yaw", "travel", "points"]
EDGE_COLUMNS = ["i", "j", "x", "y", "yaw", "cov_xx", "cov_xy", "cov_x_yaw", "cov_yy", "cov_y_yaw", "cov_yaw_yaw", "loop"]
MAX_KEYFRAME_POINTS = 100_000
MAX_WRAPPED_YAW = math.pi + 1e-9      # rad: headings the pose graph writes (GTSAM's and se2.wrap's: -pi to pi)
MAX_CORRECTION_FACTOR = 1.0 + math.sqrt(2.0)   # |map_to_odom| per axis, in max_extents (see _slam_state)
MAX_TRAVEL = 1e9                      # m of path behind a keyframe


def new_session() -> Dict[str, str]:
    """A mapping session's identity: a random id (12 hex digits) and its start (UTC)."""
    return {"id": secrets.token_hex(6),
            "started": datetime.datetime.now(datetime.timezone.utc).replace(microsecond=0).isoformat()}


# This process's session (one data_handle node, one build_map run): every map it saves
# carries it, so that a save can tell its own earlier file from another session's.
SESSION = new_session()
_SESSION_ID = re.compile(r"^[0-9A-Za-z_-]{1,64}$")


def session_path(path: str, session: Optional[Dict[str, str]] = None) -> str:
    """``path`` with the session's id before its extension: maps/lab.yaml ->
    maps/lab.<id>.yaml (where a session writes when ``path`` holds another's map)."""
    stem, extension = os.path.splitext(path)
    return "{}.{}{}".format(stem, (session or SESSION)["id"], extension or ".yaml")


def _number(value: float) -> str:
    """Shortest text that reads back as the same float64."""
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    value = float(value)
    if value.is_integer() and abs(value) < 1e15:
        return str(int(value)) + ".0"
    text = repr(value)
    if "e" in text and "." not in text:
        # YAML 1.1 (PyYAML) reads "1e-05" as a string: its floats need a dot.
        mantissa, exponent = text.split("e")
        text = mantissa + ".0e" + exponent
    return text


def _rows(array: np.ndarray, integer_columns: int) -> str:
    lines = []
    for row in array:
        parts = [str(int(v)) for v in row[:integer_columns]] + [_number(v) for v in row[integer_columns:]]
        lines.append("- [" + ", ".join(parts) + "]")
    return "\n".join(lines) + "\n" if lines else ""


@dataclass
class LoadedMap:
    """A map read from a file: its grid, config, frame and the header's statistics."""

    grid: NDTGrid
    config: Settings
    frame_id: str
    statistics: Dict[str, Any]
    trajectory: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    slam_state: Optional[Dict[str, Any]] = None     # keyframes and pose graph (SLAM maps, version 2)
    version: int = VERSION
    source: str = ""                                # the file it was read from
    session: Optional[Dict[str, str]] = None        # the session that wrote it ({id, started}; None: older files)

    def keyframe_points(self) -> np.ndarray:
        """(P, 2) every keyframe's points at its saved pose, in the map frame (SLAM maps)."""
        state = self.slam_state
        if state is None:
            return np.zeros((0, 2))
        counts = np.asarray(state["point_counts"], dtype=np.int64)
        poses = np.repeat(np.asarray(state["poses"], dtype=float), counts, axis=0)
        return se2.transform_points(poses, np.asarray(state["points"], dtype=float))


def save_map(path: str, grid: NDTGrid, config: Settings, frame_id: str = "odom",
             statistics: Optional[Dict[str, Any]] = None, trajectory: Optional[np.ndarray] = None,
             force: bool = False, slam_state: Optional[Dict[str, Any]] = None,
             session: Optional[Dict[str, str]] = None) -> int:
    """Write ``grid`` to ``path`` atomically, checked by loading it back, and only over
    a worse file (:func:`refuse_replacing_map`, skipped with ``force``); returns the
    file's size in bytes.  Raises :class:`~ndt2d_mapping.errors.WriteRefused` (the
    target left as it was).  ``trajectory``: (P, 3) laser poses (x, y, yaw) along the
    way, kept for scoring; rows that are not finite are left out.  ``session``: the
    writer's identity (default: this process's, :data:`SESSION`)."""
    state = grid.state()
    mode = config.cells.cell_update
    header = {
        "format": FORMAT,
        "version": VERSION,
        "created": datetime.datetime.now(datetime.timezone.utc).replace(microsecond=0).isoformat(),
        "session": dict(session or SESSION),
        "frame_id": frame_id,
        "cell_size": float(config.cells.cell_size),
        "config": settings_as_dict(config),
        "statistics": dict(statistics or {}),
        "columns": COLUMNS[mode],
    }
    rows_written = {}   # rows per table, so that a truncated file is recognised on loading
    index, n = state["index"], state["n_seen"]
    if mode == "exact":
        sums = state["sums"]
        mean_rel = sums[:, 0:2] / n[:, None]
        with np.errstate(invalid="ignore", divide="ignore"):
            denominator = np.where(n > 1, n - 1, 1)[:, None]
            cov = np.column_stack([sums[:, 2] - n * mean_rel[:, 0] ** 2, sums[:, 3] - n * mean_rel[:, 0] * mean_rel[:, 1],
                                   sums[:, 4] - n * mean_rel[:, 1] ** 2]) / denominator
        cov[n <= 1] = 0.0
        mean = index * config.cells.cell_size + mean_rel
        table = np.column_stack([index, n, mean, cov])
        body = "cells:\n" + _rows(table, 3)
        rows_written["cells"] = len(table)
        if "quarters" in state:
            blobs = _quarter_blobs(state["quarters"])
            body += "quarters:\n" + "".join("- '{}'\n".format(blob) for blob in blobs)
            rows_written["quarters"] = len(blobs)
    else:
        table = np.column_stack([index, n, state["fits"], state["mean"], state["sigma"], state["beta"]])
        body = "cells:\n" + _rows(table, 4)
        pending_index = index[state["pending_slot"]] if len(state["pending_slot"]) else np.zeros((0, 2))
        body += "pending_columns: {}\npending:\n".format(_flow(PENDING_COLUMNS))
        body += _rows(np.column_stack([pending_index, state["pending"]]), 2) if len(state["pending"]) else ""
        rows_written.update(cells=len(table), pending=len(state["pending"]))
        if mode == "window":
            rows = []
            fits = state["fits"]
            for slot in range(state["history"].shape[1]):
                present = np.flatnonzero(fits > slot)
                if len(present):
                    rows.append(np.column_stack([index[present], np.full(len(present), slot), state["history"][present, slot]]))
            history = np.vstack(rows) if rows else np.zeros((0, 8))
            body += "history_columns: {}\nhistory:\n".format(_flow(HISTORY_COLUMNS)) + _rows(history, 3)
            rows_written["history"] = len(history)
    if trajectory is not None and len(trajectory):
        trajectory = np.asarray(trajectory, dtype=float).reshape(-1, 3)
        trajectory = trajectory[np.isfinite(trajectory).all(axis=1)]
        if len(trajectory) > MAX_FILE_TRAJECTORY_ROWS:       # the file keeps a thinned path (for scoring)
            step = -(-len(trajectory) // (MAX_FILE_TRAJECTORY_ROWS - 1))
            trajectory = trajectory[np.unique(np.r_[np.arange(0, len(trajectory), step), len(trajectory) - 1])]
    if trajectory is not None and len(trajectory):
        body += "trajectory_columns: {}\ntrajectory:\n".format(_flow(TRAJECTORY_COLUMNS)) + _rows(trajectory, 0)
        rows_written["trajectory"] = len(trajectory)
    if slam_state is not None:
        body += _slam_tables(slam_state, rows_written, config.cells.max_extent)
        header["map_to_odom"] = [float(v) for v in _wrapped(slam_state["map_to_odom"])]
    header["rows"] = rows_written
    text = "# NDT map of ndt2d_mapping (format: README, 'Map file format').\n"
    text += yaml.safe_dump(header, sort_keys=False, default_flow_style=None, width=100) + body
    return write_checked(path, text, check=load_map, refuse=refuse_replacing_map, force=force)


def _wrapped(poses) -> np.ndarray:
    """``poses`` (..., 3) with their headings wrapped to [-pi, pi)."""
    poses = np.array(poses, dtype=float)
    if poses.size:
        poses[..., 2] = se2.wrap(poses[..., 2])
    return poses


def _slam_tables(state: Dict[str, Any], rows_written: Dict[str, int], extent: float = math.inf) -> str:
    """The keyframes (pose, odometry pose, travel, point count; their points as base64
    little-endian float32 x, y pairs in ``keyframe_points``, one string per keyframe) and
    the pose graph's edges (covariance's upper triangle; loop 1 for a loop closure)."""
    odom = np.asarray(state["odom_poses"], dtype=float).reshape(-1, 3)
    known = np.isfinite(odom).all(axis=1)
    odom = np.where(known[:, None], odom, 0.0)
    poses = _wrapped(state["poses"])          # a rotation is the same wrapped (the loader wants it so)
    # The mapper adds keyframes within max_extent less a match's reach (backends.slam); only an
    # optimisation of a file's keyframes at the bound can move one past it: it is written at
    # the bound, so that the file always loads.  Travel likewise.
    poses[:, 0:2] = np.clip(poses[:, 0:2], -extent, extent)
    travel = np.minimum(np.asarray(state["travel"], dtype=float), MAX_TRAVEL)
    counts = np.asarray(state["point_counts"], dtype=np.int64)
    frames = np.column_stack([state["stamps"], poses, known.astype(float), odom, travel, counts])
    # An empty list is written as [] (a bare "key:" reads back as null): a SLAM map before
    # its first keyframe, or after a reset, saves and loads like any other.
    text = "keyframe_columns: {}\nkeyframes:{}\n".format(_flow(KEYFRAME_COLUMNS), "" if len(frames) else " []")
    lines = []
    for row in frames:
        lines.append("- [" + ", ".join([_number(v) for v in row[:9]] + [str(int(row[9]))]) + "]")
    text += "\n".join(lines) + ("\n" if lines else "")
    points = np.asarray(state["points"], dtype="<f4").reshape(-1, 2)
    ends = np.cumsum(counts)
    text += "keyframe_points:{}\n".format("" if len(counts) else " []") + "".join(
        "- '{}'\n".format(base64.b64encode(points[ends[k] - counts[k]:ends[k]].tobytes()).decode("ascii"))
        for k in range(len(counts)))
    edges = np.asarray(state["edges"], dtype=float).reshape(-1, 11).copy()
    edges[:, 4] = se2.wrap(edges[:, 4])
    loop = np.array([1.0 if kind == "loop" else 0.0 for kind in state["edge_kinds"]]).reshape(-1, 1)
    text += "edge_columns: {}\nedges:\n".format(_flow(EDGE_COLUMNS)) + _rows(np.hstack([edges, loop]), 2)
    rows_written.update(keyframes=len(frames), keyframe_points=len(counts), edges=len(edges))
    return text


def _slam_state(path: str, doc: Dict[str, Any], config: Settings) -> Optional[Dict[str, Any]]:
    """The keyframes and pose graph of a version-2 SLAM map (None if it has none), checked."""
    if "keyframes" not in doc:
        return None
    frames = _table(path, doc, "keyframes", KEYFRAME_COLUMNS)
    if len(frames) > MAX_KEYFRAMES:
        raise MapFileError("{}: {:,} keyframes, more than the limit of {:,}".format(path, len(frames), MAX_KEYFRAMES))
    blobs = doc.get("keyframe_points")
    if not isinstance(blobs, list) or len(blobs) != len(frames):
        raise MapFileError("{}: 'keyframe_points' must hold one string per keyframe ({})".format(path, len(frames)))
    counts = frames[:, 9]
    if (counts < 0).any() or not np.array_equal(counts, np.round(counts)) or (counts > MAX_KEYFRAME_POINTS).any():
        row = int(np.flatnonzero((counts < 0) | (counts != np.round(counts)) | (counts > MAX_KEYFRAME_POINTS))[0]) + 1
        raise MapFileError("{}: keyframes row {}: points must be a count of at most {:,}".format(
            path, row, MAX_KEYFRAME_POINTS))
    extent = config.cells.max_extent
    # Keyframe poses as the pose graph has them: within max_extent, headings wrapped; their
    # odometry poses within max_extent, headings within MAX_YAW (odometry need not wrap).
    _check_rows(path, "keyframes", (np.abs(frames[:, 1:3]) > extent).any(axis=1),
                "the keyframe lies beyond max_extent ({} m)".format(extent))
    _check_rows(path, "keyframes", np.abs(frames[:, 3]) > MAX_WRAPPED_YAW,
                "the keyframe's yaw is not within -pi to pi")
    known = frames[:, 4] > 0
    _check_rows(path, "keyframes", known & ((np.abs(frames[:, 5:7]) > extent).any(axis=1) |
                                            (np.abs(frames[:, 7]) > MAX_YAW)),
                "the keyframe's odometry pose lies beyond max_extent ({} m) or its yaw beyond {:g} rad".format(
                    extent, MAX_YAW))
    _check_rows(path, "keyframes", (frames[:, 8] < 0) | (frames[:, 8] > MAX_TRAVEL),
                "travel must be 0 to {:g} m".format(MAX_TRAVEL))
    parts = []
    for number, (blob, count) in enumerate(zip(blobs, counts.astype(np.int64))):
        if not isinstance(blob, str) or len(blob) > 4 * (8 * MAX_KEYFRAME_POINTS + 2) // 3 + 4:
            raise MapFileError("{}: keyframe_points row {}: not a base64 string of points".format(path, number + 1))
        try:
            raw = base64.b64decode(blob.encode("ascii"), validate=True)
        except (ValueError, UnicodeEncodeError):
            raise MapFileError("{}: keyframe_points row {}: not valid base64".format(path, number + 1)) from None
        if len(raw) != 8 * count:
            raise MapFileError("{}: keyframe_points row {}: {} bytes where the keyframe says {} points".format(
                path, number + 1, len(raw), count))
        points = np.frombuffer(raw, dtype="<f4").reshape(-1, 2)
        if not np.isfinite(points).all() or (np.abs(points) > extent).any():
            raise MapFileError("{}: keyframe_points row {}: points that are not finite or beyond max_extent".format(
                path, number + 1))
        parts.append(points.astype(np.float32))
    edges = _table(path, doc, "edges", EDGE_COLUMNS, required=False)
    ij = edges[:, 0:2]
    if len(edges) and (not np.array_equal(ij, np.round(ij)) or (ij < 0).any() or (ij >= len(frames)).any()
                       or (ij[:, 0] == ij[:, 1]).any()):
        raise MapFileError("{}: edges: i and j must be different keyframe numbers below {}".format(path, len(frames)))
    # An edge is the pose of one keyframe in another's frame: within max_extent, its yaw
    # wrapped (as se2.between makes it); its covariance one a pose graph can use
    # (validation.covariance_problem: what bound and why).
    _check_rows(path, "edges", (np.abs(edges[:, 2:4]) > extent).any(axis=1),
                "the relative pose lies beyond max_extent ({} m)".format(extent))
    _check_rows(path, "edges", np.abs(edges[:, 4]) > MAX_WRAPPED_YAW, "the relative yaw is not within -pi to pi")
    for number, row in enumerate(edges):
        covariance = np.zeros((3, 3))
        covariance[np.triu_indices(3)] = row[5:11]
        covariance = covariance + np.triu(covariance, 1).T
        problem = covariance_problem(covariance)
        if problem:
            raise MapFileError("{}: edges row {}: the covariance {}".format(path, number + 1, problem))
    if len(edges) and not np.isin(edges[:, 11], (0.0, 1.0)).all():
        raise MapFileError("{}: edges row {}: loop must be 0 or 1".format(
            path, int(np.flatnonzero(~np.isin(edges[:, 11], (0.0, 1.0)))[0]) + 1))
    correction = doc.get("map_to_odom", [0.0, 0.0, 0.0])
    if not (isinstance(correction, list) and len(correction) == 3 and
            all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in correction)):
        raise MapFileError("{}: 'map_to_odom' must be [x, y, yaw]".format(path))
    # map pose = map_to_odom (+) odometry pose, both poses within max_extent: the correction's
    # translation within (1 + sqrt 2) max_extent.
    if max(abs(correction[0]), abs(correction[1])) > MAX_CORRECTION_FACTOR * extent or \
            abs(correction[2]) > MAX_WRAPPED_YAW:
        raise MapFileError("{}: 'map_to_odom' {} lies beyond {:.0f} m ((1 + sqrt 2) x max_extent: what a map pose "
                           "and an odometry pose within max_extent can need) or its yaw is not within -pi to "
                           "pi".format(path, shorten(correction, 80), MAX_CORRECTION_FACTOR * extent))
    odom = np.where(frames[:, 4:5] > 0, frames[:, 5:8], np.nan)
    return {
        "stamps": frames[:, 0], "poses": frames[:, 1:4], "odom_poses": odom, "travel": frames[:, 8],
        "point_counts": counts.astype(np.int64),
        "points": np.vstack(parts) if parts else np.zeros((0, 2), np.float32),
        "edges": edges[:, 0:11], "edge_kinds": ["loop" if v else "odometry" for v in edges[:, 11]],
        "map_to_odom": np.array(correction, dtype=float),
    }


def _check_rows(path: str, table: str, bad: np.ndarray, what: str) -> None:
    """Raise MapFileError naming the first row of ``table`` where ``bad`` (R,) holds."""
    if len(bad) and bad.any():
        raise MapFileError("{}: {} row {}: {}".format(path, table, int(np.flatnonzero(bad)[0]) + 1, what))


def _head(path: str, size: int = 4096) -> bytes:
    try:
        with open(path, "rb") as stream:
            return stream.read(size)
    except OSError:
        return b""


def refuse_replacing_map(path: str, new: Optional["LoadedMap"]) -> Optional[str]:
    """Why the file at ``path`` must not be replaced by the map ``new`` (None: it may):
    it is not a regular file; it is not a map of this format (someone's other file);
    it is a map of a newer format version; or it has cells and ``new`` has none.  A
    broken map of this format (truncated, say) may be replaced by a good one."""
    if not os.path.isfile(path) or os.path.islink(path):
        return "it is not a regular file"
    try:
        old = load_map(path)
    except MapFileError:
        head = _head(path)
        if ("format: " + FORMAT).encode() not in head:
            return "it is not an {} map; give another path, remove it or force".format(FORMAT)
        for line in head.decode(errors="replace").splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "version" and value.strip().isdigit() and int(value) > VERSION:
                return "it is a map of format version {}, newer than this program's {}".format(value.strip(), VERSION)
        return None
    if len(old.grid) and new is not None and not len(new.grid):
        return "the new map is empty and the map there has {} cells; force to replace it".format(len(old.grid))
    return None


def _flow(items) -> str:
    return "[" + ", ".join(items) + "]"


def _table(path: str, doc: Dict[str, Any], key: str, columns, required: bool = True) -> np.ndarray:
    if key not in doc and required:
        raise MapFileError("{}: missing {!r}".format(path, key))
    rows = doc.get(key)
    if rows is None:   # absent (optional), or the key with no rows under it (an empty map)
        rows = []
    if not isinstance(rows, list):
        raise MapFileError("{}: {!r} must be a list of rows".format(path, key))
    counts = doc.get("rows")   # absent in files written before it was added
    if counts is not None:
        if not isinstance(counts, dict):
            raise MapFileError("{}: 'rows' must map table names to their numbers of rows".format(path))
        expected = counts.get(key)
        if expected is not None and expected != len(rows):
            raise MapFileError("{}: {!r} holds {} rows where the header says {}: the file is truncated "
                               "(or was edited without updating 'rows')".format(path, key, len(rows), expected))
    for number, row in enumerate(rows):
        if not isinstance(row, list) or len(row) != len(columns):
            raise MapFileError("{}: {} row {} must hold {} numbers ({}), got {}".format(
                path, key, number + 1, len(columns), ", ".join(columns), shorten(row, 200)))
        for value in row:
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise MapFileError("{}: {} row {}: {} is not a finite number".format(
                    path, key, number + 1, shorten(value, 60)))
    return np.array(rows, dtype=float).reshape(-1, len(columns))


def load_map(path: str, expect: Optional[Settings] = None) -> LoadedMap:
    """Read and check a map file.  With ``expect``, the map must have been built with
    the same cell_size and cell_update (else it cannot be continued)."""
    try:
        doc = safe_yaml_load(path, MAX_MAP_FILE_BYTES, max_blob_bytes=MAX_MAP_BLOB_BYTES)
    except FileNotFoundError:
        raise MapFileError("{}: no such map file".format(path)) from None
    except IsADirectoryError:
        raise MapFileError("{}: is a folder, not a map file".format(path)) from None
    except OSError as exc:
        raise MapFileError("{}: cannot read: {}".format(path, exc.strerror or exc)) from None
    except UntrustedFileError as exc:
        detail = str(exc)
        detail = detail[len(path) + 2:] if detail.startswith(path + ": ") else detail
        raise MapFileError("{}: not a valid YAML map file: {}".format(path, detail)) from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise MapFileError("{}: not an ndt2d_mapping map (expected 'format: {}')".format(path, FORMAT))
    version = doc.get("version")
    if version not in READABLE_VERSIONS or isinstance(version, bool):
        raise MapFileError("{}: map format version {} is not supported (this program reads versions {})".format(
            path, shorten(version, 40), ", ".join(str(v) for v in READABLE_VERSIONS)))
    for key in ("config", "statistics", "rows"):
        if doc.get(key) is not None and not isinstance(doc[key], dict):
            raise MapFileError("{}: {!r} must be a mapping, got {}".format(path, key, shorten(doc[key], 60)))
    session = _session_of(path, doc)
    frame_id = doc.get("frame_id", "odom")
    if not isinstance(frame_id, str) or not 0 < len(frame_id) <= MAX_FRAME_ID_LENGTH:
        raise MapFileError("{}: 'frame_id' must be a frame name, got {}".format(path, shorten(frame_id, 60)))
    try:
        config = settings_from_dict(doc.get("config") or {}, ignore_unknown=True)
    except (ConfigError, TypeError) as exc:
        raise MapFileError("{}: bad 'config': {}".format(path, shorten(str(exc), 300))) from None
    cell_size = doc.get("cell_size")
    if cell_size != config.cells.cell_size:
        raise MapFileError("{}: cell_size {} disagrees with config cell_size {!r}".format(
            path, shorten(cell_size, 40), config.cells.cell_size))
    mode = config.cells.cell_update
    if doc.get("columns") != COLUMNS[mode]:
        raise MapFileError("{}: columns {} do not fit cell_update {!r} (expected {})".format(
            path, shorten(doc.get("columns"), 200), mode, COLUMNS[mode]))
    if expect is not None:
        for name in ("cell_size", "cell_update"):
            have, want = getattr(config.cells, name), getattr(expect.cells, name)
            if have != want:
                raise MapFileError("{}: the map was built with {} {!r}; this configuration uses {!r}, so the map "
                                   "cannot be continued".format(path, name, have, want))
    table = _table(path, doc, "cells", COLUMNS[mode])
    if len(table) > MAX_CELLS:
        raise MapFileError("{}: {:,} cells, more than the limit of {:,}".format(path, len(table), MAX_CELLS))
    index = table[:, 0:2]
    if len(index) and np.abs(index).max() * config.cells.cell_size > config.cells.max_extent + config.cells.cell_size:
        row = int(np.flatnonzero(np.abs(index).max(axis=1) * config.cells.cell_size
                                 > config.cells.max_extent + config.cells.cell_size)[0]) + 1
        raise MapFileError("{}: cells row {}: the cell lies beyond max_extent ({} m)".format(
            path, row, config.cells.max_extent))
    if not np.array_equal(index, np.round(index)):
        raise MapFileError("{}: cell indices ix, iy must be integers".format(path))
    index = index.astype(np.int64)
    n = table[:, 2]
    if (n < 1).any() or not np.array_equal(n, np.round(n)):
        row = int(np.flatnonzero((n < 1) | (n != np.round(n)))[0]) + 1
        raise MapFileError("{}: cells row {}: n must be a positive integer".format(path, row))
    n = n.astype(np.int64)
    size = config.cells.cell_size
    column = {name: i for i, name in enumerate(COLUMNS[mode])}
    mean = table[:, [column["mean_x"], column["mean_y"]]]
    # Every model's mean lies in its cell: exact, the mean of the cell's points; thesis, the
    # mean of one fit's points (all in the cell); window, the average of such means (inside
    # their convex hull, the cell).  A cell not fitted yet (thesis/window, fits 0) has no
    # parameters: the mapper writes zeros there and they are never read (set to zero below).
    fitted = table[:, column["fits"]] > 0 if mode != "exact" else np.ones(len(table), dtype=bool)
    outside = fitted & _outside_cells(mean, index, size)
    if outside.any():
        row = int(np.flatnonzero(outside)[0]) + 1
        raise MapFileError("{}: cells row {}: the mean lies outside cell ({}, {})".format(path, row, *index[row - 1]))
    state: Dict[str, np.ndarray] = {"index": index, "n_seen": n}
    if mode == "exact":
        cxx, cxy, cyy = table[:, 5], table[:, 6], table[:, 7]
        # Smallest eigenvalue, with the same absolute tolerance (1e-12 m²) as the variances:
        # collinear points (a straight wall) give a singular covariance whose computed
        # determinant is a rounding error of either sign.
        smallest = (cxx + cyy) / 2.0 - np.hypot((cxx - cyy) / 2.0, cxy)
        bad = (cxx < -1e-12) | (cyy < -1e-12) | (smallest < -1e-12)
        if bad.any():
            row = int(np.flatnonzero(bad)[0]) + 1
            raise MapFileError("{}: cells row {}: the covariance is not positive semi-definite".format(path, row))
        # Points inside a cell of side s have variances of at most s² (two points at
        # opposite corners, n − 1 in the denominator): more is not a cell of this map.
        large = np.maximum(np.maximum(cxx, cyy), np.abs(cxy)) > 1.5 * size * size
        if large.any():
            row = int(np.flatnonzero(large)[0]) + 1
            raise MapFileError("{}: cells row {}: the covariance is larger than the cell".format(path, row))
        mean_rel = mean - index * size
        k = np.where(n > 1, n - 1, 0)
        state["sums"] = np.column_stack([n * mean_rel[:, 0], n * mean_rel[:, 1],
                                         k * cxx + n * mean_rel[:, 0] ** 2, k * cxy + n * mean_rel[:, 0] * mean_rel[:, 1],
                                         k * cyy + n * mean_rel[:, 1] ** 2])
        state["fits"] = np.zeros(len(n), dtype=np.int64)
        if config.cells.split_mixed_cells and doc.get("quarters") is not None:
            state["quarters"] = _quarters_from_blobs(path, doc, n, size)
    else:
        fits = table[:, 3]
        if (fits < 0).any() or not np.array_equal(fits, np.round(fits)):
            row = int(np.flatnonzero((fits < 0) | (fits != np.round(fits)))[0]) + 1
            raise MapFileError("{}: cells row {}: fits must be a non-negative integer".format(path, row))
        state["fits"] = fits.astype(np.int64)
        unfitted = ~fitted
        state["mean"] = np.where(unfitted[:, None], 0.0, mean)
        state["sigma"] = np.where(unfitted[:, None], 0.0, table[:, [6, 7]])
        state["beta"] = np.where(unfitted, 0.0, table[:, 8])
        if (state["sigma"] < 0).any():
            raise MapFileError("{}: cells row {}: a sigma is negative".format(
                path, int(np.flatnonzero((state["sigma"] < 0).any(axis=1))[0]) + 1))
        if (state["sigma"] > 1.5 * size).any():
            row = int(np.flatnonzero((state["sigma"] > 1.5 * size).any(axis=1))[0]) + 1
            raise MapFileError("{}: cells row {}: a sigma is larger than the cell".format(path, row))
        pending = _table(path, doc, "pending", PENDING_COLUMNS, required=False)
        slots = _slots(path, index, pending[:, 0:2], "pending")
        # Pending points are points of their cell (a fit of points elsewhere would put the
        # cell's mean outside it, and the next save would not read back).
        away = _outside_cells(pending[:, 2:4], index[slots], size)
        if away.any():
            row = int(np.flatnonzero(away)[0]) + 1
            raise MapFileError("{}: pending row {}: the point lies outside cell ({}, {})".format(
                path, row, *index[slots[row - 1]]))
        state["pending"], state["pending_slot"] = pending[:, 2:4], slots
        if mode == "window":
            history = _table(path, doc, "history", HISTORY_COLUMNS, required=False)
            k = config.cells.window_size
            hist = np.zeros((len(n), k, 5))
            hslots = _slots(path, index, history[:, 0:2], "history")
            position = history[:, 2]
            bad = (position < 0) | (position >= k) | (position != np.round(position))
            if bad.any():
                raise MapFileError("{}: history row {}: the history slot {} is outside 0..{}".format(
                    path, int(np.flatnonzero(bad)[0]) + 1, shorten(position[bad][0], 20), k - 1))
            position = position.astype(np.int64)
            # Each fit of the window: its mean in the cell, its sigmas within the cell's.
            bad = _outside_cells(history[:, 3:5], index[hslots], size) | (history[:, 5:7] < 0).any(axis=1) | \
                (history[:, 5:7] > 1.5 * size).any(axis=1)
            if bad.any():
                row = int(np.flatnonzero(bad)[0]) + 1
                raise MapFileError("{}: history row {}: not a fit of cell ({}, {}) (its mean outside it, or a sigma "
                                   "negative or larger than the cell)".format(path, row, *index[hslots[row - 1]]))
            hist[hslots, position] = history[:, 3:8]
            state["history"] = hist
    try:
        grid = NDTGrid.from_state(config.cells, state)
    except ValueError as exc:
        raise MapFileError("{}: {}".format(path, exc)) from None
    trajectory = _table(path, doc, "trajectory", TRAJECTORY_COLUMNS, required=False)
    slam_state = _slam_state(path, doc, config) if version >= 2 else None
    return LoadedMap(grid, config, frame_id, dict(doc.get("statistics") or {}), trajectory, slam_state, version, path,
                     session)


def _session_of(path: str, doc: Dict[str, Any]) -> Optional[Dict[str, str]]:
    """The header's ``session: {id, started}`` (None in files written before it was added)."""
    session = doc.get("session")
    if session is None:
        return None
    if not isinstance(session, dict) or not isinstance(session.get("id"), str) or \
            not _SESSION_ID.match(session["id"]) or not isinstance(session.get("started", ""), (str, datetime.datetime)):
        raise MapFileError("{}: 'session' must be {{id: <letters and digits>, started: <time>}}, got {}".format(
            path, shorten(session, 80)))
    return {"id": session["id"], "started": str(session.get("started", ""))[:64]}


def read_header(path: str, limit: int = 1 << 20) -> Optional[Dict[str, Any]]:
    """The header of the map file at ``path`` (what precedes its first table: format,
    session, rows, config, statistics) read under the loader's limits, or None if the
    file cannot be read or its head is not a map header.  Cheap: the tables are not read."""
    try:
        with open(path, "rb") as stream:
            head = stream.read(limit)
    except OSError:
        return None
    end = re.search(rb"^(cells|keyframe_columns|keyframes|edges|pending_columns):", head, re.M)
    if end is None:
        return None
    try:
        doc = safe_yaml_load(path, data=head[:end.start()])
        if not isinstance(doc, dict) or doc.get("format") != FORMAT:
            return None
        doc["session"] = _session_of(path, doc)
    except (UntrustedFileError, MapFileError):
        return None
    return doc


def other_session_map(path: str, keyframes: Optional[int], cells: int,
                      session: Optional[Dict[str, str]] = None) -> Optional[str]:
    """Why a session (``session``, default :data:`SESSION`) whose map has ``keyframes``
    (None: not SLAM) and ``cells`` should not replace the map file at ``path`` (None: it
    may): the file is another session's map (or one without a session) with more
    keyframes - or, when either has none, more cells.  The caller then writes beside it
    (:func:`session_path`): two mappers given the same save_path keep both maps."""
    header = read_header(path)
    if header is None:
        return None                      # no map there (refuse_replacing_map judges other files)
    mine = (session or SESSION)["id"]
    theirs = header.get("session")
    if theirs is not None and theirs["id"] == mine:
        return None
    rows = header.get("rows") if isinstance(header.get("rows"), dict) else {}
    old_keyframes, old_cells = rows.get("keyframes"), rows.get("cells")
    who = "session {} (started {})".format(theirs["id"], theirs["started"]) if theirs else "an earlier session"
    if isinstance(old_keyframes, int) and keyframes is not None:
        if old_keyframes > keyframes:
            return "it holds the map of {} with {} keyframes, more than this one's {}".format(
                who, old_keyframes, keyframes)
        return None
    if isinstance(old_cells, int) and old_cells > cells:
        return "it holds the map of {} with {} cells, more than this one's {}".format(who, old_cells, cells)
    return None


_QUARTER_RECORD = np.dtype([("n", "<u4", (4,)), ("moments", "<f4", (4, 5))])
QUARTER_CHUNK_CELLS = 4096


def _quarter_blobs(quarters: np.ndarray) -> list:
    """The base64 strings of ``quarters`` (C, 4, 6): n and the sums of each quarter, m
    relative to the cell's corner (see the module docstring)."""
    n = quarters[..., 0]
    records = np.zeros(len(quarters), dtype=_QUARTER_RECORD)
    # A quarter of over 4e9 points (hours of a robot standing still) does not fit: stored
    # as 0, its cell no longer accounts for all its points and stays whole when loaded.
    records["n"] = np.where(n < 2 ** 32, n, 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mx, my = quarters[..., 1] / n, quarters[..., 2] / n
        moments = np.stack([mx, my, quarters[..., 3] / n - mx * mx, quarters[..., 4] / n - mx * my,
                            quarters[..., 5] / n - my * my], axis=-1)
    records["moments"] = np.where(n[..., None] > 0, moments, 0.0)
    return [base64.b64encode(records[i:i + QUARTER_CHUNK_CELLS].tobytes()).decode("ascii")
            for i in range(0, len(records), QUARTER_CHUNK_CELLS)]


def _quarters_from_blobs(path: str, doc: Dict[str, Any], n_cells: np.ndarray, size: float) -> np.ndarray:
    """The (C, 4, 6) quarter sums of a file's ``quarters`` strings, checked against the
    ``cells`` rows (counts ``n_cells``) they belong to."""
    blobs = doc.get("quarters")
    chunks = -(-len(n_cells) // QUARTER_CHUNK_CELLS)
    if not isinstance(blobs, list) or len(blobs) != chunks:
        raise MapFileError("{}: 'quarters' must hold {} base64 strings (one per {:,} cells)".format(
            path, chunks, QUARTER_CHUNK_CELLS))
    parts = []
    for number, blob in enumerate(blobs):
        cells = min(QUARTER_CHUNK_CELLS, len(n_cells) - number * QUARTER_CHUNK_CELLS)
        if not isinstance(blob, str) or len(blob) != 4 * -(-cells * _QUARTER_RECORD.itemsize // 3):
            raise MapFileError("{}: quarters row {}: not the base64 of {} cells' quarters".format(path, number + 1, cells))
        try:
            parts.append(np.frombuffer(base64.b64decode(blob.encode("ascii"), validate=True), dtype=_QUARTER_RECORD))
        except (ValueError, UnicodeEncodeError):
            raise MapFileError("{}: quarters row {}: not valid base64".format(path, number + 1)) from None
    records = np.concatenate(parts) if parts else np.zeros(0, dtype=_QUARTER_RECORD)
    n = records["n"].astype(float)
    m = records["moments"].astype(float)
    mx, my, cxx, cxy, cyy = np.moveaxis(m, -1, 0)
    quarter = np.arange(4)
    low_x, low_y = (quarter // 2) * size / 2, (quarter % 2) * size / 2
    tolerance = 1e-5 * size
    smallest = (cxx + cyy) / 2.0 - np.hypot((cxx - cyy) / 2.0, cxy)
    # float32 moments: collinear points' smallest eigenvalue is a rounding error of about
    # 1e-7 of the variances, either sign (which grow with the cell's size squared).
    bad = ~np.isfinite(m).all(axis=-1) | (n > 0) & (
        (mx < low_x - tolerance) | (mx > low_x + size / 2 + tolerance) | (my < low_y - tolerance) |
        (my > low_y + size / 2 + tolerance) | (smallest < -1e-6 * size * size) | (np.maximum(cxx, cyy) > size * size))
    bad = bad.any(axis=1) | (n.sum(axis=1) > n_cells)
    if bad.any():
        row = int(np.flatnonzero(bad)[0]) + 1
        raise MapFileError("{}: cells row {}: its quarters are not quarters of it (outside it, not positive "
                           "semi-definite, or more points than the cell)".format(path, row))
    return np.stack([n, n * mx, n * my, n * (cxx + mx * mx), n * (cxy + mx * my), n * (cyy + my * my)], axis=-1)


def _outside_cells(points: np.ndarray, index: np.ndarray, size: float) -> np.ndarray:
    """(N,) whether each point (N, 2) lies outside its cell ``index`` (N, 2) (1 µm of
    rounding allowed: the file's decimal numbers are exact, the sums behind them are not)."""
    return np.any((points < index * size - 1e-6) | (points > (index + 1) * size + 1e-6), axis=1)


def _slots(path: str, index: np.ndarray, rows: np.ndarray, what: str) -> np.ndarray:
    if not len(rows):
        return np.zeros(0, dtype=np.int64)
    lookup = {(int(a), int(b)): i for i, (a, b) in enumerate(index)}
    slots = []
    for number, (a, b) in enumerate(rows.astype(np.int64)):
        slot = lookup.get((int(a), int(b)))
        if slot is None:
            raise MapFileError("{}: {} row {} refers to cell ({}, {}), which is not in 'cells'".format(
                path, what, number + 1, a, b))
        slots.append(slot)
    return np.array(slots, dtype=np.int64)
