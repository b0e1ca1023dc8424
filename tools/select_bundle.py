"""Choose the shipped bundle by the rule of issue 27 and write it to ``weights/default.bundle``.

    python -m tools.select_bundle --candidate NAME=BUNDLE_DIR [--candidate ...] --bench data/synth-c1 \\
        [--shard 0/16] [--jobs 2] [--out weights/default.bundle] [--cache DIR] \\
        --synth "grip data synth ..." --prepare "grip data prepare ..."

The rule: of the candidate bundles, the one with the best RR@10 cm, then IR, on the benchmark's test rooms
(the scenes of the test split that the train split never shows), measured by ``grip eval --bundle`` on the
``--shard`` of their pairs. A stage-1 bundle is a candidate like any other: it ships, stage 2 skipped
(its manifest's model has ``"stage": 1`` and so has the response's ``model``), whenever no stage 2 beats it.

The winner's files are copied to ``--out`` with ``selection.json`` beside them (listed in the manifest with
its sha256, so the wheel carries it): the rule, every candidate's numbers, the eval command that reproduces
the claim, the commands that regenerate the benchmark (``--synth`` / ``--prepare``; a test regenerates one
room with ``grip data synth --only`` and re-scores its pairs), and the winner's per-pair records (the claim).
Re-run it each time a model is published.
"""

from __future__ import annotations

import argparse
import json
import shlex
import shutil
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

RULE = (
    "the candidate with the best RR@10 cm, then IR, on the benchmark's test rooms (test scenes the train "
    "split never shows), measured by `grip eval --bundle` (issue 27)"
)
SELECTION = "selection.json"


def eval_args(bundle: str | Path, bench: str | Path, rooms: list[str], shard: str | None) -> list[str]:
    """The ``grip eval`` arguments of the claim (without ``--json``)."""
    args = ["eval", "--bundle", str(bundle), "--bench", str(bench), "--split", "test"]  # fmt: skip
    return [*args, "--scenes", ",".join(rooms), *(["--shard", shard] if shard else []), "--threads", "1"]


def rank_key(entry: dict[str, Any]) -> tuple[float, float]:
    """RR, then IR (a missing value ranks last)."""
    mean = entry["mean"]
    return tuple(-1.0 if mean.get(k) is None else float(mean[k]) for k in ("RR", "IR"))  # type: ignore[return-value]


def choose(candidates: list[dict[str, Any]]) -> dict[str, Any]:
    """The candidate the rule picks (the first of equals: list the incumbent first)."""
    best = max(rank_key(c) for c in candidates)
    return next(c for c in candidates if rank_key(c) == best)


def claim_line(selection: dict[str, Any]) -> str:
    """The claim as README quotes it (a test checks that README carries exactly this)."""
    mean = selection["mean"]
    chosen = next(c for c in selection["candidates"] if c["name"] == selection["chosen"])
    return (f"`{selection['chosen']}` (stage {chosen['model']['stage']}): IR {mean['IR']:.1f} %, "
            f"RR {mean['RR']:.1f} % on {mean['pairs']} pairs")  # fmt: skip


def _evaluate(name: str, args: list[str], out: Path) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "grip", *args, "--json", str(out)]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"select_bundle: {name}: grip eval failed:\n{done.stderr[-2000:]}")
    return json.loads(out.read_text())


def cache_key(bundle: str | Path, args: list[str]) -> str:
    """What a cached evaluation must match: the bundle's manifest (it lists every file's sha256) and the
    eval arguments with the bundle's path left out (a candidate may be evaluated from another folder)."""
    import hashlib

    manifest = (Path(bundle) / "manifest.json").read_bytes()
    rest = [a for a in args if a != str(bundle)]
    return hashlib.sha256(manifest + json.dumps(rest).encode()).hexdigest()


def cached_evaluate(
    name: str, bundle: str | Path, args: list[str], out: Path, cache: Path | None, evaluate: Any = _evaluate
) -> dict[str, Any]:
    """``evaluate(name, args, out)``, or the evaluation kept in ``cache/NAME.json`` when its key (cache_key)
    is this one's; a new evaluation is kept there. ``cache`` None: always evaluate."""
    key = cache_key(bundle, args)
    kept = cache / f"{name}.json" if cache is not None else None
    if kept is not None and kept.is_file():
        record = json.loads(kept.read_text())
        if record.get("key") == key:
            return record["eval"]
    ev = evaluate(name, args, out)
    if kept is not None:
        kept.parent.mkdir(parents=True, exist_ok=True)
        kept.write_text(json.dumps({"key": key, "args": args, "eval": ev}) + "\n")
    return ev


def write_default(winner_dir: Path, out: Path, selection: dict[str, Any]) -> None:
    """Copy the winner's manifest and listed files to ``out``; add ``selection.json`` to the manifest."""
    from grip.runtime.bundle import load_bundle, sha256_file

    manifest = json.loads((winner_dir / "manifest.json").read_text())
    files = [e["file"] for e in manifest["stages"].values()] + [manifest["card"]["file"]]
    data = {name: (winner_dir / name).read_bytes() for name in files}  # read first: the winner may be ``out``
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    for name, content in data.items():
        (out / name).write_bytes(content)
    (out / SELECTION).write_text(json.dumps(selection, indent=1) + "\n")
    manifest["selection"] = {"file": SELECTION, "sha256": sha256_file(out / SELECTION)}
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    load_bundle(out)  # every sha256 checked


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m tools.select_bundle", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--candidate", action="append", required=True, metavar="NAME=BUNDLE_DIR",
                        help="a candidate bundle (repeatable; the incumbent first wins ties)")  # fmt: skip
    parser.add_argument("--bench", required=True, help="the benchmark whose test rooms decide")
    parser.add_argument("--shard", default="0/16", help="grip eval --shard over the test rooms' pairs")
    parser.add_argument("--jobs", type=int, default=2, help="candidates evaluated at once (one thread each)")
    parser.add_argument("--out", type=Path, default=Path("weights/default.bundle"))
    parser.add_argument("--cache", type=Path, default=None, help="keep each candidate's evaluation here, "
                        "reused while its bundle and eval arguments stay the same")  # fmt: skip
    parser.add_argument("--synth", required=True, help="the grip data synth command that rendered the bench")
    parser.add_argument("--prepare", required=True, help="the grip data prepare command that built the bench")
    args = parser.parse_args(argv)
    candidates = []
    for item in args.candidate:
        name, sep, path = item.partition("=")
        if not sep or not (Path(path) / "manifest.json").is_file():
            parser.error(f"--candidate {item!r}: expected NAME=BUNDLE_DIR (a folder with manifest.json)")
        candidates.append((name, Path(path)))
    from grip.data.benchmark import unseen_rooms

    rooms = unseen_rooms(args.bench)
    if not rooms:
        parser.error(f"{args.bench}: no test rooms (every test scene is also in train)")
    with tempfile.TemporaryDirectory() as tmp, ThreadPoolExecutor(max(1, args.jobs)) as pool:
        jobs = {
            name: pool.submit(
                cached_evaluate,
                name,
                path,
                eval_args(path, args.bench, rooms, args.shard),
                Path(tmp) / f"{i}.json",
                args.cache,
            )
            for i, (name, path) in enumerate(candidates)
        }
        evals = {name: job.result() for name, job in jobs.items()}
    entries = []
    for name, path in candidates:
        manifest = json.loads((path / "manifest.json").read_text())
        ev = evals[name]
        entries.append({"name": name, "bundle": str(path), "model": manifest["model"],
                        "mean": ev["mean"], "rr_curve": ev["rr_curve"], "scenes": ev["scenes"]})  # fmt: skip
        print(f"{name:<28} stage {manifest['model']['stage']}  IR {ev['mean']['IR']:6.2f} %  "
              f"RR {ev['mean']['RR']:6.2f} %  ({ev['mean']['pairs']} pairs)")  # fmt: skip
    winner = choose(entries)
    ev = evals[winner["name"]]
    selection = {
        "rule": RULE,
        "chosen": winner["name"],
        "stage2": "runs" if winner["model"]["stage"] == 2 else "skipped: no stage 2 beats its stage 1 here",
        "command": shlex.join(["grip", *eval_args(args.out, args.bench, rooms, args.shard)]),
        "bench": {
            "path": str(args.bench),
            "split": "test",
            "scenes": rooms,
            "shard": args.shard,
            "synth": args.synth,
            "prepare": args.prepare,
        },  # fmt: skip
        "mean": ev["mean"],
        "rr_curve": ev["rr_curve"],
        "candidates": entries,
        "pairs": ev["pairs"],
    }
    write_default(Path(winner["bundle"]), args.out, selection)
    print(f"chose {winner['name']} -> {args.out} ({SELECTION}: the claim and its command)")
    print(f"README: {claim_line(selection)}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
