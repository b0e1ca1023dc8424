"""Publish a trained checkpoint for committing: model weights only (optionally float16) + JSON card.

    python -m tools.publish RUN_OR_CKPT OUT_PREFIX [--half] [--note TEXT] [--data TEXT] [--command TEXT]
        [--eval NAME=EVAL.json ...] [--matching KEY=VALUE ...] [--parent weights/PARENT.json]

writes ``OUT_PREFIX.safetensors`` and ``OUT_PREFIX.json`` (the model card: resolved config, stage, step,
epoch, val metrics, dtype, sha256 of the weights, the pretrained encoder's source and licence when the config
starts from one, and what it was trained on / with, plus the mean and
per-scene numbers of the given ``grip eval`` JSONs). ``--matching`` replaces matching settings of the
card's config (``guided=C:F/C:F`` for stage 1's guided passes), and pose settings as ``pnp.NAME`` (values
chosen on val, e.g. by benchmarks/matching_sweep.py, which sweeps the same keys; listed under
``matching_changed``). ``--parent`` names the published checkpoint
the run started from (``--init``): the card's ``lineage`` is the parent's lineage plus the parent itself
(name, step, the commit that last held its file, so that it can leave weights/ and stay findable).
``model.inference.load_checkpoint`` reads it back (float16 weights are cast to float32).
"""

from __future__ import annotations

import argparse
import hashlib
import json
from pathlib import Path


def lineage_entry(card_path: str | Path) -> dict[str, object]:
    """{"name", "step", "commit", "data", "command"} of a published card; ``commit``: the last commit of the
    repository that holds its weights file (None outside a checkout or before it is committed)."""
    import subprocess

    card_path = Path(card_path)
    card = json.loads(card_path.read_text())
    weights = card_path.with_suffix(".safetensors")
    try:
        # the last commit that added or changed the file: one that holds it
        git = ["git", "log", "-1", "--format=%H", "--diff-filter=AM", "--", weights.name]
        found = subprocess.run(git, cwd=weights.parent,
                               capture_output=True, text=True, check=True).stdout.strip()  # fmt: skip
    except (OSError, subprocess.CalledProcessError):
        found = ""
    entry = {"name": card_path.stem, "step": card.get("step"), "commit": found or None}
    entry.update({k: card[k] for k in ("data", "command") if k in card})
    return entry


def lineage(parent: str | Path) -> list[dict[str, object]]:
    """The lineage of a run started from the published ``parent`` card: its lineage, then the parent."""
    card = json.loads(Path(parent).read_text())
    return [*card.get("lineage", []), lineage_entry(parent)]


def _split(key: str) -> tuple[str, str]:
    """A --matching key's (config section, field): "pnp.NAME" is a pose setting, any other a matching one."""
    return ("pnp", key[4:]) if key.startswith("pnp.") else ("matching", key)


def with_settings(config: dict, settings: dict[str, object]) -> dict:
    """``config`` (a card's resolved config) with these matching and "pnp.NAME" settings replaced."""
    out = {**config, "matching": dict(config["matching"]), "pnp": dict(config.get("pnp", {}))}
    for key, value in settings.items():
        section, name = _split(key)
        out[section][name] = value
    return out


def publish(
    src: str | Path, out_prefix: str | Path, *, half: bool = True, note: str | None = None,
    data: str | None = None, command: str | None = None, evals: dict[str, Path] | None = None,
    matching: dict[str, object] | None = None, parent: str | Path | None = None,
) -> Path:  # fmt: skip
    from safetensors.torch import load_file, save_file

    from model.inference import checkpoint_paths

    weights, card_path = checkpoint_paths(src)
    card = json.loads(card_path.read_text())
    if matching:  # checked before anything is written
        from model.config import config_from_dict

        config = with_settings(card["config"], matching)
        config_from_dict(config, "--matching")  # unknown keys / bad values are an error here
    tensors = {k: v for k, v in load_file(str(weights)).items() if k.startswith("model.")}
    if half:
        tensors = {k: (v.half() if v.is_floating_point() else v).contiguous() for k, v in tensors.items()}
    out = Path(out_prefix)
    out.parent.mkdir(parents=True, exist_ok=True)
    path = out.with_suffix(".safetensors")
    save_file(tensors, str(path))
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    keys = ("stage", "step", "epoch", "metrics", "best", "config", "format", "stage1")
    keep = {k: card[k] for k in keys if k in card}
    keep.update(name=out.name, dtype="float16" if half else "float32", sha256=digest, source=str(src))
    if matching:
        keep["config"] = config
        old = {k: card["config"].get(_split(k)[0], {}).get(_split(k)[1]) for k in matching}
        keep["matching_changed"] = {k: [old[k], v] for k, v in matching.items()}
    if keep.get("config", {}).get("image", {}).get("pretrained"):
        from model.efficientnet import SOURCE

        keep["pretrained_encoder"] = SOURCE  # source, version and licence of the initial encoder weights
    for key, value in (("note", note), ("data", data), ("command", command)):
        if value:
            keep[key] = value
    if parent is not None:
        keep["lineage"] = lineage(parent)
    if evals:
        keep["evaluations"] = {}
        for name, eval_path in evals.items():
            ev = json.loads(Path(eval_path).read_text())
            keep["evaluations"][name] = {k: ev.get(k) for k in ("mean", "scenes", "rr_curve", "config")}
    out.with_suffix(".json").write_text(json.dumps(keep, indent=1))
    return path


def _number(text: str) -> int | float | None:
    """'2' -> 2, '0.5' / '1e-3' -> float, anything else -> None."""
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tools.publish", description=__doc__.splitlines()[0])
    parser.add_argument("src")
    parser.add_argument("out_prefix")
    parser.add_argument("--half", action="store_true")
    parser.add_argument("--note", default=None)
    parser.add_argument("--data", default=None, help="what it was trained on (and how to regenerate it)")
    parser.add_argument("--command", default=None, help="the training command")
    parser.add_argument("--eval", action="append", default=[], metavar="NAME=EVAL.json",
                        help="attach a grip eval JSON's numbers under NAME (repeatable)")  # fmt: skip
    parser.add_argument("--matching", action="append", default=[], metavar="KEY=VALUE",
                        help="replace a matching setting (or pnp.NAME, a pose setting) of the card's config "
                             "(repeatable)")  # fmt: skip
    parser.add_argument("--parent", default=None, metavar="CARD.json",
                        help="the published card the run was initialised from: its lineage")  # fmt: skip
    args = parser.parse_args(argv)
    if args.parent is not None and not Path(args.parent).is_file():
        parser.error(f"--parent {args.parent!r}: no such card")
    evals = {}
    for item in args.eval:
        name, sep, eval_path = item.partition("=")
        if not sep or not Path(eval_path).is_file():
            parser.error(f"--eval {item!r}: expected NAME=EXISTING_FILE.json")
        evals[name] = Path(eval_path)
    from grip.errors import GripInputError

    matching: dict[str, object] = {}
    for item in args.matching:
        name, _, value = item.partition("=")
        if name == "guided":  # stage 1's guided passes in their text form, e.g. guided=none:32/32:16
            from grip.runtime.matching import parse_guided

            try:
                matching[name] = [list(radii) for radii in parse_guided(value, f"--matching {item}")]
            except GripInputError as exc:
                parser.error(str(exc))
            continue
        number = _number(value)
        if not name or number is None:
            parser.error(f"--matching {item!r}: expected KEY=NUMBER (guided=C:F/C:F)")
        matching[name] = number

    try:
        path = publish(args.src, args.out_prefix, half=args.half, note=args.note, data=args.data,
                       command=args.command, evals=evals, matching=matching,
                       parent=args.parent)  # fmt: skip
    except GripInputError as exc:
        parser.error(str(exc))
    print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB) and {path.with_suffix('.json')}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
