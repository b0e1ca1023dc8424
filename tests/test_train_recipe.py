"""benchmarks/train_recipe.sh's resumable flow, with a stub in place of ``grip``: every step whose output
exists is skipped, a run short of its planned epochs is resumed with ``--resume``, a fresh one gets the
config (stage 2 with ``--init`` of stage 1's run)."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "train_recipe.sh"


def _run(tmp_path: Path) -> tuple[int, list[str], str]:
    calls = tmp_path / "calls.txt"
    stub = tmp_path / "grip"
    stub.write_text(f'#!/usr/bin/env bash\necho "$*" >> {calls}\n')
    stub.chmod(0o755)
    env = {**os.environ, "GRIP": str(stub), "RAW": str(tmp_path / "raw"), "BENCH": str(tmp_path / "bench"),
           "RUNS": str(tmp_path / "runs")}  # fmt: skip
    done = subprocess.run(["bash", str(SCRIPT)], cwd=ROOT, env=env, capture_output=True, text=True)
    lines = calls.read_text().splitlines() if calls.exists() else []
    calls.unlink(missing_ok=True)
    return done.returncode, lines, done.stdout + done.stderr


def _finished(run: Path, epochs: int, planned: int) -> None:
    run.mkdir(parents=True, exist_ok=True)
    (run / "summary.json").write_text(json.dumps({"epochs": epochs}))
    (run / "last.json").write_text(json.dumps({"config": {"train": {"epochs": planned}}}))
    (run / "last.safetensors").write_bytes(b"")


def test_recipe_skips_what_exists_and_resumes_what_is_unfinished(tmp_path):
    if not (ROOT / ".venv" / "bin" / "python").exists():
        pytest.skip("needs the project's .venv (the script's default PY)")
    rc, calls, out = _run(tmp_path)  # nothing there: synth, prepare, then stage 1 fresh (the stub trains
    assert rc == 3, out  # nothing, so the run is not done and the script stops asking for a rerun)
    assert (
        calls[0].startswith("data synth --out")
        and "--clutter 0" in calls[0]
        and calls[1].startswith("data prepare --format 7scenes")
    )
    assert "--overwrite" in calls[1]
    assert calls[2].startswith("train --config configs/cpu-e16.yaml") and "--stage 1" in calls[2]
    assert len(calls) == 3

    (tmp_path / "raw/synth-035/seq-03").mkdir(parents=True)
    (tmp_path / "raw/synth-035/seq-03/frame-000199.pose.txt").write_text("")
    (tmp_path / "bench/metadata").mkdir(parents=True)
    (tmp_path / "bench/summary.json").write_text("{}")
    (tmp_path / "bench/metadata/test.jsonl").write_text("")
    _finished(tmp_path / "runs/s1", epochs=5, planned=14)  # stopped by --max-hours
    rc, calls, out = _run(tmp_path)
    assert rc == 3 and len(calls) == 1 and "--resume" in calls[0] and "--stage 1" in calls[0], (calls, out)
    assert "skip synth" in out and "skip prepare" in out

    _finished(tmp_path / "runs/s1", epochs=14, planned=14)
    rc, calls, out = _run(tmp_path)
    assert rc == 3 and len(calls) == 1, (calls, out)
    assert "--stage 2" in calls[0] and f"--init {tmp_path / 'runs/s1'}" in calls[0]

    _finished(tmp_path / "runs/s2", epochs=14, planned=14)
    rc, calls, out = _run(tmp_path)
    assert rc == 0, out
    assert calls[0].startswith("export --checkpoint") and calls[1].startswith("eval --bundle")
    (tmp_path / "runs/bundle").mkdir(parents=True)
    (tmp_path / "runs/bundle/manifest.json").write_text("{}")
    (tmp_path / "runs/eval-test.json").write_text("{}")
    rc, calls, out = _run(tmp_path)
    assert rc == 0 and calls == [], calls  # everything there: nothing runs
