"""benchmarks/compare_evals.py: pairs matched across shards, the paired IR difference and its error."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import load_benchmark_script


def _write(path: Path, entries: list[tuple[str, float, bool]]) -> str:
    pairs = [{"scene": "s", "image": im, "cloud": "c", "IR": ir, "registered": ok} for im, ir, ok in entries]
    path.write_text(json.dumps({"pairs": pairs}))
    return str(path)


def test_paired_difference_over_the_common_pairs_of_several_shards(tmp_path, capsys):
    ce = load_benchmark_script("compare_evals")
    rng = np.random.default_rng(0)
    ir_b = rng.uniform(0, 20, 9)
    ir_a = ir_b + rng.normal(0.5, 0.2, 9)
    reg_a = [i % 3 == 0 for i in range(9)]
    reg_b = [i % 4 == 0 for i in range(9)]
    names = [f"im{i}" for i in range(9)]
    # A in two shards plus one pair B never evaluated; B in one file
    a1 = _write(tmp_path / "a1.json", [(names[i], ir_a[i], reg_a[i]) for i in range(0, 9, 2)])
    odd = [(names[i], ir_a[i], reg_a[i]) for i in range(1, 9, 2)]
    a2 = _write(tmp_path / "a2.json", odd + [("x", 99.0, True)])
    b = _write(tmp_path / "b.json", [(names[i], ir_b[i], reg_b[i]) for i in range(9)])
    assert ce.main(["--a", f"new={a1},{a2}", "--b", f"old={b}", "--json", str(tmp_path / "r.json")]) == 0
    r = json.loads((tmp_path / "r.json").read_text())
    d = ir_a - ir_b
    assert r["pairs"] == 9 and r["only_a"] == 1 and r["only_b"] == 0
    assert r["IR_diff"] == pytest.approx(d.mean())
    assert r["IR_diff_se"] == pytest.approx(d.std(ddof=1) / 3.0)
    assert r["a"]["IR"] == pytest.approx(ir_a.mean())
    assert r["b"]["IR_se"] == pytest.approx(ir_b.std(ddof=1) / 3)
    assert r["a"]["registered"] == 3 and r["b"]["registered"] == 3  # i = 0, 3, 6 and i = 0, 4, 8
    assert r["registered_only_a"] == 2 and r["registered_only_b"] == 2
    out = capsys.readouterr().out
    assert f"new - old: IR {d.mean():+.2f} ± {d.std(ddof=1) / 3:.2f}" in out and "1 pairs only in new" in out


def test_bad_sides_are_named(tmp_path):
    ce = load_benchmark_script("compare_evals")
    a = _write(tmp_path / "a.json", [("im0", 1.0, False)])
    b = _write(tmp_path / "b.json", [("other", 1.0, False)])
    with pytest.raises(SystemExit, match="share no pair"):
        ce.main(["--a", f"a={a}", "--b", f"b={b}"])
    with pytest.raises(SystemExit, match="already read"):
        ce.main(["--a", f"a={a},{a}", "--b", f"b={b}"])
    with pytest.raises(SystemExit, match="NAME=EVAL.json"):
        ce.main(["--a", a, "--b", f"b={b}"])
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(SystemExit, match="bad.json: not a grip eval JSON"):
        ce.main(["--a", f"a={tmp_path / 'bad.json'}", "--b", f"b={b}"])


def test_failure_modes_bins_pairs_by_ir_with_their_recall(tmp_path, capsys):
    fm = load_benchmark_script("failure_modes")
    # IR %, registered, inliers, rmse: two nearly-all-wrong pairs, two right-but-imprecise, one good, IR 100
    rows = [
        (1.0, False, 3, 2.5),
        (4.0, False, 5, 1.9),
        (22.0, False, 90, 0.12),
        (25.0, True, 110, 0.08),
        (40.0, True, 150, 0.04),
        (100.0, True, 300, 0.01),
    ]
    pairs = [{"scene": "s", "image": f"im{i}", "cloud": "c", "IR": ir, "registered": ok, "num_inliers": n,
              "rmse": e} for i, (ir, ok, n, e) in enumerate(rows)]  # fmt: skip
    path = tmp_path / "a.json"
    path.write_text(json.dumps({"pairs": pairs}))
    assert fm.main([f"m={path}", "--edges", "0,5,20,30,100", "--json", str(tmp_path / "b.json")]) == 0
    b = json.loads((tmp_path / "b.json").read_text())["m"]
    assert [r["pairs"] for r in b] == [2, 0, 2, 2]  # IR 100 falls in the last, closed bin
    assert b[0]["RR"] == 0.0 and b[1]["RR"] is None and b[2]["RR"] == 50.0 and b[3]["RR"] == 100.0
    assert b[2]["inliers_median"] == 100 and b[2]["rmse_median"] == pytest.approx(0.10)
    assert "| 20–30 | 2 | 33 % | 50 |" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="ascending"):
        fm.main([f"m={path}", "--edges", "0,20,10"])
