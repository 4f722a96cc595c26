"""SLAM on recorded logs, scored against their corrected poses (no ROS master).

A corrected CARMEN log (poses from someone's SLAM back end: a ground truth good to a
few centimetres) is turned into a raw one with drifting odometry at a level of
:data:`~ndt2d_mapping.odometry_noise.LEVELS` (``none`` keeps the poses, with a usable
clock), mapped with a preset, and its trajectory scored against the truth: the ATE
after SE(2) alignment, the relation error (Kümmerle et al. 2009, k = 1, 2, 5, 10), the
held-out share (odd scans inside the 3σ ellipses of a map of the even ones, each at its
estimated pose), loop closures and speed.  ``run_experiments --logs`` writes the table.
"""
from __future__ import annotations

import math
import os
import tempfile
from typing import Dict, List, Optional

from . import reports
from .presets import load_preset
from .reports import rows
from .odometry_noise import LEVELS, corrupt_log
from .sources import open_records
from .offline import build
from .trajectory import Trajectory, evaluate, read_tum

LOG_PRESETS = ("known_poses", "default")
LOG_LEVELS = ("none", "moderate", "bad")


def log_name(path: str) -> str:
    name = os.path.basename(path)
    for suffix in (".gz", ".log", ".clf"):
        if name.endswith(suffix):
            name = name[: -len(suffix)]
    return name.replace("-corrected", "")


def run_log(path: str, level: str, preset: str, seed: int = 1, workdir: Optional[str] = None) -> Dict[str, object]:
    """One row: ``path`` (a corrected log) at odometry ``level`` mapped with ``preset``."""
    if level not in LEVELS:
        raise ValueError("level must be one of {}, got {!r}".format(", ".join(LEVELS), level))
    with tempfile.TemporaryDirectory(dir=workdir) as folder:
        raw, truth = os.path.join(folder, "raw.log"), os.path.join(folder, "truth.tum")
        corrupt_log(path, raw, truth, LEVELS[level], seed)
        config = load_preset(preset)
        records, _ = open_records(raw)
        session, report = build(config, records, raw, held_out=True)
        reference = read_tum(truth)
    estimate = Trajectory.from_records(report.trajectory, source=preset)
    result = evaluate(reference, estimate)
    every = result.relations[-1]
    row: Dict[str, object] = {
        "log": log_name(path), "level": level, "preset": preset, "scans": report.scans_read,
        "ate": result.absolute.rmse, "ate_max": result.absolute.max,
        "relation_m": every.translation_mean, "relation_deg": every.rotation_mean_deg,
        "held_out": report.held_out.inside_share if report.held_out else math.nan,
        "loops": session.statistics().get("slam", {}).get("loops_closed", 0),
        "scans_per_second": report.scans_per_second, "cells": len(session.grid.parameters()),
    }
    return row


COLUMNS = rows("scans", "ate", "ate_max", "relation_m", "relation_deg", "held_out", "loops", "scans_per_second",
               short=True)


def markdown_table(records: List[Dict[str, object]]) -> str:
    return reports.markdown_table(records, [("log", "log"), ("level", "odometry"), ("preset", "preset")], COLUMNS)
