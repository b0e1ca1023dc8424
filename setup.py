"""setuptools hook that puts the default bundle into the built package (all metadata is in pyproject.toml).

``build_py`` copies ``weights/default.bundle`` (the files its manifest lists, sha256-checked)
into the build as the package data ``grip/_default_bundle/``, so a wheel carries it and ``grip register`` /
``grip serve`` work where the repository is not (grip.runtime.bundle.DEFAULT_BUNDLE prefers that copy). The
repository keeps the one copy under weights/; editable installs skip the copy and read it there. Building
without the bundle fails (set GRIP_WHEEL_WITHOUT_BUNDLE=1 for a wheel that needs --bundle / GRIP_BUNDLE).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

ROOT = Path(__file__).resolve().parent
SOURCE = ROOT / "weights" / "default.bundle"
TARGET = Path("grip") / "_default_bundle"


def bundle_files(bundle: Path) -> list[str]:
    """manifest.json and every file it lists (stage graphs, card), each checked against its sha256."""
    manifest = json.loads((bundle / "manifest.json").read_text())
    entries = [*manifest["stages"].values(), *(manifest[k] for k in ("card", "selection") if k in manifest)]
    names = ["manifest.json"]
    for entry in entries:
        path = bundle / entry["file"]
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
        if digest != entry["sha256"]:
            raise RuntimeError(f"{path}: sha256 {digest} differs from the manifest's; re-export the bundle")
        names.append(entry["file"])
    return names


class BuildPyWithBundle(build_py):
    """build_py, then the default bundle into ``<build_lib>/grip/_default_bundle/``."""

    def run(self) -> None:
        super().run()
        if getattr(self, "editable_mode", False):
            return  # editable installs read weights/ in the checkout
        if not (SOURCE / "manifest.json").is_file():
            if os.environ.get("GRIP_WHEEL_WITHOUT_BUNDLE") == "1":
                return
            raise RuntimeError(f"{SOURCE} is missing: the wheel carries the default bundle (build from a "
                               "checkout with weights/, or set GRIP_WHEEL_WITHOUT_BUNDLE=1)")  # fmt: skip
        target = Path(self.build_lib) / TARGET
        if target.exists():
            shutil.rmtree(target)
        target.mkdir(parents=True)
        for name in bundle_files(SOURCE):
            shutil.copyfile(SOURCE / name, target / name)

    def get_outputs(self, include_bytecode: bool = True) -> list[str]:
        outputs = list(super().get_outputs(include_bytecode))
        target = Path(self.build_lib) / TARGET
        if target.is_dir():
            outputs += [str(p) for p in sorted(target.iterdir())]
        return outputs


setup(cmdclass={"build_py": BuildPyWithBundle})
