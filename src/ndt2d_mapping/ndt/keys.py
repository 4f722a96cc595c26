"""One packing of 2D integer cell indices into int64 keys, for every sparse lookup
(the grid's cells, the cell lookups of scoring, the voxel filters of matching).

A key is ((ix + OFFSET) << SHIFT) | (iy + OFFSET): below 2^42, so that it is also exact in
float64 (the grid computes the keys of a scan's points in one matrix-vector product).
Indices must stay within ±OFFSET (points beyond max_extent are refused before)."""
from __future__ import annotations

import numpy as np

OFFSET = 1 << 20
SHIFT = 21
MASK = (1 << SHIFT) - 1
_WEIGHTS = np.array([float(1 << SHIFT), 1.0])
_BASE = float((OFFSET << SHIFT) + OFFSET)


def pack(index: np.ndarray) -> np.ndarray:
    """(N,) keys of integer indices (N, 2)."""
    index = np.asarray(index, dtype=np.int64).reshape(-1, 2)
    return ((index[:, 0] + OFFSET) << SHIFT) | (index[:, 1] + OFFSET)


def pack_floored(floored: np.ndarray) -> np.ndarray:
    """(N,) keys of floored coordinates (N, 2) given as floats (np.floor(points / size)),
    without an integer conversion of the indices first."""
    return (np.asarray(floored, dtype=float) @ _WEIGHTS + _BASE).astype(np.int64)


def unpack(keys: np.ndarray) -> np.ndarray:
    """(N, 2) integer indices of ``keys``."""
    keys = np.asarray(keys, dtype=np.int64)
    return np.column_stack([(keys >> SHIFT) - OFFSET, (keys & MASK) - OFFSET])


def point_keys(points: np.ndarray, size: float) -> np.ndarray:
    """(N,) keys of the ``size`` × ``size`` squares that ``points`` (N, 2) fall in."""
    return pack_floored(np.floor(np.asarray(points, dtype=float).reshape(-1, 2) / size))
