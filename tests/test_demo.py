"""`make demo` runs the data pipeline end to end (small sizes here), then the service with the shipped bundle:
two registrations over HTTP (synthetic and SUN3D), their pictures, the service stopped."""

import json

from grip.cli import demo


def test_demo_builds_preview_and_benchmark(tmp_path, capsys):
    assert demo.main(["--out", str(tmp_path), "--frames", "26", "--size", "160x120"]) == 0
    assert (tmp_path / "preview.png").stat().st_size > 1000
    summary = json.loads((tmp_path / "bench" / "summary.json").read_text())
    assert sum(s["pairs"] for s in summary["splits"].values()) > 0
    out = capsys.readouterr().out
    assert "pairs per split" in out
    if "the service steps are skipped" not in out and "needs the serve extra" not in out:
        assert "synthetic: " in out and "SUN3D (real): " in out and "latency: " in out and "stopped" in out
        for name in ("synth-registration.png", "sun3d-registration.png"):
            assert (tmp_path / name).stat().st_size > 1000
        assert '"path": "/register", "status": 200' in (tmp_path / "service.log").read_text()
