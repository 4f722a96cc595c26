"""robustness: SLAM on every recorded log × seed × odometry error model, scored against
the logs' corrected poses; a success table, JSON and CSV rows, and a grid of map
pictures per model.

    robustness                                   # ../shared/datasets, 10 seeds, every model (hours)
    robustness --quick                           # 3 seeds; moderate, pr_moderate, pr_bad, bad, none, laser
    robustness --logs ../shared/datasets/csail-corrected.log.gz --seeds 1 2 3 --models moderate bad
    robustness --compare docs/robustness_baseline.json   # the change per log x model against a saved run
    robustness --write-docs --json docs/robustness_baseline.json   # docs/robustness.md + figures

Each run: the corrected log made raw with drifting odometry (corrupt_odometry's models,
the seed), mapped with the default preset, its trajectory scored against the corrected
poses: ATE (RMSE after SE(2) alignment), relation error at k = 1 (m, deg), scans/s of
the mapping alone.  A run succeeds when its ATE is under 0.30 m (moderate-class models:
low, moderate, pr_moderate and gentler PR sweeps) or 0.50 m (bad, pr_bad, rougher PR
sweeps, laser only).  Models: moderate, bad (and low): the package's levels;
pr_moderate, pr_bad, pr_a<alpha1> (the Probabilistic Robotics model, alpha = alpha1 x
(1, 0.2, 0.6, 0.2), pr_moderate's bias and scale); none (the corrected poses as
odometry: the log's floor); laser (no odometry).  none and laser run once per log.
"""
from __future__ import annotations

import argparse
import csv
import datetime
import json
import math
import multiprocessing
import os
import platform
import subprocess
import sys
import time
from typing import Dict, List, Optional, Sequence

from .. import robustness as rb
from ..reports import replace_section
from ..resources import package_path

DEFAULT_FOLDER = os.path.join("..", "shared", "datasets")
DEFAULT_OUTPUT = os.path.join("maps", "robustness")
DOC = package_path("docs", "robustness.md")
BEGIN, END = "<!-- robustness: begin -->", "<!-- robustness: end -->"
MAX_PNG_BYTES = 300_000


# ------------------------------------------------------------------ the workers
_PRESET = rb.DEFAULT_PRESET


def _init_worker(preset: str) -> None:
    """Each worker imports the mapping once (not once per run)."""
    global _PRESET
    _PRESET = preset
    rb.import_mapping()


def _run(job: rb.Job) -> Dict[str, object]:
    started = time.perf_counter()
    row = rb.run_job(job, _PRESET)
    row["wall_time"] = time.perf_counter() - started
    return row


def _key(row) -> tuple:
    return row["log"], row["model"], int(row["seed"])


def _tile_path(folder: str, row) -> str:
    return os.path.join(folder, "tiles", "{}_{}_{}.npz".format(*_key(row)))


def load_done(folder: str) -> List[Dict[str, object]]:
    """The rows an interrupted run of ``folder`` finished (rows.jsonl), with their tiles."""
    path = os.path.join(folder, "rows.jsonl")
    rows = []
    if os.path.exists(path):
        with open(path) as stream:
            for line in stream:
                if line.strip():
                    row = json.loads(line)
                    for key in ("ate", "ate_max", "relation_m", "relation_deg", "relation_all_m", "relation_all_deg",
                                "odometry_ate", "odometry_relation_m", "odometry_relation_deg", "scans_per_second"):
                        if row.get(key) is None:
                            row[key] = math.nan
                    tile = _tile_path(folder, row)
                    if os.path.exists(tile):
                        row["_tile"] = rb.load_tile(tile)
                    rows.append(row)
    return rows


def run_all(jobs: Sequence[rb.Job], processes: int, preset: str, scans: Dict[str, int],
            folder: Optional[str] = None, done_rows: Sequence[Dict[str, object]] = ()) -> List[Dict[str, object]]:
    """Every job, ``processes`` at a time (1: in this process); progress and an ETA,
    weighted by the logs' scan counts, on stderr.  Each finished row is appended to
    ``folder``/rows.jsonl (its tile to tiles/), so that ``--resume`` can go on after an
    interruption; jobs with a row in ``done_rows`` are not run again."""
    from ..progress import Progress

    finished = {_key(r): r for r in done_rows}
    todo = [job for job in jobs if (rb.log_name(job.log), job.model, job.seed) not in finished]
    total = sum(scans.get(job.log, 1) for job in todo)
    bar = Progress("robustness", total, unit=" scans")
    rows: List[Dict[str, object]] = [r for r in done_rows
                                     if any((rb.log_name(j.log), j.model, j.seed) == _key(r) for j in jobs)]
    done = 0
    started = time.monotonic()
    if folder:
        os.makedirs(os.path.join(folder, "tiles"), exist_ok=True)
    if rows:
        print("robustness: {} runs done before (--resume), {} to go".format(len(rows), len(todo)), file=sys.stderr)
    jobs, count = todo, len(rows) + len(todo)

    def report(row, job):
        nonlocal done
        if folder:
            with open(os.path.join(folder, "rows.jsonl"), "a") as stream:
                stream.write(json.dumps(rb.json_safe({k: v for k, v in row.items() if not k.startswith("_")})) + "\n")
            if row.get("_tile"):
                rb.save_tile(_tile_path(folder, row), row["_tile"])
        done += scans.get(job.log, 1)
        elapsed = time.monotonic() - started
        eta = elapsed / done * (total - done) if done else 0.0
        print("  [{}/{}] {:<16} {:<12} seed {:<3} ATE {:>8} m, relation {:>7} m / {:>6} deg, {:>4} scans/s{}  "
              "(elapsed {:.0f} min, eta {:.0f} min)".format(
                  len(rows), count, row["log"], row["model"], row["seed"], rb._fmt(row["ate"], "{:.3f}"),
                  rb._fmt(row["relation_m"], "{:.4f}"), rb._fmt(row["relation_deg"], "{:.3f}"),
                  rb._fmt(row["scans_per_second"], "{:.0f}"), "  ERROR " + row["error"] if row.get("error") else "",
                  elapsed / 60, eta / 60), file=sys.stderr, flush=True)
        bar.update(done)

    # The longest logs first, so that the workers finish together.
    order = sorted(range(len(jobs)), key=lambda i: -scans.get(jobs[i].log, 1))
    ordered = [jobs[i] for i in order]
    if processes <= 1:
        _init_worker(preset)
        for job in ordered:
            rows.append(_run(job))
            report(rows[-1], job)
    else:
        for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ.setdefault(name, "1")     # one core per run: scans/s stays each run's own
        with multiprocessing.get_context("spawn").Pool(processes, _init_worker, (preset,)) as pool:
            for index, row in pool.imap_unordered(_indexed, list(enumerate(ordered))):
                rows.append(row)
                report(row, ordered[index])
    bar.close()
    return rows


def _indexed(item):
    index, job = item
    return index, _run(job)


# ------------------------------------------------------------------ the pictures
def draw_grids(rows: Sequence[Dict[str, object]], models: Sequence[str], folder: str, k: float = 3.0,
               tile_size: float = 2.3) -> List[str]:
    """One PNG per model in ``folder`` (robustness_<model>.png): a row per log, a tile per
    drawn seed (the map's k·σ ellipses in blue, the estimated trajectory in orange over
    the true one in grey, both in the truth's frame after the ATE's alignment), titled
    with log, seed and ATE.  Returns the paths written."""
    from ..viz import use_backend

    use_backend(False)
    import matplotlib.pyplot as plt
    from matplotlib.collections import EllipseCollection

    os.makedirs(folder, exist_ok=True)
    written = []
    for name in models:
        tiles = [r for r in rows if r["model"] == name and r.get("_tile")]
        if not tiles:
            continue
        logs = list(dict.fromkeys(r["log"] for r in tiles))
        per_log = max(sum(1 for r in tiles if r["log"] == log) for log in logs)
        # A row per log and a column per seed; one run per log (none, laser): up to 4 logs a row.
        columns = per_log if per_log > 1 else min(len(tiles), 4)
        rows_needed = len(logs) if per_log > 1 else int(math.ceil(len(tiles) / columns))
        places = []
        for i, log in enumerate(logs):
            for j, row in enumerate([r for r in tiles if r["log"] == log]):
                places.append(((i, j) if per_log > 1 else divmod(len(places), columns), row))
        figure, axes = plt.subplots(rows_needed, columns,
                                    figsize=(tile_size * columns, tile_size * rows_needed + 0.45), dpi=90,
                                    squeeze=False)
        for ax in axes.flat:
            ax.axis("off")
        for (i, j), row in places:
            ax, tile = axes[i, j], row["_tile"]
            truth, estimate = tile["truth_xy"], tile["estimate_xy"]
            offsets, widths, heights, angles = tile["ellipses"].ellipses(k)
            ax.add_collection(EllipseCollection(widths, heights, angles, units="xy", offsets=offsets,
                                                offset_transform=ax.transData, facecolors=(0.12, 0.35, 0.75, 0.6),
                                                edgecolors="none"))
            ax.plot(truth[:, 0], truth[:, 1], "-", color="0.55", linewidth=0.5)
            ax.plot(estimate[:, 0], estimate[:, 1], "-", color="tab:orange", linewidth=0.5)
            box = _bounds(truth, offsets)
            ax.set_xlim(box[0], box[2])
            ax.set_ylim(box[1], box[3])
            ax.set_aspect("equal")
            ax.set_title("{} s{} ATE {} m".format(row["log"], row["seed"], rb._fmt(row["ate"], "{:.2f}")),
                         fontsize=6.5, color="black" if row.get("success") else "tab:red")
        figure.suptitle("{}: map (blue), estimate (orange), truth (grey)\nred title: ATE over {:.2f} m".format(
            name, tiles[0]["target"]), fontsize=7)
        height = tile_size * rows_needed + 0.45
        figure.tight_layout(pad=0.3, h_pad=0.4, w_pad=0.2, rect=(0, 0, 1, 1 - 0.42 / height))   # room for the title
        path = os.path.join(folder, "robustness_{}.png".format(name))
        _save_small_png(figure, path)
        plt.close(figure)
        written.append(path)
    return written


def _bounds(truth, offsets):
    import numpy as np

    points = np.vstack([truth, offsets]) if len(offsets) else truth
    low, high = np.percentile(points, 0.5, axis=0), np.percentile(points, 99.5, axis=0)
    t_low, t_high = truth.min(axis=0), truth.max(axis=0)
    low, high = np.minimum(low, t_low), np.maximum(high, t_high)
    side = float(max(high - low)) * 1.05 + 1.0
    centre = (low + high) / 2
    return centre[0] - side / 2, centre[1] - side / 2, centre[0] + side / 2, centre[1] + side / 2


def _save_small_png(figure, path: str) -> None:
    """Write the figure as a PNG under MAX_PNG_BYTES: a palette of 64 colours when the
    full-colour one is larger (maps are a few colours)."""
    import io

    from ..safe_write import checked_write

    buffer = io.BytesIO()
    figure.savefig(buffer, format="png")
    data = buffer.getvalue()
    if len(data) > MAX_PNG_BYTES:
        from PIL import Image

        image = Image.open(io.BytesIO(data)).convert("RGB").quantize(64)
        out = io.BytesIO()
        image.save(out, format="PNG", optimize=True)
        data = out.getvalue()
    with checked_write(path, "wb") as stream:
        stream.write(data)


# ------------------------------------------------------------------ files
def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as stream:
            names = [line.split(":", 1)[1].strip() for line in stream if line.startswith("model name")]
        if names:
            cpu = names[0]
    except OSError:
        pass
    return "{}, {} cores, Python {}".format(cpu, os.cpu_count(), platform.python_version())


def git_commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=package_path(), capture_output=True,
                              text=True, timeout=10).stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def write_json(path: str, meta, rows, cells, floor) -> None:
    from ..safe_write import checked_write

    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    clean = [{k: (round(v, 6) if isinstance(v, float) and math.isfinite(v) else v) for k, v in r.items()
              if not k.startswith("_")} for r in rows]
    document = {"meta": meta, "cells": [c.as_dict() for c in cells], "floors": floor, "rows": clean}
    with checked_write(path) as stream:
        json.dump(rb.json_safe(document), stream, indent=1)
        stream.write("\n")


CSV_COLUMNS = ("log", "model", "seed", "class", "target", "success", "ate", "ate_max", "relation_m", "relation_deg",
               "relation_all_m", "relation_all_deg", "odometry_ate", "odometry_relation_m", "odometry_relation_deg",
               "scans", "scans_per_second", "seconds", "loops",
               "cells", "wall_time", "error")


def write_csv(path: str, rows) -> None:
    from ..safe_write import checked_write

    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with checked_write(path) as stream:
        writer = csv.DictWriter(stream, CSV_COLUMNS, extrasaction="ignore")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: row.get(k) for k in CSV_COLUMNS})


def write_docs(path: str, meta, cells, floor, models, figures: Sequence[str]) -> None:
    lines = [
        "## Results: the default preset on seven real logs",
        "",
        "Generated by `{}` on {} ({}; code {}), {} runs in {:.0f} min with {} jobs in parallel. The logs are the "
        "corrected CARMEN logs of `../shared/datasets` (not part of the repository); each run makes one raw with "
        "drifting odometry (`corrupt_odometry`'s models, seeds {}), maps it with the `{}` preset and scores the "
        "trajectory against the corrected poses.".format(
            meta["command"], meta["date"], meta["machine"], meta["commit"], meta["runs"], meta["wall_time"] / 60,
            meta["jobs"], ", ".join(str(s) for s in meta["seeds"]), meta["preset"]),
        "",
    ]
    if meta.get("notes"):
        lines += [meta["notes"], ""]
    lines += [
        "*ATE*: RMS distance of the estimated laser poses from the true ones after the SE(2) alignment (m); "
        "*success*: share of runs with an ATE under the model's target (0.30 m for the moderate class: moderate, "
        "pr_moderate and the gentler PR sweeps; 0.50 m for bad, pr_bad, the rougher sweeps and laser only); "
        "*relation k=1*: median over the runs of the mean translational / rotational error of the relative pose of "
        "consecutive scans (Kümmerle et al. 2009; `run_experiments --logs` pools k = 1, 2, 5, 10, given in the JSON "
        "as relation_all); *scans/s*: the mapping alone (the log read beforehand), median; *odometry alone*: the ATE "
        "of the raw odometry the run was given.",
        "",
        "Models:",
        "",
    ]
    lines += ["- `{}`: {}".format(name, rb.model_description(name)) for name in models]
    lines += ["", rb.markdown_table(cells), "", "### The floor per log", "",
              "The `none` run (the corrected poses as odometry, then SLAM): what the mapping itself adds to perfect "
              "odometry. A relation error near the floor is as good as the data allows.", "",
              rb.floor_table(floor), "", "### The maps", ""]
    for figure in figures:
        name = os.path.splitext(os.path.basename(figure))[0]
        lines += ["![{}](figures/{})".format(name, os.path.basename(figure)), ""]
    replace_section(path, BEGIN, END, "\n".join(lines), "# Robustness of SLAM to odometry error\n\n")


# ------------------------------------------------------------------ main
def parse_seeds(values: Sequence[str]) -> List[int]:
    """``--seeds 10`` → 0 … 9; ``--seeds 1 4 7`` → those."""
    numbers = [int(v) for v in values]
    if len(numbers) == 1:
        if numbers[0] < 1:
            raise ValueError("--seeds N needs N >= 1")
        return list(range(numbers[0]))
    return numbers


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="robustness", description=__doc__.split("\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    p.add_argument("--folder", default=DEFAULT_FOLDER,
                   help="folder of corrected logs (*-corrected.log.gz) (default: %(default)s)")
    p.add_argument("--logs", nargs="+", metavar="LOG", help="these corrected logs instead of the folder's")
    p.add_argument("--seeds", nargs="+", default=["10"], metavar="N",
                   help="one number N: seeds 0..N-1; several: those seeds (default: 10)")
    p.add_argument("--models", nargs="+", metavar="MODEL",
                   help="models to run (default: moderate, the PR sweep, pr_bad, bad, none, laser)")
    p.add_argument("--sweep", nargs="+", type=float, default=list(rb.DEFAULT_SWEEP), metavar="ALPHA1",
                   help="alpha1 values of the PR sweep (default: %(default)s)")
    p.add_argument("--quick", action="store_true", help="3 seeds; models " + ", ".join(rb.QUICK_MODELS))
    p.add_argument("--few-seeds", nargs="+", default=[], metavar="LOG=N",
                   help="fewer seeds for some logs, e.g. freiburg-079=5 (the first N of --seeds)")
    p.add_argument("--preset", default=rb.DEFAULT_PRESET, help="mapping preset (default: %(default)s)")
    p.add_argument("--jobs", type=int, default=2, help="runs in parallel (default: %(default)s)")
    p.add_argument("--output", default=DEFAULT_OUTPUT,
                   help="folder for results.json, results.csv and the map grids (default: %(default)s)")
    p.add_argument("--json", help="also write the JSON here (e.g. docs/robustness_baseline.json)")
    p.add_argument("--report", metavar="DIR",
                   help="run nothing: the table, --json, the grids and --write-docs from a finished run's --output DIR")
    p.add_argument("--resume", action="store_true",
                   help="go on with an interrupted run of the same --output: its finished runs (rows.jsonl) are kept")
    p.add_argument("--compare", metavar="OLD_JSON", help="print the change per log x model against this run")
    p.add_argument("--no-figures", action="store_true", help="draw no map grids")
    p.add_argument("--write-docs", action="store_true",
                   help="write docs/robustness.md (its generated section) and docs/figures/robustness_*.png")
    p.add_argument("--docs", default=DOC, help=argparse.SUPPRESS)
    p.add_argument("--notes", default="", help="a paragraph to put in the docs under the header")
    return p


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    started, date = time.monotonic(), datetime.datetime.now().strftime("%Y-%m-%d %H:%M")
    old = None
    if args.compare:
        try:
            with open(args.compare) as stream:
                old = json.load(stream)["cells"]
        except (OSError, ValueError, KeyError) as error:
            print("robustness: error: --compare {}: {}".format(args.compare, error), file=sys.stderr)
            return 2
    if args.report:
        return report_only(args, old)
    try:
        seeds = parse_seeds(args.seeds if not (args.quick and args.seeds == ["10"]) else ["3"])
        models = args.models or (list(rb.QUICK_MODELS) if args.quick else rb.default_models(args.sweep))
        for name in models:
            rb.model_spec(name)
        few = {}
        for item in args.few_seeds:
            log, _, count = item.partition("=")
            few[log] = int(count)
    except ValueError as error:
        print("robustness: error: {}".format(error), file=sys.stderr)
        return 2
    if args.logs:
        logs = list(args.logs)
    else:
        if not os.path.isdir(args.folder):
            print("robustness: error: {}: no such folder (--folder, or --logs)".format(args.folder), file=sys.stderr)
            return 2
        logs = sorted(os.path.join(args.folder, n) for n in os.listdir(args.folder)
                      if n.endswith((".log", ".log.gz", ".clf", ".clf.gz")))
    missing = [path for path in logs if not os.path.isfile(path)]
    if missing or not logs:
        print("robustness: error: {}".format("{}: no such file".format(missing[0]) if missing else "no logs"),
              file=sys.stderr)
        return 2
    jobs = []
    for log in logs:
        jobs += rb.make_jobs([log], models, seeds[:few.get(rb.log_name(log), len(seeds))])
    scans = {log: rb.count_scans(log) for log in logs}
    print("robustness: {} runs ({} logs, seeds {}, models {}), {} at a time".format(
        len(jobs), len(logs), ", ".join(str(s) for s in seeds), ", ".join(models), args.jobs), file=sys.stderr)
    done_rows = load_done(args.output) if args.resume else []
    if not args.resume and os.path.exists(os.path.join(args.output, "rows.jsonl")):
        os.remove(os.path.join(args.output, "rows.jsonl"))
    rows = run_all(jobs, args.jobs, args.preset, scans, args.output, done_rows)
    order = {(rb.log_name(j.log), j.model, j.seed): i for i, j in enumerate(jobs)}
    rows.sort(key=lambda r: order.get(_key(r), len(order)))
    meta = {"command": "robustness " + " ".join(argv if argv is not None else sys.argv[1:]),
            "date": date, "machine": machine(), "commit": git_commit(),
            "runs": len(rows), "wall_time": time.monotonic() - started, "jobs": args.jobs, "seeds": seeds,
            "few_seeds": few, "models": models, "preset": args.preset, "logs": [os.path.basename(p) for p in logs],
            "targets": rb.TARGETS, "notes": args.notes}
    write_json(os.path.join(args.output, "results.json"), meta, rows, rb.summarise(rows, models), rb.floors(rows))
    write_csv(os.path.join(args.output, "results.csv"), rows)
    finish(args, meta, rows, models, old)
    print("robustness: {} runs in {:.0f} min; rows in {}".format(len(rows), meta["wall_time"] / 60, args.output),
          file=sys.stderr)
    return 0


def report_only(args, old) -> int:
    """``--report DIR``: no runs; the table, the files, the grids and the docs from a
    finished run's DIR/results.json and DIR/tiles."""
    path = os.path.join(args.report, "results.json")
    try:
        with open(path) as stream:
            saved = json.load(stream)
    except (OSError, ValueError) as error:
        print("robustness: error: --report: {}: {}".format(path, error), file=sys.stderr)
        return 2
    tiles = {_key(r): r for r in load_done(args.report)}
    rows = []
    for row in saved["rows"]:
        row = {k: (math.nan if v is None and k not in ("error",) else v) for k, v in row.items()}
        if _key(row) in tiles and "_tile" in tiles[_key(row)]:
            row["_tile"] = tiles[_key(row)]["_tile"]
        rows.append(row)
    meta = dict(saved["meta"])
    if args.notes:
        meta["notes"] = args.notes
    finish(args, meta, rows, meta["models"], old)
    return 0


def finish(args, meta, rows, models, old) -> None:
    """Print the tables; write --json, the grids and (--write-docs) the docs."""
    cells, floor = rb.summarise(rows, models), rb.floors(rows)
    print(rb.markdown_table(cells))
    if floor:
        print()
        print(rb.floor_table(floor))
    if old is not None:
        print()
        print(rb.compare(old, cells))
    if args.json:
        write_json(args.json, meta, rows, cells, floor)
    figures: List[str] = []
    if not args.no_figures:
        folder = os.path.join(os.path.dirname(os.path.abspath(args.docs)), "figures") if args.write_docs \
            else (args.report or args.output)
        figures = draw_grids(rows, models, folder)
    if args.write_docs:
        write_docs(args.docs, meta, cells, floor, models, figures)
        print("wrote {} and {} map grids".format(args.docs, len(figures)), file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
