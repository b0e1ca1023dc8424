"""Branch a training run: copy its ``last`` checkpoint (model + Adam state, schedule position) to a new run
folder with some config values changed, so that ``grip train --resume`` continues both from the same state
and an ablation differs from its trunk in nothing but the changed values.

    python -m tools.branch_run TRUNK BRANCH --set loss.fine_samples=1024 [--set SECTION.KEY=VALUE ...]
    grip train --out BRANCH --resume --bench BENCH --stage 1 --threads 1

Values are read as JSON (``1024``, ``0.5``, ``true``, ``[1, 2]``), else taken as strings. Only sections whose
values do not change the network's tensors are accepted (loss, train, matching, pnp); the changes and the
trunk's step are recorded in the config (``extra.branched_from``), so every later card of the branch and
its published weights carry them. The rows of ``log.csv`` and ``val.jsonl`` up to that step are copied (the
branch's history starts as the trunk's); ``best`` is not: the branch's best is the best of its own
validations.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path
from typing import Any

SECTIONS = ("loss", "train", "matching", "pnp")


def parse_sets(items: list[str]) -> dict[str, dict[str, Any]]:
    """["loss.fine_samples=1024", ...] -> {"loss": {"fine_samples": 1024}, ...}."""
    from grip.errors import GripInputError

    out: dict[str, dict[str, Any]] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        section, dot, name = key.partition(".")
        if not sep or not dot or not name:
            raise GripInputError("--set", f"expected SECTION.KEY=VALUE, got {item!r}", field="set")
        if section not in SECTIONS:
            raise GripInputError(
                "--set", f"section {section!r} cannot change in a branch (allowed: {', '.join(SECTIONS)})",
                field="set",
            )  # fmt: skip
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        out.setdefault(section, {})[name] = value
    return out


def copy_history(trunk: Path, dst: Path, step: int) -> None:
    """The rows of the trunk's log.csv (after its header) and val.jsonl whose step is <= ``step``: the
    trunk may have gone on after its last checkpoint."""
    if (trunk / "log.csv").is_file():
        header, *rows = (trunk / "log.csv").read_text().splitlines()
        kept = [r for r in rows if int(r.split(",", 1)[0]) <= step]
        (dst / "log.csv").write_text("\n".join([header, *kept]) + "\n")
    if (trunk / "val.jsonl").is_file():
        lines = (trunk / "val.jsonl").read_text().splitlines()
        kept = [line for line in lines if line.strip() and json.loads(line)["step"] <= step]
        (dst / "val.jsonl").write_text("".join(line + "\n" for line in kept))


def branch(trunk: str | Path, dst: str | Path, changes: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Copy ``trunk``'s last checkpoint to ``dst`` with ``changes`` applied to its config; returns the new
    last card. ``dst`` must not exist yet."""
    from grip.errors import GripInputError
    from model.config import config_from_dict, config_to_dict

    trunk, dst = Path(trunk), Path(dst)
    card_path = trunk / "last.json"
    if not card_path.is_file():
        raise GripInputError(str(trunk), "no last checkpoint (last.json) in the trunk's run folder",
                             code="not_found")  # fmt: skip
    if dst.exists():
        raise GripInputError(str(dst), "the branch's folder exists already", field="path")
    card = json.loads(card_path.read_text())
    config = {k: (dict(v) if isinstance(v, dict) else v) for k, v in card["config"].items()}
    for section, values in changes.items():
        unknown = sorted(set(values) - set(config.get(section, {})))
        if unknown:
            raise GripInputError("--set", f"unknown keys in {section}: {unknown}", field="set")
        config[section].update(values)
    record = {"run": str(trunk.resolve()), "step": card["step"], "changes": changes}
    config["extra"] = {**config.get("extra", {}), "branched_from": record}
    config = config_to_dict(config_from_dict(config, "--set"))  # bad values are an error before copying
    dst.mkdir(parents=True)
    shutil.copy2(trunk / "last.safetensors", dst / "last.safetensors")
    copy_history(trunk, dst, int(card["step"]))
    card = {**card, "config": config, "best": None}
    (dst / "last.json").write_text(json.dumps(card, indent=1) + "\n")
    (dst / "config.json").write_text(json.dumps(config, indent=1) + "\n")
    return card


def main(argv: list[str] | None = None) -> int:
    from grip.errors import GripInputError

    ap = argparse.ArgumentParser(prog="python -m tools.branch_run", description=__doc__.split("\n\n")[0])
    ap.add_argument("trunk", help="the run folder to branch from (its last checkpoint)")
    ap.add_argument("branch", help="the new run folder")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="a changed value")
    args = ap.parse_args(argv)
    try:
        changes = parse_sets(args.set)
        if not changes:
            raise GripInputError("--set", "nothing to change: give at least one --set", field="set")
        card = branch(args.trunk, args.branch, changes)
    except GripInputError as exc:
        print(f"error: {exc}")
        return 2
    print(f"{args.branch}: branched from {args.trunk} at step {card['step']} with {changes}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
