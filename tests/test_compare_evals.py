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
