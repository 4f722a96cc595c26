"""Keyframes: scans kept, decimated, in their own frame, so that the map can be rebuilt at
their optimised poses; and the point sets built from them (local map, loop submaps).

A keyframe's storage is bounded: at most ``max_points`` points (float32, 8 bytes each)
after a voxel filter of ``resolution``, plus its pose, odometry pose and stamp (56
bytes): ``bytes_per_keyframe`` ≤ 8·max_points + 56.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import List, Optional, Sequence

import numpy as np

from .. import se2
from ..settings import check, knob
from .matcher import voxel_filter

KEYFRAME_HEADER_BYTES = 56   # stamp, pose (3), odometry pose (3) as float64


@dataclass(frozen=True)
class KeyframeConfig:
    """Keyframes and the local map made of them (preset section ``keyframes``)."""

    distance: float = knob(0.5, "a new keyframe after this much travel since the last one ...", "m", gt=0)
    angle: float = knob(0.35, "... or this much turn", "rad", gt=0)
    resolution: float = knob(0.05, "a keyframe keeps its scan thinned to one point per this square ...", "m", gt=0)
    max_points: int = knob(1000, "... and at most this many points (at most 8 x this + 56 bytes a keyframe)", ge=10)
    edge_stddev_xy: float = knob(0.003, "the edge between consecutive keyframes: the match's covariance plus this "
                                 "(loop closures get the matcher's larger covariance_floor for NDT's bias, which "
                                 "consecutive keyframes share, so it cancels in their relative pose)", "m", ge=0)
    edge_stddev_yaw: float = knob(0.001, "... and this", "rad", ge=0)
    local_map_keyframes: int = knob(15, "the local map that scans are matched to: the last this many keyframes ...",
                                    ge=1)
    local_map_radius: float = knob(50.0, "... within this distance of the robot; farther scan points are mapped but "
                                   "not matched", "m", gt=0)

    def validate(self) -> "KeyframeConfig":
        return check(self, "keyframes.")


@dataclass
class Keyframe:
    """One keyframe: ``points`` (M, 2) float32 in its own (laser) frame, the ``stamp`` (s)
    and the odometry pose (3,) it was taken at (for map → odom)."""

    stamp: float
    points: np.ndarray
    odom_pose: Optional[np.ndarray]
    travel: float = 0.0          # m travelled from the first keyframe (along the estimate)

    @property
    def nbytes(self) -> int:
        return int(self.points.nbytes) + KEYFRAME_HEADER_BYTES


class KeyframeStore:
    """The keyframes of a map, in order; their poses live in the pose graph."""

    def __init__(self, resolution: float = 0.05, max_points: int = 1000):
        self.resolution = resolution
        self.max_points = max_points
        self.frames: List[Keyframe] = []     # append-only
        self._nbytes, self._counted = 0, 0

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, index: int) -> Keyframe:
        return self.frames[index]

    def add(self, stamp: float, points: np.ndarray, odom_pose, travel: float) -> Keyframe:
        """Keep ``points`` (N, 2, the scan's own frame), decimated."""
        kept = voxel_filter(points, self.resolution, self.max_points).astype(np.float32)
        frame = Keyframe(float(stamp), kept, None if odom_pose is None else np.asarray(odom_pose, dtype=float).copy(),
                         float(travel))
        self.frames.append(frame)
        return frame

    def points_in_map(self, poses: np.ndarray, indices: Sequence[int]) -> np.ndarray:
        """(P, 2) the points of keyframes ``indices`` at ``poses`` (K, 3), in the map frame."""
        parts = [se2.transform_points(poses[i], self.frames[i].points) for i in indices]
        return np.vstack(parts) if parts else np.zeros((0, 2))

    def points_in_frame(self, poses: np.ndarray, indices: Sequence[int], reference: int) -> np.ndarray:
        """(P, 2) the points of keyframes ``indices`` in keyframe ``reference``'s frame."""
        base = poses[reference]
        parts = [se2.transform_points(se2.between(base, poses[i]), self.frames[i].points) for i in indices]
        return np.vstack(parts) if parts else np.zeros((0, 2))

    @property
    def nbytes(self) -> int:
        """Bytes of every keyframe (counted once each: the store only grows)."""
        for frame in self.frames[self._counted:]:
            self._nbytes += frame.nbytes
        self._counted = len(self.frames)
        return self._nbytes

    @property
    def travel(self) -> np.ndarray:
        return np.array([f.travel for f in self.frames])
