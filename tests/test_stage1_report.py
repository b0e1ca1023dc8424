"""benchmarks/stage1_report.py: test rooms apart from the training rooms' test sequences; the identity
pose's RR."""

from __future__ import annotations

import json

import numpy as np
from conftest import load_benchmark_script

from grip import metrics
from grip.data import benchmark


def test_report_splits_test_rooms_and_scores_the_identity(tmp_path, capsys):
    from grip.data.toy import write_toy_bench

    bench = write_toy_bench(tmp_path / "bench", {"train": 1, "test": 2}, 64, 80)  # train: toy-a; test: a, b
    test_pairs = benchmark.load_pairs(bench, "test")
    # toy-a registered (rmse 1 cm), toy-b not; pair b's ground truth is made the identity to see it counted
    lines = (bench / "metadata" / "test.jsonl").read_text().splitlines()
    b = json.loads(lines[1])
    b["T_camera_from_cloud"] = np.eye(4).tolist()
    lines[1] = json.dumps(b)
    (bench / "metadata" / "test.jsonl").write_text("\n".join(lines) + "\n")
    results = [
        metrics.PairResult(
            p.scene, str(p.image.relative_to(bench)), str(p.cloud.relative_to(bench)), 100, ir, rmse
        )
        for p, ir, rmse in zip(test_pairs, (0.5, 0.05), (0.01, float("inf")))
    ]
    (tmp_path / "eval.json").write_text(json.dumps(metrics.aggregate(results)))
    out = tmp_path / "report.json"
    assert (
        load_benchmark_script("stage1_report").main(
            ["--bench", str(bench), "--eval", str(tmp_path / "eval.json"), "--json", str(out)]
        )
        == 0
    )
    rows = json.loads(out.read_text())
    names = ("test rooms (never trained on)", "test sequences of the training rooms", "all test pairs")
    rooms, seen, every = (rows[k] for k in names)
    assert (rooms["mean"]["pairs"], seen["mean"]["pairs"], every["mean"]["pairs"]) == (1, 1, 2)
    assert rooms["mean"]["RR"] == 0.0 and seen["mean"]["RR"] == 100.0 and every["mean"]["RR"] == 50.0
    assert rooms["identity_RR"] == 100.0 and seen["identity_RR"] == 0.0
    assert "| test rooms (never trained on) | 1 (1) |" in capsys.readouterr().out


def test_per_scene_table_has_a_row_per_scene_and_their_mean():
    report = load_benchmark_script("stage1_report")
    results = [
        metrics.PairResult("room-a", "a0.png", "a0.npy", 100, 0.5, 0.03),
        metrics.PairResult("room-a", "a1.png", "a1.npy", 100, 0.3, 0.08),
        metrics.PairResult("room-b", "b0.png", "b0.npy", 100, 0.1, float("inf")),
    ]
    lines = report.scene_table(metrics.aggregate(results)).splitlines()
    assert len(lines) == 2 + 2 + 1
    # room-a: IR 40 %, FMR (IR >= 5 %) 100 %, RR@10 cm 100 %, RR@5 cm 50 %; room-b registers nothing
    assert lines[2].startswith("| room-a | 2 | 40.0 | 100.0 | 100.0 | 50.0 |")
    assert lines[3].startswith("| room-b | 1 | 10.0 | 100.0 | 0.0 | 0.0 | – | – |")
    assert lines[4].startswith("| **mean over scenes** | 3 | 25.0 | 100.0 | 50.0 | 25.0 |")
