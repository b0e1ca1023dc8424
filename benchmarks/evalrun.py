"""Run ``grip eval ... --json OUT`` in a subprocess (one thread) unless OUT exists; return its JSON.
Shared by the benchmark scripts that tabulate many evaluations."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path


def grip_eval(checkpoint: str, bench: Path, split: str, out: Path, *flags: str, force: bool = False) -> dict:
    """``grip eval --checkpoint CHECKPOINT --bench BENCH --split SPLIT FLAGS... --json OUT`` -> the JSON."""
    if force or not out.is_file():
        out.parent.mkdir(parents=True, exist_ok=True)
        cmd = [sys.executable, "-m", "grip.cli", "eval", "--checkpoint", str(checkpoint), "--bench",
               str(bench), "--split", split, "--threads", "1", "--json", str(out), *flags]  # fmt: skip
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return json.loads(out.read_text())
