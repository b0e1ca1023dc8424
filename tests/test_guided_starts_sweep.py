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
