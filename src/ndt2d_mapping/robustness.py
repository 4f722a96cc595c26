"""The robustness harness's logic (no rospy): every recorded log × seed × odometry error
model, mapped with one preset and scored against the log's corrected poses; the
success table, its comparison with an earlier run, and the map tiles to look at.
``commands/robustness`` runs it in parallel and writes the files.

A run: the corrected log is made raw with drifting odometry
(:func:`~ndt2d_mapping.odometry_noise.corrupt_log`, in a temporary folder), mapped by
:func:`map_log` (the one door to the mapping), and its trajectory scored by
:func:`~ndt2d_mapping.trajectory.evaluate`: the ATE (RMSE after SE(2) alignment, m),
the relation error at k = 1 (mean translational [m] and rotational [°] error of
consecutive scans' relative poses, Kümmerle et al. 2009) and, for comparison with
``run_experiments --logs``, the relation error over k = 1, 2, 5, 10 pooled.

Models (:func:`model_spec`): the levels ``moderate``, ``bad`` (and ``low``); the
Probabilistic Robotics model ``pr_moderate``, ``pr_bad`` and ``pr_a<α1>`` (α =
α1·(1, 0.2, 0.6, 0.2), pr_moderate's bias and scale); ``none`` (the corrected poses as
odometry: its relation error is the log's *floor*, what the mapping adds to perfect
odometry); ``laser`` (no odometry at all, ``build_map --pose none``).  ``none`` and
``laser`` are deterministic: one run per log.
"""
from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from . import se2
from .odometry_noise import NONE, PR_MODERATE, OdometryModel, corrupt_log, pr_model, resolve_model, severity

# ATE targets [m] a run must stay under to count as a success, by the model's class.
TARGETS = {"moderate": 0.30, "bad": 0.50}
DETERMINISTIC = ("none", "laser")
DEFAULT_SWEEP = (0.02, 0.04, 0.05, 0.06, 0.08, 0.10)
QUICK_MODELS = ("moderate", "pr_moderate", "pr_bad", "bad", "none", "laser")
DEFAULT_PRESET = "default"
TILE_SEEDS = 3                      # seeds of each log and model drawn in the map grid
TILE_PATH_POINTS = 1500             # at most this many trajectory points a tile keeps


def log_name(path: str) -> str:
    """``freiburg-079-corrected.log.gz`` → ``freiburg-079``."""
    name = os.path.basename(path)
    for suffix in (".gz", ".log", ".clf"):
        if name.endswith(suffix):
            name = name[: -len(suffix)]
    return name.replace("-corrected", "")


def sweep_name(alpha1: float) -> str:
    """The model name of the PR sweep at α1 (pr_moderate at its own α1)."""
    return PR_MODERATE.name if abs(alpha1 - PR_MODERATE.alpha[0]) < 1e-12 else "pr_a{:g}".format(alpha1)


def default_models(sweep: Sequence[float] = DEFAULT_SWEEP) -> List[str]:
    """The full set: moderate, the PR sweep, pr_bad, bad, none, laser."""
    return ["moderate"] + [sweep_name(a) for a in sweep] + ["pr_bad", "bad", "none", "laser"]


def model_spec(name: str) -> Tuple[OdometryModel, str]:
    """(odometry error model, FLASER pose to map with) of a model name: ``laser`` is no
    odometry ('none'), everything else the raw log's odometry ('corrected': FLASER's
    x y θ, the odometry's laser pose).  ValueError for an unknown name."""
    if name == "laser":
        return NONE, "none"
    if name.startswith("pr_a"):
        try:
            alpha1 = float(name[4:])
        except ValueError:
            raise ValueError("a PR sweep model is pr_a<alpha1>, e.g. pr_a0.04; got {!r}".format(name)) from None
        return pr_model(alpha1), "corrected"
    return resolve_model(name), "corrected"


def model_class(name: str) -> str:
    """'moderate' or 'bad': which ATE target the model is held to (laser only: bad's)."""
    if name == "laser":
        return "bad"
    return severity(model_spec(name)[0])


def model_description(name: str) -> str:
    if name == "laser":
        return "laser only: no odometry (build_map --pose none)"
    if name == "none":
        return "none: the corrected poses as odometry (the floor)"
    return model_spec(name)[0].describe()


@dataclass(frozen=True)
class Job:
    """One run: ``log`` (a corrected log's path) at odometry ``model`` with ``seed``;
    ``tile``: keep the map for the picture grid."""

    log: str
    model: str
    seed: int
    tile: bool = False


def make_jobs(logs: Sequence[str], models: Sequence[str], seeds: Sequence[int],
              tile_seeds: int = TILE_SEEDS) -> List[Job]:
    """Every log × model × seed (one run of the deterministic models, with the first
    seed); the first ``tile_seeds`` seeds of each are drawn."""
    jobs = []
    for log in logs:
        for name in models:
            model_spec(name)   # unknown names fail before anything runs
            for index, seed in enumerate(seeds[:1] if name in DETERMINISTIC else seeds):
                jobs.append(Job(log, name, int(seed), index < tile_seeds))
    return jobs


# ----------------------------------------------------------------------- one run
def import_mapping() -> None:
    """Import what :func:`map_log` uses (a worker does it once, before its first run)."""
    from . import offline, presets, sources  # noqa: F401


def map_log(raw_path: str, pose_mode: str, preset: str = DEFAULT_PRESET):
    """Map a raw CARMEN log with ``preset`` through the one front end (``sources.open_records``
    + ``offline.build``, as build_map does).  ``pose_mode``: FLASER pose to
    use ('corrected': the odometry of a raw log, 'none': laser only).  Returns
    (trajectory records: (stamp [s], laser pose (3,)) of every scan mapped, stats
    {scans, seconds, scans_per_second (the mapping alone, the log read beforehand),
    loops, cells}, the session)."""
    from .offline import build
    from .presets import load_preset
    from .sources import open_records

    config = load_preset(preset)
    records, _ = open_records(raw_path, pose=pose_mode)
    records = list(records)          # read first: scans/s is the mapping's alone
    session, report = build(config, iter(records), raw_path)
    loops = int(session.statistics().get("slam", {}).get("loops_closed", 0))
    stats = {"scans": report.scans_read, "seconds": report.seconds, "scans_per_second": report.scans_per_second,
             "loops": loops, "cells": len(session.grid.parameters())}
    return report.trajectory, stats, session


class Ellipses:
    """A map's k·σ ellipses as viz draws them (``ellipses(k)``, as CellArrays has):
    ``mean`` (M, 2) m, ``sigma`` (M, 2) m, ``beta`` (M,) rad."""

    def __init__(self, mean, sigma, beta):
        self.mean = np.asarray(mean, dtype=np.float32).reshape(-1, 2)
        self.sigma = np.asarray(sigma, dtype=np.float32).reshape(-1, 2)
        self.beta = np.asarray(beta, dtype=np.float32).reshape(-1)

    def __len__(self) -> int:
        return len(self.beta)

    def ellipses(self, k: float = 3.0):
        return (self.mean.astype(float), 2 * k * self.sigma[:, 0].astype(float), 2 * k * self.sigma[:, 1].astype(float),
                np.degrees(self.beta.astype(float)))

    def transformed(self, pose) -> "Ellipses":
        """The ellipses moved by ``pose`` (x, y, yaw): rotated and translated."""
        return Ellipses(se2.transform_points(pose, self.mean), self.sigma, self.beta + float(pose[2]))


def _thin(xy: np.ndarray, limit: int = TILE_PATH_POINTS) -> np.ndarray:
    step = max(1, int(math.ceil(len(xy) / limit)))
    return np.asarray(xy[::step], dtype=np.float32)


def run_job(job: Job, preset: str = DEFAULT_PRESET, workdir: Optional[str] = None) -> Dict[str, object]:
    """One run, as a row: its numbers, ``error`` (None, or what went wrong: the run then
    counts as a failure) and, for a tile, ``_tile`` (the map and both trajectories in
    the truth's frame, after the ATE's alignment)."""
    from .carmen import CarmenScan, read_carmen
    from .errors import LogFormatError, TrajectoryError
    from .trajectory import Trajectory, absolute_trajectory_error, evaluate, read_tum, relation_errors

    noise, pose_mode = model_spec(job.model)
    cls = model_class(job.model)
    row: Dict[str, object] = {"log": log_name(job.log), "model": job.model, "seed": job.seed, "class": cls,
                              "target": TARGETS[cls], "error": None}
    nan = math.nan
    row.update(scans=0, ate=nan, ate_max=nan, success=False, relation_m=nan, relation_deg=nan, relation_all_m=nan,
               relation_all_deg=nan, odometry_ate=nan, odometry_relation_m=nan, odometry_relation_deg=nan,
               scans_per_second=nan, seconds=nan, loops=0, cells=0)
    try:
        with tempfile.TemporaryDirectory(dir=workdir) as folder:
            raw, truth = os.path.join(folder, "raw.log"), os.path.join(folder, "truth.tum")
            corrupt_log(job.log, raw, truth, noise, job.seed)
            reference = read_tum(truth)
            if pose_mode != "none":    # the odometry alone, for the picture of how hard the run was
                odometry = np.array([r.pose for r in read_carmen(raw) if isinstance(r, CarmenScan)], dtype=float)
                row["odometry_ate"] = absolute_trajectory_error(reference.poses, odometry).rmse
                local = relation_errors(reference.poses, odometry, (1,))[0]
                row.update(odometry_relation_m=local.translation_mean, odometry_relation_deg=local.rotation_mean_deg)
            records, stats, session = map_log(raw, pose_mode, preset)
        row.update(stats)
        result = evaluate(reference, Trajectory.from_records(records, source=job.model))
    except (LogFormatError, TrajectoryError, ValueError, np.linalg.LinAlgError) as error:
        row["error"] = "{}: {}".format(type(error).__name__, error)
        return row
    except Exception as error:  # noqa: BLE001 - a run the mapping itself gave up on is a failed run, not the end
        lines = [line.strip() for line in str(error).strip().splitlines() if line.strip()]
        row["error"] = "{} in the mapping: {}".format(type(error).__name__, " ".join(lines[:2])[:200])
        return row
    first, pooled = result.relations[0], result.relations[-1]
    row.update(ate=result.absolute.rmse, ate_max=result.absolute.max, relation_m=first.translation_mean,
               relation_deg=first.rotation_mean_deg, relation_all_m=pooled.translation_mean,
               relation_all_deg=pooled.rotation_mean_deg, matched=result.association.matched)
    row["success"] = bool(result.absolute.rmse < row["target"])
    if job.tile:
        cells = session.grid.parameters()
        alignment = result.absolute.alignment
        row["_tile"] = {
            "ellipses": Ellipses(cells.mean, cells.sigma, cells.beta).transformed(alignment),
            "estimate_xy": _thin(result.absolute.aligned[:, :2]),
            "truth_xy": _thin(reference.poses[result.association.reference_indices, :2]),
        }
    return row


# --------------------------------------------------------------------- the table
@dataclass
class Cell:
    """The runs of one log × model."""

    log: str
    model: str
    runs: int
    target: float
    ate_median: float
    ate_max: float
    success: float          # share of runs with an ATE under the target
    relation_m: float       # median over runs of the mean relation error at k = 1
    relation_deg: float
    scans_per_second: float
    odometry_ate: float     # median ATE of the odometry alone
    failed: int             # runs that raised (counted as failures)

    def as_dict(self) -> Dict[str, object]:
        return dict(self.__dict__)


def _median(values) -> float:
    values = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    return float(np.median(values)) if values else math.nan


def _median_failed_high(values) -> float:
    """Median where a failed run (nan or inf) counts as infinitely bad."""
    values = [math.inf if v is None or not math.isfinite(float(v)) else float(v) for v in values]
    return float(np.median(values)) if values else math.nan


def _max_failed_high(values) -> float:
    values = [math.inf if v is None or not math.isfinite(float(v)) else float(v) for v in values]
    return max(values) if values else math.nan


def summarise(rows: Sequence[Dict[str, object]], models: Optional[Sequence[str]] = None) -> List[Cell]:
    """One :class:`Cell` per log × model, logs in their first order, models in
    ``models``' order (default: first seen)."""
    logs: List[str] = []
    seen: List[str] = []
    for row in rows:
        if row["log"] not in logs:
            logs.append(row["log"])
        if row["model"] not in seen:
            seen.append(row["model"])
    order = [m for m in (models or seen) if m in seen] + [m for m in seen if models and m not in models]
    cells = []
    for log in logs:
        for name in order:
            group = [r for r in rows if r["log"] == log and r["model"] == name]
            if not group:
                continue
            ates = [math.inf if r.get("error") else r["ate"] for r in group]
            cells.append(Cell(log, name, len(group), float(group[0]["target"]),
                              _median_failed_high(ates), _max_failed_high(ates),
                              float(np.mean([bool(r.get("success")) for r in group])),
                              _median(r["relation_m"] for r in group), _median(r["relation_deg"] for r in group),
                              _median(r["scans_per_second"] for r in group), _median(r["odometry_ate"] for r in group),
                              sum(1 for r in group if r.get("error"))))
    return cells


def floors(rows: Sequence[Dict[str, object]]) -> Dict[str, Dict[str, float]]:
    """Per log, the ``none`` run's (perfect odometry) numbers: its relation error at k = 1
    is the log's floor."""
    out = {}
    for row in rows:
        if row["model"] == "none":
            out[row["log"]] = {"relation_m": row["relation_m"], "relation_deg": row["relation_deg"],
                               "relation_all_m": row["relation_all_m"], "relation_all_deg": row["relation_all_deg"],
                               "ate": row["ate"], "scans": row["scans"], "scans_per_second": row["scans_per_second"]}
    return out


def _fmt(value, spec: str) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "n/a" if value is None or math.isnan(value) else "∞"
    return spec.format(value)


def markdown_table(cells: Sequence[Cell]) -> str:
    head = ("| log | model | runs | ATE median [m] | ATE max [m] | success (ATE < target) | relation k=1 [m] | "
            "relation k=1 [°] | scans/s | odometry alone: ATE [m] |")
    lines = [head, "|" + "---|" * 10]
    for c in cells:
        success = "{:.0%} (< {:.2f} m){}".format(c.success, c.target, ", {} failed".format(c.failed) if c.failed else "")
        lines.append("| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |".format(
            c.log, c.model, c.runs, _fmt(c.ate_median, "{:.3f}"), _fmt(c.ate_max, "{:.3f}"), success,
            _fmt(c.relation_m, "{:.4f}"), _fmt(c.relation_deg, "{:.3f}"), _fmt(c.scans_per_second, "{:.0f}"),
            _fmt(c.odometry_ate, "{:.2f}")))
    return "\n".join(lines)


def floor_table(floor: Dict[str, Dict[str, float]]) -> str:
    lines = ["| log | scans | floor: relation k=1 [m] | [°] | k=1,2,5,10 pooled [m] | [°] | ATE with perfect odometry [m] |",
             "|" + "---|" * 7]
    for log, f in floor.items():
        lines.append("| {} | {} | {} | {} | {} | {} | {} |".format(
            log, f["scans"], _fmt(f["relation_m"], "{:.4f}"), _fmt(f["relation_deg"], "{:.3f}"),
            _fmt(f["relation_all_m"], "{:.4f}"), _fmt(f["relation_all_deg"], "{:.3f}"), _fmt(f["ate"], "{:.3f}")))
    return "\n".join(lines)


def compare(old_cells: Sequence[Dict[str, object]], new_cells: Sequence[Cell]) -> str:
    """The change per log × model against an earlier run's cells (its JSON's
    ``cells``): ATE median, success share, relation error at k = 1."""
    old = {(c["log"], c["model"]): c for c in old_cells}
    lines = ["| log | model | ATE median [m] old → new | Δ | success old → new | relation k=1 [m] old → new |",
             "|" + "---|" * 6]
    for c in new_cells:
        o = old.get((c.log, c.model))
        if o is None:
            lines.append("| {} | {} | new: {} | | {:.0%} | {} |".format(
                c.log, c.model, _fmt(c.ate_median, "{:.3f}"), c.success, _fmt(c.relation_m, "{:.4f}")))
            continue
        old_ate = o["ate_median"] if o["ate_median"] is not None else math.nan
        delta = c.ate_median - old_ate
        lines.append("| {} | {} | {} → {} | {} | {:.0%} → {:.0%} | {} → {} |".format(
            c.log, c.model, _fmt(old_ate, "{:.3f}"), _fmt(c.ate_median, "{:.3f}"), _fmt(delta, "{:+.3f}"),
            float(o["success"]), c.success, _fmt(o["relation_m"] if o["relation_m"] is not None else math.nan,
                                                 "{:.4f}"), _fmt(c.relation_m, "{:.4f}")))
    return "\n".join(lines)


def count_scans(path: str) -> int:
    """FLASER lines of a CARMEN log (the weight of its runs in the ETA); 1 when unreadable."""
    from .carmen import open_log

    try:
        with open_log(path) as stream:
            return max(1, sum(1 for line in stream if line.startswith("FLASER")))
    except (OSError, EOFError, ValueError):
        return 1


def json_safe(value):
    """``value`` with numpy scalars as Python numbers and NaN/inf as None (strict JSON)."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if hasattr(value, "item") and not isinstance(value, (str, bytes)):   # numpy scalar
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def save_tile(path: str, tile: Dict[str, object]) -> None:
    """A run's tile as a small .npz (for ``--resume``)."""
    ellipses = tile["ellipses"]
    np.savez_compressed(path, mean=ellipses.mean, sigma=ellipses.sigma, beta=ellipses.beta,
                        estimate_xy=tile["estimate_xy"], truth_xy=tile["truth_xy"])


def load_tile(path: str) -> Dict[str, object]:
    with np.load(path) as data:
        return {"ellipses": Ellipses(data["mean"], data["sigma"], data["beta"]),
                "estimate_xy": data["estimate_xy"], "truth_xy": data["truth_xy"]}
