"""The built wheel carries the default bundle (setup.py's build_py -> grip/_default_bundle/) and registers
outside the repository: build it from the checkout's files, check its contents and size, install it into a
fresh virtual environment without torch (its runtime dependencies from PyPI / pip's cache, pinned to this
environment's versions), and run ``grip register`` on the real SUN3D pair from a folder outside the
checkout."""

from __future__ import annotations

import importlib.metadata
import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from grip.runtime.bundle import REPO_BUNDLE, default_bundle

ROOT = Path(__file__).resolve().parents[1]
RESPONSE_KEYS = {"success", "pose", "num_correspondences", "num_inliers", "inlier_ratio", "stage1", "stage2",
                 "timings_ms", "model"}  # fmt: skip
MAX_WHEEL_MB = 20.0


def test_default_bundle_prefers_the_packaged_copy(tmp_path):
    packaged, repo = tmp_path / "pkg", tmp_path / "repo"
    assert default_bundle(packaged, repo) == repo  # a checkout / an editable install
    packaged.mkdir()
    (packaged / "manifest.json").write_text("{}")
    assert default_bundle(packaged, repo) == packaged  # an installed wheel


def _run(cmd: list[str], **kw) -> subprocess.CompletedProcess:
    done = subprocess.run(cmd, capture_output=True, text=True, **kw)
    assert done.returncode == 0, f"{cmd}\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    return done


def _checkout_copy(dst: Path) -> Path:
    """The files a clone would build from (tracked, plus new files git does not ignore)."""
    listed = _run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=ROOT).stdout
    for name in filter(None, listed.split("\0")):
        src = ROOT / name
        if src.is_file():
            (dst / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / name)
    return dst


def _pins(wheel: Path) -> list[str]:
    """``name==version`` of this environment for the wheel's runtime dependencies (the same wheels as here,
    often from pip's cache)."""
    with zipfile.ZipFile(wheel) as z:
        meta = next(n for n in z.namelist() if n.endswith(".dist-info/METADATA"))
        lines = z.read(meta).decode().splitlines()
    names = [ln.split(":", 1)[1].split(";")[0].strip() for ln in lines if ln.startswith("Requires-Dist:")]
    pins = []
    for spec in names:
        if "extra ==" in spec:
            continue
        name = spec.split(">")[0].split("=")[0].split("<")[0].split("[")[0].strip()
        try:
            pins.append(f"{name}=={importlib.metadata.version(name)}")
        except importlib.metadata.PackageNotFoundError:
            pass
    return pins


@pytest.mark.slow
def test_wheel_carries_the_default_bundle_and_registers_without_torch(tmp_path):
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("needs the git checkout")
    pytest.importorskip("setuptools")
    pytest.importorskip("wheel")
    src = _checkout_copy(tmp_path / "src")
    dist = tmp_path / "dist"
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(dist),
          str(src)])  # fmt: skip
    (wheel,) = dist.glob("grip_i2p-*.whl")

    # contents: the default bundle as package data, nothing of tests / data / weights, a bounded size
    manifest = json.loads((REPO_BUNDLE / "manifest.json").read_text())
    listed = [*manifest["stages"].values(), *(manifest[k] for k in ("card", "selection") if k in manifest)]
    expected = {"manifest.json", *(e["file"] for e in listed)}
    with zipfile.ZipFile(wheel) as z:
        names = z.namelist()
        packaged = {n.split("/")[-1] for n in names if n.startswith("grip/_default_bundle/")}
        assert packaged == expected
        for name in expected:
            assert z.read(f"grip/_default_bundle/{name}") == (REPO_BUNDLE / name).read_bytes()
    tops = {n.split("/")[0] for n in names if ".dist-info/" not in n}
    # the installed top-level names: the four packages only (no generic "tools", no data / weights / tests)
    assert tops == {"grip", "model", "export", "service"}, tops
    heavy = [n for n in names if n.endswith((".onnx", ".safetensors", ".npy", ".ply", ".png", ".jpg"))]
    assert sorted(heavy) == sorted(f"grip/_default_bundle/{n}" for n in expected if n.endswith(".onnx"))
    size_mb = wheel.stat().st_size / 2**20
    assert size_mb < MAX_WHEEL_MB, size_mb

    # a fresh venv without torch: the wheel and its runtime dependencies only
    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", str(venv)])
    py = venv / "bin" / "python"
    (tmp_path / "pins.txt").write_text("\n".join(_pins(wheel)) + "\n")
    pins = tmp_path / "pins.txt"
    _run([str(py), "-m", "pip", "install", "-q", "--disable-pip-version-check", "-c", str(pins), str(wheel)])
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    no_torch = subprocess.run([str(py), "-c", "import torch"], capture_output=True, text=True, env=env)
    assert no_torch.returncode != 0 and "No module named 'torch'" in no_torch.stderr
    where = _run(
        [str(py), "-c", "import grip.runtime.bundle as b; print(b.DEFAULT_BUNDLE)"], env=env, cwd=tmp_path
    )
    assert Path(where.stdout.strip()) == venv / "lib" / f"python{sys.version_info[0]}.{sys.version_info[1]}" \
        / "site-packages" / "grip" / "_default_bundle"  # fmt: skip

    # grip register on the real SUN3D pair from outside the checkout, with the default bundle
    from grip.data.samples import sun3d_pair

    image, cloud, K, _ = sun3d_pair()
    work = tmp_path / "elsewhere"
    work.mkdir()
    shutil.copy(image, work / "image.png")
    np.save(work / "cloud.npy", cloud)
    intr = f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}"
    grip = str(venv / "bin" / "grip")
    done = _run([grip, "register", "--image", "image.png", "--cloud", "cloud.npy", "--intrinsics", intr,
                 "--threads", "1", "--json", "full.json"], env=env, cwd=work)  # fmt: skip
    out = json.loads(done.stdout)
    assert set(out) - {"reason"} == RESPONSE_KEYS
    assert (
        out["model"]["sha256"] == manifest["model"]["sha256"]
        and out["model"]["name"] == manifest["model"]["name"]
    )
    assert isinstance(out["success"], bool) and out["num_correspondences"] > 0
    assert out["timings_ms"]["total"] > 0
    full = json.loads((work / "full.json").read_text())
    assert len(full["correspondences"]["pixels"]) == out["num_correspondences"]
