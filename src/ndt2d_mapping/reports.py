"""The numbers the tools report, named once: each metric's key, its long label (the
terminal tables of evaluate_map and the demo), its short label (the Markdown tables of
the experiments) and its format; and the two ways they are printed."""
from __future__ import annotations

import math
import os
from typing import Dict, List, Mapping, Sequence, Tuple

# key: (long label, short label, format)
METRICS: Dict[str, Tuple[str, str, str]] = {
    "cells": ("cells (drawn)", "cells", "{:,d}"),
    "precision_5cm": ("cell means within 0.05 m of a surface", "≤5 cm", "{:.1%}"),
    "precision_10cm": ("cell means within 0.10 m of a surface", "≤10 cm", "{:.1%}"),
    "mean_distance": ("mean distance of a cell mean to a surface [m]", "mean [m]", "{:.3f}"),
    "p95_distance": ("95th percentile of that distance [m]", "p95 [m]", "{:.3f}"),
    "coverage": ("visible surface inside some 3-sigma ellipse", "coverage", "{:.1%}"),
    "orientation_error_deg": ("median orientation error of elongated cells [deg]", "orient. [°]", "{:.2f}"),
    "ghosts": ("cells with no true surface inside (ghosts)", "ghosts", "{:.1%}"),
    "map_bytes": ("map bytes", "map bytes", "{:,d}"),
    "occupancy_bytes": ("0.05 m occupancy grid of the same area, bytes", "grid bytes", "{:,d}"),
    "memory_ratio": ("occupancy grid / map", "grid/map bytes", "{:.1f}×"),
    "points": ("held-out points (odd scans)", "points", "{:,d}"),
    "inside_share": ("inside some cell's 3-sigma ellipse", "held-out", "{:.1%}"),
    "held_out": ("held-out points inside some cell's 3-sigma ellipse", "held-out", "{:.1%}"),
    "mean_score": ("mean NDT score exp(-d^2/2)", "score", "{:.3f}"),
    "route_time": ("time to drive the route [s]", "time [s]", "{:.0f}"),
    "scans": ("scans", "scans", "{:d}"),
    "ate": ("ATE after SE(2) alignment [m]", "ATE [m]", "{:.3f}"),
    "ate_max": ("largest ATE [m]", "ATE max [m]", "{:.2f}"),
    "relation_m": ("mean relation error [m]", "relation [m]", "{:.3f}"),
    "relation_deg": ("mean relation error [deg]", "relation [°]", "{:.2f}"),
    "loops": ("loop closures kept", "loops", "{:d}"),
    "loops_closed": ("loop closures kept", "loops", "{:d}"),
    "scans_per_second": ("scans per second", "scans/s", "{:.0f}"),
}


def rows(*keys: str, short: bool = False) -> List[Tuple[str, str, str]]:
    """(key, label, format) of ``keys``."""
    return [(key, METRICS[key][1 if short else 0], METRICS[key][2]) for key in keys]


def formatted(value, spec: str) -> str:
    """``value`` in ``spec``; n/a for a missing or NaN value."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "n/a"
    return spec.format(int(value) if "d}" in spec else value)


def text_table(values: Mapping[str, float], table: Sequence[Tuple[str, str, str]], title: str = "") -> str:
    """Label and value, one metric a line (the terminal's tables)."""
    width = max(len(label) for _, label, _ in table)
    lines = [title] if title else []
    for key, label, spec in table:
        lines.append("  {:<{w}}  {:>12}".format(label, formatted(values.get(key), spec), w=width))
    return "\n".join(lines)


def markdown_table(records: Sequence[Mapping[str, object]], leading: Sequence[Tuple[str, str]],
                   table: Sequence[Tuple[str, str, str]]) -> str:
    """One row per record: the ``leading`` (key, heading) columns as text, then the metrics."""
    head = "| " + " | ".join([heading for _, heading in leading] + [label for _, label, _ in table]) + " |"
    lines = [head, "|" + "---|" * (len(leading) + len(table))]
    for record in records:
        cells = [str(record.get(key, "")) for key, _ in leading] + \
            [formatted(record.get(key), spec) for key, _, spec in table]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def replace_section(path: str, begin: str, end: str, body: str, header: str = "") -> None:
    """Put ``body`` between the ``begin`` and ``end`` markers of the Markdown file ``path``
    (appended with its markers when they are not there; a new file starts with
    ``header``); the rest of the file stays as it is (the hand-written parts)."""
    from .safe_write import checked_write

    text = open(path).read() if os.path.exists(path) else header
    block = "{}\n{}\n{}".format(begin, body.rstrip("\n"), end)
    if begin in text and end in text:
        head, rest = text.split(begin, 1)
        text = head + block + rest.split(end, 1)[1]
    else:
        text = text.rstrip("\n") + ("\n\n" if text.strip() else "") + block + "\n"
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with checked_write(path) as stream:
        stream.write(text)
