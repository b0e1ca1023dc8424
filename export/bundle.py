"""``grip export --checkpoint CKPT --out BUNDLE``: a checkpoint (stage 1 or 2) -> an ONNX bundle
(grip.runtime.bundle describes the format; the engine is grip.runtime.engine.Registrar).

The graphs are traced on a toy pair at the model's input size (grip.data.toy), checked with
``onnx.checker``, and compared with the torch modules on that pair (:func:`parity`: max relative error
per output, printed and kept in the manifest under ``export_check``).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import sys
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import torch

import grip
from grip.runtime.bundle import FORMAT, FORMAT_VERSION, MANIFEST, sha256_file
from grip.runtime.spec import spec_to_json
from model.config import config_to_dict
from model.data import Sample, inference_spec
from model.inference import checkpoint_paths, checkpoint_stage, sample_from_arrays, torch_inputs
from model.stage2 import coarse_intrinsics, stage2_inputs

STAGE1_FILE, STAGE2_FILE, CARD_FILE = "stage1.onnx", "stage2.onnx", "model_card.json"
PARITY_WARN = 1e-4  # relative error above which the export warns


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", required=True, help="stage-1 or stage-2 checkpoint: .safetensors / "
                        ".json card / run folder (best, else last)")  # fmt: skip
    parser.add_argument("--out", type=Path, required=True, help="bundle folder to write (replaced)")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")


def run(args: argparse.Namespace) -> int:
    torch.set_num_threads(max(1, int(args.threads)))
    manifest = export_bundle(args.checkpoint, args.out)
    check = manifest["export_check"]
    print(json.dumps({"bundle": str(args.out), "model": manifest["model"], "export_check": check}, indent=1))
    if check["max"] > PARITY_WARN:
        print(f"grip export: warning: an output differs from torch by {check['max']:.1e} (relative, > "
              f"{PARITY_WARN:.0e}); nearly identical features (a collapsed level), whose centring amplifies "
              "float32 noise, do that; compare the correspondences (docs/engine.md)",
              file=sys.stderr)  # fmt: skip
    return 0


def example_pair(cfg: Any) -> tuple[Sample, np.ndarray]:
    """(sample, T_camera_from_cloud) of the toy pair the graphs are traced on, at the model input size."""
    from grip.data.toy import toy_pair

    h, w = cfg.image.input_height, cfg.image.input_width
    rgb, _, cloud, K, T = toy_pair(h, w, seed=0)
    return sample_from_arrays(rgb, cloud, K, cfg), T


def _rel(got: np.ndarray, ref: np.ndarray) -> float:
    ref64, got64 = np.asarray(ref, np.float64), np.asarray(got, np.float64)
    return float(np.abs(got64 - ref64).max() / max(np.abs(ref64).max(), 1e-30)) if ref64.size else 0.0


def model_info(card: dict[str, Any], weights: Path, name: str) -> dict[str, Any]:
    """{"name", "version", "sha256", "stage"} of a checkpoint (name: the published name a card from
    tools.publish carries, else ``name``, the config's; sha256: the card's, else the weights')."""
    sha = card.get("sha256") or hashlib.sha256(weights.read_bytes()).hexdigest()
    stage = checkpoint_stage(card)
    version = card.get("version") or f"stage{stage}-step{card.get('step')}"
    return {"name": str(card.get("name") or name), "version": str(version), "sha256": sha, "stage": stage}


def _packages() -> dict[str, str]:
    import onnxruntime
    import onnxscript

    return {"grip": grip.__version__, "torch": torch.__version__, "onnx": onnx.__version__,
            "onnxscript": onnxscript.__version__, "onnxruntime": onnxruntime.__version__,
            "numpy": np.__version__}  # fmt: skip


STACK_TRACE_KEY = "pkg.torch.onnx.stack_trace"


def strip_stack_traces(path: Path) -> None:
    """Drop the exporter's per-node Python stack traces from the graph at ``path``: they name the source
    files by absolute path, so the same checkpoint exported from two checkouts would differ byte for byte."""
    model = onnx.load(str(path))
    for graph in [model.graph, *(f for f in model.functions)]:
        for node in graph.node:
            keep = [p for p in node.metadata_props if p.key != STACK_TRACE_KEY]
            if len(keep) != len(node.metadata_props):
                del node.metadata_props[:]
                node.metadata_props.extend(keep)
    onnx.save(model, str(path))


def export_bundle(checkpoint: str | Path, out: str | Path) -> dict[str, Any]:
    """Export ``checkpoint`` into the bundle folder ``out`` (replaced) -> the manifest written."""
    from export.splat_op import register_schema
    from export.stage1 import export_stage1
    from export.stage2 import export_stage2
    from model.inference_stage2 import load_any_checkpoint

    net, cfg, card = load_any_checkpoint(checkpoint)
    stage = checkpoint_stage(card)
    stage1 = net.stage1 if stage == 2 else net
    out = Path(out)
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    sample, T = example_pair(cfg)
    inputs = torch_inputs(sample)
    stages = {
        "stage1": {"file": STAGE1_FILE, **export_stage1(stage1, inputs, out / STAGE1_FILE, skips=stage == 2)}
    }
    if stage == 2:
        with torch.no_grad():
            f = stage1.features(*inputs)
        K_c = coarse_intrinsics(sample.K_input, cfg.image.coarse_stride)
        example = stage2_inputs(f, inputs[1], inputs[4], K_c, torch.as_tensor(T, dtype=torch.float32))
        stages["stage2"] = {"file": STAGE2_FILE, **export_stage2(net.stage2, example, out / STAGE2_FILE)}
    register_schema()
    for entry in stages.values():
        strip_stack_traces(out / entry["file"])
        onnx.checker.check_model(str(out / entry["file"]), full_check=True)
        entry["sha256"] = sha256_file(out / entry["file"])
    card_path = checkpoint_paths(checkpoint)[1]
    shutil.copyfile(card_path, out / CARD_FILE)
    manifest = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "model": model_info(card, checkpoint_paths(checkpoint)[0], cfg.name),
        "stages": stages,
        "inference": spec_to_json(inference_spec(cfg)),
        "opset": stages["stage1"]["opset"],
        "config": config_to_dict(cfg),
        "packages": _packages(),
        "card": {"file": CARD_FILE, "sha256": sha256_file(out / CARD_FILE)},
    }
    manifest["export_check"] = parity(net, out, sample, T, stage)
    (out / MANIFEST).write_text(json.dumps(manifest, indent=1) + "\n")
    return manifest


def parity(
    net: torch.nn.Module, bundle_dir: Path, sample: Sample, T: np.ndarray, stage: int
) -> dict[str, Any]:
    """Max relative error per output of each graph (onnxruntime, the split session for stage 2) against the
    torch module on ``sample`` (stage 2 at T0 = ``T``)."""
    import onnxruntime as ort

    from grip.runtime.onnx_split import SplitSession
    from grip.runtime.preprocess import network_feeds

    stage1 = net.stage1 if stage == 2 else net
    inputs = torch_inputs(sample)
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    sess = ort.InferenceSession(str(bundle_dir / STAGE1_FILE), opts, providers=["CPUExecutionProvider"])
    feeds = network_feeds(sample.image, sample.pyramid)
    names = [o.name for o in sess.get_outputs()]
    got = dict(zip(names, sess.run(None, {i.name: feeds[i.name] for i in sess.get_inputs()})))
    with torch.no_grad():
        f = stage1.features(*inputs)
    ref = {"img_feats_c": f.img_feats_c, "pcd_feats_c": f.pcd_feats_c, "img_feats_f": f.img_feats_f,
           "pcd_feats_f": f.pcd_feats_f}  # fmt: skip
    ref.update({f"img_skip_{i}": t for i, t in enumerate(f.img_skips[:-1])})
    ref.update({f"pcd_skip_{i}": t for i, t in enumerate(f.pcd_skips[:-1])})
    check: dict[str, Any] = {"stage1": {k: _rel(v, ref[k].numpy()) for k, v in got.items()}}
    if stage == 2:
        split = SplitSession(bundle_dir / STAGE2_FILE, intra_op_num_threads=1)
        K_c = coarse_intrinsics(sample.K_input, net.config.image.coarse_stride)
        T0 = torch.as_tensor(T, dtype=torch.float32)
        env = {**got, "nodes": feeds[f"points_{net.config.point.num_stages - 1}"], "K_c": K_c.numpy(),
               "T_camera_from_cloud": T0.numpy(), "points_0": feeds["points_0"]}  # fmt: skip
        env.update({k: v for k, v in feeds.items() if k.startswith("upsampling_")})
        outs = split.run({k: env[k] for k in split.input_names})
        with torch.no_grad():
            r = net.stage2.refine_features(f, inputs[1], inputs[4], K_c, T0)
        refs = [r.img_feats_c, r.pcd_feats_c, r.img_feats_f, r.pcd_feats_f, r.alpha]
        check["stage2"] = {k: _rel(v, t.numpy()) for k, v, t in zip(split.output_names, outs, refs)}
    check["max"] = max(v for s in check.values() for v in s.values())
    return check
