"""benchmarks/guided_starts_sweep.py's scoring: the start guided_search would keep for each (k, d), and the
oracle over the first k starts."""

from __future__ import annotations

import pytest
from conftest import load_benchmark_script


def _run(support, registered, ir):
    return {"support": support, "registered": registered, "ir": ir}


def test_each_depth_keeps_the_start_with_the_most_support_after_it():
    gs = load_benchmark_script("guided_starts_sweep")
    # two starts, two passes: the second leads after pass 1, the first after pass 2 (and only it registers)
    a = _run([[5, 9], [7, 8]], [[False, True], [False, False]], [[0.1, 0.4], [0.2, 0.3]])
    # stage 1 found no pose: no starts, never registered
    b = _run([], [], [])
    # a tie keeps the first start
    c = _run([[4, 4], [4, 4]], [[False, False], [True, True]], [[0.0, 0.1], [0.5, 0.6]])
    runs = [a, b, c]
    assert gs.score(runs, 2, 2) == pytest.approx((100 / 3, 100 * (0.4 + 0 + 0.1) / 3, 200 / 3))
    assert gs.score(runs, 2, 1) == pytest.approx((0.0, 100 * (0.3 + 0 + 0.1) / 3, 200 / 3))
    assert gs.score(runs, 1, 1) == gs.score(runs, 1, 2) == pytest.approx((100 / 3, 100 * 0.5 / 3, 100 / 3))


def test_the_ranking_table_keeps_each_measures_best_start_after_the_last_pass():
    gs = load_benchmark_script("guided_starts_sweep")

    def start(support, inliers, matches, score_sum, support_score, registered, ir):
        return dict(zip(("support", "inliers", "matches", "score_sum", "support_score", "registered", "ir"),
                        ([[0, v] for v in x] for x in (support, inliers, matches, score_sum, support_score,
                                                        registered, ir))))  # fmt: skip

    # start 0: the most unguided support, registers; start 1: the most own inliers, best ratio, does not
    run = start([9, 5], [20, 40], [100, 100], [10.0, 30.0], [4.0, 3.0], [True, False], [0.5, 0.1])
    none = {key: [] for key in gs.RUN_KEYS}  # stage 1 found no pose
    table = {name: (rr, ir) for name, rr, ir in gs.ranking_table([run, none], 2)}
    assert table["unguided support (guided_search's)"] == pytest.approx((50.0, 25.0))
    assert table["own guided inliers"] == pytest.approx((0.0, 5.0))
    assert table["mean fine similarity of own inliers"] == pytest.approx((0.0, 5.0))  # 0.5 against 0.75
    assert table["fine similarity summed over unguided inliers"] == pytest.approx((50.0, 25.0))
    assert set(table) == set(gs.RANKINGS)
