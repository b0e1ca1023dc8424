"""The ONNX bundle (torch-free): a folder with the stage graphs, ``manifest.json`` and the model card.

``manifest.json`` (written by ``grip export``, export.bundle) holds everything the engine needs and nothing
it must guess::

    {"format": "grip-bundle", "format_version": 1,
     "model": {"name", "version", "sha256", "stage"},          # stage: 1 or 2 (which graphs exist)
     "stages": {"stage1": {"file", "sha256", "inputs", "outputs"},
                "stage2": {"file", "sha256", "inputs", "outputs", "splat": {"height", "width", "near",
                           "eps2d", "alpha_max"}}},            # stage2 only in a stage-2 bundle
     "inference": grip.runtime.spec.spec_to_json(...),        # input size, strides, pyramid, matching,
                                                              # pose, acceptance
     "opset", "config" (the resolved model config), "packages" (versions at export),
     "card": {"file", "sha256"},
     "selection": {"file", "sha256"}}                         # the shipped bundle only: why it was chosen

:func:`load_bundle` checks the format and version, that every file exists and matches its sha256, and
parses the inference spec; every problem is a GripInputError naming the file and the field.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from grip.errors import GripInputError
from grip.runtime.spec import InferenceSpec, spec_from_json

# the shipped bundle: what grip register / grip serve use without --bundle (the one place that names it):
# the copy a built wheel carries as package data (setup.py's build_py), else the checkout's weights/
PACKAGED_BUNDLE = Path(__file__).resolve().parents[1] / "_default_bundle"
REPO_BUNDLE = Path(__file__).resolve().parents[2] / "weights" / "default.bundle"


def default_bundle(packaged: Path = PACKAGED_BUNDLE, repo: Path = REPO_BUNDLE) -> Path:
    """The installed package's bundle when it has one (a wheel install), else the repository's (a checkout or
    an editable install)."""
    return packaged if (packaged / "manifest.json").is_file() else repo


DEFAULT_BUNDLE = default_bundle()
FORMAT = "grip-bundle"
FORMAT_VERSION = 1
SUPPORTED_VERSIONS = (1,)
MANIFEST = "manifest.json"
STAGE_KEYS = ("file", "sha256", "inputs", "outputs")


@dataclass(frozen=True)
class Bundle:
    """A checked bundle: its folder, the manifest, the inference spec and the graph paths per stage."""

    path: Path
    manifest: dict[str, Any]
    spec: InferenceSpec
    graphs: dict[str, Path]  # "stage1" (always), "stage2" (stage-2 bundles)

    @property
    def stages(self) -> int:
        return 2 if "stage2" in self.graphs else 1

    @property
    def model(self) -> dict[str, Any]:
        return dict(self.manifest["model"])

    def io(self, stage: str) -> dict[str, Any]:
        return self.manifest["stages"][stage]


def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _check_file(root: Path, entry: Any, where: str, source: str, verify: bool) -> Path:
    if (
        not isinstance(entry, dict)
        or not isinstance(entry.get("file"), str)
        or not isinstance(entry.get("sha256"), str)
    ):
        raise GripInputError(source, f"{where} needs 'file' and 'sha256'", field=where)
    path = root / entry["file"]
    if path.resolve().parent != root.resolve():
        raise GripInputError(source, f"{where}.file must name a file inside the bundle", field=where)
    if not path.is_file():
        raise GripInputError(str(path), f"file listed in the manifest ({where}) is missing", code="not_found")
    if verify and sha256_file(path) != entry["sha256"]:
        raise GripInputError(str(path), f"does not match its sha256 in the manifest ({where}): the bundle is "
                             "corrupt or was edited", field="sha256")  # fmt: skip
    return path


def read_manifest(bundle_dir: str | Path) -> dict[str, Any]:
    """The parsed ``manifest.json`` of a bundle folder, its format and version checked."""
    root = Path(bundle_dir)
    if not root.is_dir():
        raise GripInputError(str(root), "bundle folder not found", code="not_found")
    path = root / MANIFEST
    if not path.is_file():
        raise GripInputError(str(path), "bundle has no manifest.json (export one with grip export)",
                             code="not_found")  # fmt: skip
    try:
        manifest = json.loads(path.read_text())
    except (ValueError, UnicodeDecodeError) as exc:
        raise GripInputError(str(path), f"not valid JSON ({exc})", field="json") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise GripInputError(str(path), f"not a {FORMAT} manifest", field="format")
    version = manifest.get("format_version")
    if version not in SUPPORTED_VERSIONS:
        raise GripInputError(str(path), f"bundle format version {version!r} is not supported by this grip "
                             f"(supported: {list(SUPPORTED_VERSIONS)}); re-export it with this version",
                             field="format_version", code="incompatible")  # fmt: skip
    return manifest


def load_bundle(bundle_dir: str | Path, *, verify: bool = True) -> Bundle:
    """Read and check a bundle (module doc); ``verify`` compares every file's sha256 with the manifest."""
    root = Path(bundle_dir)
    manifest = read_manifest(root)
    source = str(root / MANIFEST)
    model = manifest.get("model")
    if not isinstance(model, dict) or model.get("stage") not in (1, 2):
        raise GripInputError(source, "model needs name, version, sha256 and stage 1 or 2", field="model")
    stages = manifest.get("stages")
    if not isinstance(stages, dict) or "stage1" not in stages:
        raise GripInputError(source, "stages must hold stage1", field="stages")
    wanted = ["stage1"] + (["stage2"] if model["stage"] == 2 else [])
    if sorted(stages) != sorted(wanted):
        raise GripInputError(source, f"a stage-{model['stage']} bundle needs stages {wanted}, got "
                             f"{sorted(stages)}", field="stages")  # fmt: skip
    graphs = {}
    for name in wanted:
        entry = stages[name]
        missing = [k for k in STAGE_KEYS if k not in entry] if isinstance(entry, dict) else list(STAGE_KEYS)
        if missing:
            raise GripInputError(source, f"stages.{name} lacks {missing}", field=f"stages.{name}")
        graphs[name] = _check_file(root, entry, f"stages.{name}", source, verify)
    for key in ("card", "selection"):  # the model card; the default bundle's selection record (tools/)
        if key in manifest:
            _check_file(root, manifest[key], key, source, verify)
    spec = spec_from_json(manifest.get("inference"), source)
    return Bundle(root, manifest, spec, graphs)


def source_checkpoint(bundle_dir: str | Path) -> Path:
    """The checkpoint a bundle was exported from, found beside it: the ``*.safetensors`` in the bundle's
    parent folder whose card (``*.json``) has the bundle model's sha256 (default.bundle: one in weights/)."""
    root = Path(bundle_dir)
    sha = read_manifest(root).get("model", {}).get("sha256")
    found = []
    for card in sorted(root.parent.glob("*.json")):
        try:
            same = json.loads(card.read_text()).get("sha256") == sha
        except (ValueError, UnicodeDecodeError, AttributeError):
            continue
        if same and card.with_suffix(".safetensors").is_file():
            found.append(card.with_suffix(".safetensors"))
    if len(found) != 1:
        raise GripInputError(str(root), f"{len(found)} checkpoints beside the bundle carry its model's "
                             "sha256 (expected one); pass --checkpoint", field="checkpoint")  # fmt: skip
    return found[0]
