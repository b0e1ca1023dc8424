"""`make demo` runs the data pipeline end to end (small sizes here)."""

import json

from grip import demo


def test_demo_builds_preview_and_benchmark(tmp_path, capsys):
    assert demo.main(["--out", str(tmp_path), "--frames", "26", "--size", "160x120"]) == 0
    assert (tmp_path / "preview.png").stat().st_size > 1000
    summary = json.loads((tmp_path / "bench" / "summary.json").read_text())
    assert sum(s["pairs"] for s in summary["splits"].values()) > 0
    assert "pairs per split" in capsys.readouterr().out
