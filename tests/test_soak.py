"""benchmark --soak's arithmetic: growth rates fitted after start-up, the mapper's RSS
against its map's own data (the soak itself runs the demo: make soak)."""
import math

import pytest

from ndt2d_mapping.commands.benchmark import growth_per_minute, rss_bytes, soak_summary


def test_growth_rates_leave_out_start_up_and_separate_the_maps_data():
    samples = [{"minute": m, "rss": (100 + (30 if m else 0) + 2.6 * m) * 1e6, "keyframe_bytes": 0.1e6 * m,
                "map_bytes": 0.05e6 * m, "keyframes": 78 * m, "scans_received": 600 * m} for m in range(11)]
    summary = soak_summary(samples)
    assert summary["rss_mb_per_min"] == pytest.approx(2.6)
    assert summary["map_data_mb_per_min"] == pytest.approx(0.15)
    assert summary["other_mb_per_min"] == pytest.approx(2.45)
    assert summary["other_kb_per_scan"] == pytest.approx(2450 / 600)
    assert summary["other_kb_per_keyframe"] == pytest.approx(2450 / 78)
    assert math.isnan(growth_per_minute([1.0], [2.0]))


def test_rss_of_this_process():
    import os

    assert 1e6 < rss_bytes(os.getpid()) < 1e11
