"""Publish a trained checkpoint for committing: model weights only (optionally float16) + JSON card.

    python -m model.publish RUN_OR_CKPT OUT_PREFIX [--half] [--note TEXT]

writes ``OUT_PREFIX.safetensors`` and ``OUT_PREFIX.json`` (the card: resolved config, stage, step, epoch,
val metrics, dtype, sha256 of the weights). ``model.inference.load_checkpoint`` reads it back
(float16 weights are cast to float32).
"""

from __future__ import annotations

import argparse
import hashlib
import json
from pathlib import Path


def publish(src: str | Path, out_prefix: str | Path, *, half: bool = True, note: str | None = None) -> Path:
    from safetensors.torch import load_file, save_file

    from model.inference import checkpoint_paths

    weights, card_path = checkpoint_paths(src)
    card = json.loads(card_path.read_text())
    tensors = {k: v for k, v in load_file(str(weights)).items() if k.startswith("model.")}
    if half:
        tensors = {k: (v.half() if v.is_floating_point() else v).contiguous() for k, v in tensors.items()}
    out = Path(out_prefix)
    out.parent.mkdir(parents=True, exist_ok=True)
    path = out.with_suffix(".safetensors")
    save_file(tensors, str(path))
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    keep = {k: card.get(k) for k in ("stage", "step", "epoch", "metrics", "best", "config", "format")}
    keep.update(dtype="float16" if half else "float32", sha256=digest, source=str(src))
    if note:
        keep["note"] = note
    out.with_suffix(".json").write_text(json.dumps(keep, indent=1))
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m model.publish", description=__doc__.splitlines()[0])
    parser.add_argument("src")
    parser.add_argument("out_prefix")
    parser.add_argument("--half", action="store_true")
    parser.add_argument("--note", default=None)
    args = parser.parse_args(argv)
    path = publish(args.src, args.out_prefix, half=args.half, note=args.note)
    print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB) and {path.with_suffix('.json')}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
