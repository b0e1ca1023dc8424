"""benchmarks/results_figures.py: the RR curves read from eval JSONs (GRIP and its T0), the match drawing
(inliers green from the pixel to the ground truth's projection, outliers red), and the curve PNG."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import load_benchmark_script


@pytest.fixture(scope="module")
def figures():
    return load_benchmark_script("results_figures")


def test_curves_of_a_stage2_eval_give_grip_and_its_t0(figures):
    grip = {"2": 10.0, "10": 60.0}
    t0 = {"2": 0.0, "10": 40.0}
    stage2 = {"rr_curve": grip, "T0": {"rr_curve": t0}, "config": {"initial_pose": "stage1"}}
    assert figures.curves_of("GRIP", stage2) == [("GRIP", grip), ("GRIP: stage 1, its T0", t0)]
    noisy = {**stage2, "config": {"initial_pose": {"rotation_deg": 2.0, "translation_cm": 5.0}}}
    assert figures.curves_of("GRIP", noisy)[1][0] == "T0 = ground truth + 2° / 5 cm"
    assert figures.curves_of("stage 1", {"rr_curve": t0}) == [("stage 1", t0)]


def test_draw_matches_colours_inliers_green_and_outliers_red(figures):
    K = np.array([[50.0, 0, 32], [0, 50.0, 24], [0, 0, 1]])
    T = np.eye(4)
    points = np.array([[0.0, 0.0, 2.0], [0.4, 0.2, 2.0]])  # project to (32, 24) and (42, 29)
    pixels = np.array([[32.0, 24.0], [10.0, 40.0]])  # the first on its projection, the second far off
    rgb = np.full((48, 64, 3), 100, np.uint8)
    out = figures.draw_matches(rgb, pixels, points, np.array([1.0, 0.5]), np.array([True, False]), K, T, 10)
    assert out.shape == rgb.shape and out.dtype == np.uint8
    g = out[24, 32]
    assert g[1] > 200 and g[0] < 100  # green dot at the inlier's pixel
    r = out[40, 10]
    assert r[0] > 200 and r[1] < 100  # red dot at the outlier's pixel
    mid = out[34 - 1 : 34 + 2, 25 - 1 : 25 + 2].reshape(-1, 3)  # on the segment to its projection (42, 29)
    assert (mid[:, 0] > 150).any()
    assert np.array_equal(out[5, 60], (0.6 * rgb[5, 60]).astype(np.uint8))  # the rest is the dimmed image
    only_best = figures.draw_matches(
        rgb, pixels, points, np.array([1.0, 0.5]), np.array([True, False]), K, T, 1
    )
    assert np.array_equal(
        only_best[40, 10], (0.6 * rgb[40, 10]).astype(np.uint8)
    )  # the lower score not drawn


def test_curve_png_is_written(figures, tmp_path):
    pytest.importorskip("matplotlib")
    png = tmp_path / "rr.png"
    figures.plot_curves([("GRIP", {"2": 10.0, "5": 30.0, "10": 60.0})], "title", png)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
