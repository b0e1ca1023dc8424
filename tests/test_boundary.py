"""The torch-free boundary: importing the core (and every torch-free module) never imports torch."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _modules(package: str) -> list[str]:
    out = []
    for path in sorted((ROOT / package).rglob("*.py")):
        rel = path.relative_to(ROOT).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__main__":  # runs the CLI (and exits) when imported
            continue
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out.append(".".join(parts))
    return out


def test_importing_grip_does_not_import_torch():
    mods = _modules("grip") + _modules("service")
    code = "import sys, importlib\n" + "".join(f"importlib.import_module({m!r})\n" for m in mods)
    code += "bad = [m for m in sys.modules if m.split('.')[0] == 'torch']\nassert not bad, bad\n"
    code += f"print('imported', {len(mods)})\n"
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert res.returncode == 0, res.stdout + res.stderr
    assert f"imported {len(mods)}" in res.stdout  # every module imported (none exited early)
    assert "service.app" in mods and "grip.runtime.engine" in mods


def test_no_torch_import_statements_in_core():
    hits = []
    for pkg in ("grip", "service"):
        for path in (ROOT / pkg).rglob("*.py"):
            for i, line in enumerate(path.read_text().splitlines(), 1):
                s = line.strip()
                if s.startswith(("import torch", "from torch")):
                    hits.append(f"{path.relative_to(ROOT)}:{i}")
    assert not hits, hits


def test_cli_help_runs():
    res = subprocess.run(
        [sys.executable, "-m", "grip.cli", "--help"], cwd=ROOT, capture_output=True, text=True
    )
    assert res.returncode == 0 and "data synth" in res.stdout
