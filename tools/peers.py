#!/usr/bin/env python3
"""Peers on the same data: MRPT's rbpf-slam (a Rao-Blackwellized particle filter with
Grisetti's optimal proposal on an occupancy grid: the gmapping family) on the raw logs
the robustness harness makes, scored as it scores ours.  A developer's tool, not part
of the package, its tests or CI; MRPT is not a dependency of anything.

    apt-get install -y mrpt-apps libmrpt-obs-dev   # Debian 12: MRPT 2.5.8 (rbpf-slam, carmen2rawlog, headers)
    python tools/peers.py --logs ../shared/datasets/csail-corrected.log.gz --models moderate bad --seeds 0 1 2 \\
        --ours docs/robustness_baseline.json --docs docs/robustness.md

Per run: ``corrupt_log`` (the harness's model and seed: the same raw log as its run),
then a copy for MRPT's ``carmen2rawlog``, which reads FLASER only and has two faults
this copy works around: it takes the scan timestamp as 1e-6·t microseconds (so every
stamp is ~0: the copy writes (t − t0)·1e12) and assumes 0.5° per beam unless PARAM
laser_front_laser_resolution says otherwise (the copy sets it to 180°/n, so that the
n beams span 180° as ``ndt2d_mapping.carmen`` lays them out).  carmen2rawlog writes
observations only; rbpf-slam needs action / sensory-frame pairs (it crashes on the
other form), which ``tools/peers_obs2sf.cpp`` (compiled on first use, g++ and MRPT's
headers) makes: the odometry increment between scans with MRPT's default Gaussian
motion model, and the scan.  ``rbpf-slam`` runs with
the filter updated at every scan; its ``most_likely_path.txt`` (the best particle's
path, the robot's centre) becomes laser poses at the truth's stamps (TUM), scored by
``ndt2d_mapping.trajectory.evaluate`` (``evaluate_map --trajectory`` reads the same
files).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

from ndt2d_mapping import se2
from ndt2d_mapping.carmen import laser_offset_from_params, open_log
from ndt2d_mapping.reports import replace_section
from ndt2d_mapping.robustness import log_name, model_spec
from ndt2d_mapping.trajectory import Trajectory, evaluate, read_tum, write_tum

BEGIN, END = "<!-- peers: begin -->", "<!-- peers: end -->"

# gmapping-like: Grisetti's optimal proposal (scan matching on the grid), fixed particles.
INI = """[MappingApplication]
rawlog_file={rawlog}
rawlog_offset=0
logOutput_dir={out}
LOG_FREQUENCY=0
GENERATE_LOG_JOINT_H=0
GENERATE_LOG_INFO=0
SAVE_MAP_IMAGES=0
SAVE_3D_SCENE=0
SAVE_POSE_LOG=0
CAMERA_3DSCENE_FOLLOWS_ROBOT=0
SHOW_PROGRESS_IN_WINDOW=0
RANDOM_SEED={seed}
insertionLinDistance     = 0.5
insertionAngDistance_deg = 15.0
localizeLinDistance      = 0.0
localizeAngDistance_deg  = 0.0
PF_algorithm       = 2
adaptiveSampleSize = 0
resamplingMethod   = 0
sampleSize         = {particles}
BETA               = 0.50
occupancyGrid_count = 1
gasGrid_count       = 0
landmarksMap_count  = 0
beaconMap_count     = 0
pointsMap_count     = 0
likelihoodMapSelection = -1
pfOptimalProposal_mapSelection = 0
pfAuxFilterOptimal_MaximumSearchSamples = 250
KLD_maxSampleSize=150
KLD_minSampleSize=15
KLD_binSize_XY=0.03
KLD_binSize_PHI_deg=1
KLD_delta=0.001
KLD_epsilon=0.5

[MappingApplication_occupancyGrid_00_creationOpts]
resolution=0.05
disableSaveAs3DObject=1

[MappingApplication_occupancyGrid_00_insertOpts]
mapAltitude = 0
useMapAltitude = 0
maxDistanceInsertion = 30
maxOccupancyUpdateCertainty = 0.60
considerInvalidRangesAsFreeSpace = 0
minLaserScanNoiseStd = 0.001
wideningBeamsWithDistance = 0

[MappingApplication_occupancyGrid_00_likelihoodOpts]
likelihoodMethod=4
LF_decimation=5
LF_stdHit=0.20
LF_maxCorrsDistance=0.30
LF_zHit=0.999
LF_zRandom=0.001
LF_maxRange=30
LF_alternateAverageMethod=0
enableLikelihoodCache=1
"""


def mrpt_copy(raw: str, copy: str) -> int:
    """The raw log as carmen2rawlog must see it (FLASER and PARAM lines only; see the
    module docstring); returns the number of scans."""
    params, scans, first = [], [], None
    with open_log(raw) as stream:
        for line in stream:
            parts = line.split()
            if not parts:
                continue
            if parts[0] == "PARAM" and len(parts) >= 3 and parts[1] != "laser_front_laser_resolution":
                params.append(line.rstrip("\n"))
            elif parts[0] == "FLASER":
                n = int(parts[1])
                stamp_index = 2 + n + 6
                stamp = float(parts[stamp_index])
                first = stamp if first is None else first
                # 1e-6 * value [us] = (t - t0) s: carmen2rawlog's reading of the stamp, undone.
                parts[stamp_index] = "{:.0f}".format((stamp - first + 1.0) * 1e12)
                scans.append((n, " ".join(parts)))
    if not scans:
        raise ValueError("{}: no FLASER lines".format(raw))
    resolution = 180.0 / scans[0][0]
    with open(copy, "w") as out:
        out.write("PARAM laser_front_laser_resolution {!r} nohost 0\n".format(resolution))
        for line in params:
            out.write(line + "\n")
        for _, line in scans:
            out.write(line + "\n")
    return len(scans)


HERE = os.path.dirname(os.path.abspath(__file__))


def converter() -> str:
    """tools/peers_obs2sf.cpp compiled (once, into maps/peers/bin): carmen2rawlog writes
    observations only, rbpf-slam reads action / sensory-frame pairs."""
    binary = os.path.join(HERE, "..", "maps", "peers", "bin", "peers_obs2sf")
    source = os.path.join(HERE, "peers_obs2sf.cpp")
    if os.path.exists(binary) and os.path.getmtime(binary) >= os.path.getmtime(source):
        return binary
    os.makedirs(os.path.dirname(binary), exist_ok=True)
    includes = ["-I" + os.path.join("/usr/include/mrpt", d, "include") for d in sorted(os.listdir("/usr/include/mrpt"))
                if os.path.isdir(os.path.join("/usr/include/mrpt", d, "include"))]
    libraries = ["-lmrpt-" + name for name in ("obs", "poses", "serialization", "io", "system", "core", "math", "rtti")]
    subprocess.run(["g++", "-O2", "-std=c++17"] + includes + ["-I/usr/include/eigen3", source, "-o", binary]
                   + libraries, check=True)
    return binary


def run_rbpf(corrected: str, model: str, seed: int, particles: int, keep: str = "") -> dict:
    """One rbpf-slam run on the harness's raw log of (corrected, model, seed)."""
    from ndt2d_mapping.carmen import CarmenLog, read_carmen
    from ndt2d_mapping.odometry_noise import corrupt_log

    noise, pose_mode = model_spec(model)
    if pose_mode == "none":
        raise ValueError("rbpf-slam needs odometry: laser-only is not a model for it")
    row = {"log": log_name(corrected), "model": model, "seed": seed, "peer": "rbpf-slam", "error": None}
    folder = tempfile.mkdtemp(prefix="peers-")
    try:
        raw, truth = os.path.join(folder, "raw.log"), os.path.join(folder, "truth.tum")
        corrupt_log(corrected, raw, truth, noise, seed)
        log = CarmenLog()
        for _ in read_carmen(raw, log=log):
            pass
        offset = laser_offset_from_params(log.params)
        copy, rawlog = os.path.join(folder, "mrpt.log"), os.path.join(folder, "mrpt.rawlog")
        scans = mrpt_copy(raw, copy)
        subprocess.run(["carmen2rawlog", "-q", "-w", "-i", copy, "-o", rawlog], check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        pairs = os.path.join(folder, "pairs.rawlog")
        subprocess.run([converter(), rawlog, pairs], check=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        rawlog = pairs
        out = os.path.join(folder, "out")
        ini = os.path.join(folder, "rbpf.ini")
        with open(ini, "w") as stream:
            stream.write(INI.format(out=out, seed=seed, particles=particles, rawlog=rawlog))
        started = time.perf_counter()
        done = subprocess.run(["rbpf-slam", ini, rawlog], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                              text=True)
        row["seconds"] = time.perf_counter() - started
        if done.returncode != 0:
            raise RuntimeError("rbpf-slam exited {}: {}".format(done.returncode, done.stderr[-500:]))
        path = np.loadtxt(os.path.join(out, "most_likely_path.txt"), ndmin=2)
        reference = read_tum(truth)
        if len(path) == scans + 1:      # the start, then the pose after each scan's step
            path = path[1:]
        if len(path) != scans:
            raise RuntimeError("most_likely_path.txt has {} poses for {} scans".format(len(path), scans))
        laser = se2.compose(path, np.array([offset, 0.0, 0.0]))
        estimate = Trajectory(reference.stamps.copy(), laser, "rbpf-slam")
        result = evaluate(reference, estimate)
        first = result.relations[0]
        row.update(scans=scans, ate=result.absolute.rmse, ate_max=result.absolute.max,
                   relation_m=first.translation_mean, relation_deg=first.rotation_mean_deg,
                   scans_per_second=scans / row["seconds"])
        if keep:
            os.makedirs(keep, exist_ok=True)
            name = "{}_{}_{}".format(row["log"], model, seed)
            write_tum(os.path.join(keep, name + ".rbpf.tum"), estimate.stamps, estimate.poses, ["rbpf-slam"])
            shutil.copy(truth, os.path.join(keep, name + ".truth.tum"))
    except (subprocess.CalledProcessError, RuntimeError, ValueError, OSError) as error:
        row["error"] = str(error)[:300]
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    return row


def fmt(value, spec):
    return "n/a" if value is None or (isinstance(value, float) and not math.isfinite(value)) else spec.format(value)


def table(rows, ours):
    """Markdown: per log × model, rbpf-slam's ATE median and ours (same raw logs)."""
    keys = list(dict.fromkeys((r["log"], r["model"]) for r in rows))
    lines = ["| log | model | seeds | rbpf-slam ATE median [m] (max) | ours (default preset) ATE median [m] (max) | "
             "rbpf-slam relation k=1 [m] / [°] | ours relation k=1 [m] / [°] | rbpf-slam scans/s | ours scans/s |",
             "|" + "---|" * 9]
    for log, model in keys:
        mine = [r for r in rows if (r["log"], r["model"]) == (log, model)]
        seeds = sorted(r["seed"] for r in mine)
        theirs = [o for o in ours if (o["log"], o["model"]) == (log, model) and o["seed"] in seeds]

        def stats(group, key, fn=np.median):
            values = [math.inf if g.get("error") else g.get(key, math.nan) for g in group]
            return float(fn(values)) if values else math.nan
        lines.append("| {} | {} | {} | {} ({}) | {} ({}) | {} / {} | {} / {} | {} | {} |".format(
            log, model, ", ".join(str(s) for s in seeds),
            fmt(stats(mine, "ate"), "{:.3f}"), fmt(stats(mine, "ate", max), "{:.3f}"),
            fmt(stats(theirs, "ate"), "{:.3f}"), fmt(stats(theirs, "ate", max), "{:.3f}"),
            fmt(stats(mine, "relation_m"), "{:.4f}"), fmt(stats(mine, "relation_deg"), "{:.3f}"),
            fmt(stats(theirs, "relation_m"), "{:.4f}"), fmt(stats(theirs, "relation_deg"), "{:.3f}"),
            fmt(stats(mine, "scans_per_second"), "{:.0f}"), fmt(stats(theirs, "scans_per_second"), "{:.0f}")))
    return "\n".join(lines)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0], epilog=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--logs", nargs="+", default=[], help="corrected CARMEN logs")
    p.add_argument("--models", nargs="+", default=["moderate", "bad"])
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    p.add_argument("--particles", type=int, default=30, help="rbpf-slam's particles (default: %(default)s)")
    p.add_argument("--ours", help="a robustness JSON (docs/robustness_baseline.json): our runs of the same raw logs")
    p.add_argument("--json", help="write the rows here")
    p.add_argument("--keep", help="keep the TUM files (estimate and truth) in this folder")
    p.add_argument("--docs", help="put the table in this markdown file (between the peers markers)")
    p.add_argument("--rows", help="no runs: the rows of an earlier --json (to redo the table against new --ours)")
    args = p.parse_args()
    rows = json.load(open(args.rows)) if args.rows else []
    for tool in () if args.rows else ("carmen2rawlog", "rbpf-slam", "g++"):
        if shutil.which(tool) is None:
            print("peers: error: {} not found (apt-get install -y mrpt-apps libmrpt-obs-dev g++)".format(tool),
                  file=sys.stderr)
            return 2
    for log in [] if args.rows else args.logs:
        for model in args.models:
            for seed in args.seeds:
                row = run_rbpf(log, model, seed, args.particles, args.keep or "")
                rows.append(row)
                print("  {:<16} {:<9} seed {} ATE {} m, relation {} m, {} scans/s{}".format(
                    row["log"], model, seed, fmt(row.get("ate"), "{:.3f}"), fmt(row.get("relation_m"), "{:.4f}"),
                    fmt(row.get("scans_per_second"), "{:.0f}"), "  ERROR " + row["error"] if row["error"] else ""),
                      file=sys.stderr, flush=True)
    ours = json.load(open(args.ours))["rows"] if args.ours else []
    text = table(rows, ours)
    print(text)
    if args.json:
        with open(args.json, "w") as stream:
            json.dump(rows, stream, indent=1)
    if args.docs:
        body = ("## Peers on the same data: MRPT's rbpf-slam\n\nGenerated by `python tools/peers.py {}` (MRPT {}, "
                "{} particles, Grisetti's optimal proposal on a 0.05 m occupancy grid, the filter updated at every "
                "scan: the gmapping family). The same raw logs as the robustness runs of those seeds (corrupt_log is "
                "deterministic per seed); ATE of rbpf-slam's most likely path (its best particle's, moved to the "
                "laser) against the corrected poses. *ours*: the baseline above, the same seeds. scans/s: rbpf-slam's "
                "whole run (conversion excluded), ours the mapping alone.\n\n{}\n").format(
                    " ".join(sys.argv[1:]), mrpt_version(), args.particles, text)
        replace_section(args.docs, BEGIN, END, body)
    return 0


def mrpt_version() -> str:
    try:
        out = subprocess.run(["dpkg-query", "-W", "-f=${Version}", "mrpt-apps"], capture_output=True, text=True)
        return out.stdout.strip() or "?"
    except OSError:
        return "?"


if __name__ == "__main__":
    sys.exit(main())
