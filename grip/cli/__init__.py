"""The ``grip`` command line. Each leaf command lives in its own module, imported only when used.

A command module provides ``add_arguments(parser)`` and ``run(args) -> int``. Only ``train``,
``export`` and ``serve`` reach up into ``model/``, ``export/`` or ``service/`` (DESIGN §2), and ``eval`` /
``register`` with ``--checkpoint`` (grip.cli.evaluate / grip.cli.register run the torch model then;
with ``--bundle`` they are torch-free);
``bench splat`` also times the torch op and therefore needs the ``train`` extra.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from grip.errors import GripError

# the project's own top-level packages: a module of these that is missing is never "a missing extra"
PROJECT_PACKAGES = ("grip", "model", "export", "service", "tools")

# (command words) -> (module, one-line help)
COMMANDS: dict[tuple[str, ...], tuple[str, str]] = {
    ("data", "synth"): (
        "grip.data.synth.command",
        "render synthetic indoor RGB-D sequences (7-Scenes layout)",
    ),
    ("data", "preview"): (
        "grip.data.synth.preview",
        "draw a contact sheet (colour, depth, trajectory) of a dataset",
    ),
    ("data", "prepare"): (
        "grip.data.benchmark",
        "build image/fragment pairs and metadata JSONL from RGB-D sequences",
    ),
    ("bench", "pose"): (
        "grip.pnp.bench",
        "benchmark the PnP solvers against OpenCV (and PoseLib if installed)",
    ),
    ("bench", "splat"): (
        "export.bench_splat",
        "benchmark the Gaussian splatter: NumPy, torch, split ONNX graph",
    ),
    ("bench", "pipeline"): (
        "grip.cli.bench_pipeline",
        "time one registration per step: the ONNX bundle against torch eager, median / p90",
    ),
    ("bench", "synth"): ("grip.data.synth.bench", "measure synthetic-data rendering speed (frames/s)"),
    ("train",): ("model.commands_train", "train stage 1 or 2 on a benchmark (needs the train extra)"),
    ("export",): (
        "export.bundle",
        "export a checkpoint to an ONNX bundle (graphs + manifest.json + model card; needs the train extra)",
    ),
    ("eval",): (
        "grip.cli.evaluate",
        "evaluate a checkpoint or bundle: per-scene IR / FMR / RR / RRE / RTE",
    ),
    ("register",): (
        "grip.cli.register",
        "register an image with a point cloud: pose and 2D-3D correspondences (JSON)",
    ),
    ("serve",): (
        "grip.cli.serve",
        "run the HTTP registration service (POST /register; needs the serve extra)",
    ),
    ("loadtest",): (
        "grip.loadtest.command",
        "load-test a local service: latency, throughput, stage timings, RSS soak (serve extra)",
    ),
}


def _groups() -> dict[str, list[tuple[str, ...]]]:
    out: dict[str, list[tuple[str, ...]]] = {}
    for words in COMMANDS:
        out.setdefault(words[0], []).append(words)
    return out


def _usage() -> str:
    lines = ["usage: grip <command> [<subcommand>] [options]", "", "commands:"]
    for words, (_, help_) in COMMANDS.items():
        lines.append(f"  {' '.join(words):<16} {help_}")
    lines.append("")
    lines.append("Run 'grip <command> <subcommand> --help' for the options of one command.")
    return "\n".join(lines)


def _resolve(argv: list[str]) -> tuple[tuple[str, ...], list[str]] | None:
    for n in (2, 1):
        words = tuple(argv[:n])
        if words in COMMANDS:
            return words, argv[n:]
    return None


def _missing_package(words: tuple[str, ...], exc: ModuleNotFoundError) -> int:
    """Report a third-party package a command needs (an optional extra's: torch, fastapi, ...) by name;
    a module of the project itself that cannot be found is a bug, not a missing feature: re-raised."""
    top = (exc.name or "").partition(".")[0]
    if not top or top in PROJECT_PACKAGES:
        raise exc
    print(
        f"grip {' '.join(words)}: needs the missing package {top!r} "
        f"(install the project's extras, e.g. pip install -e '.[train]')",
        file=sys.stderr,
    )
    return 2


def _os_error(exc: OSError) -> str:
    """An OS error as one line naming its path(s), and where a dangling link points."""
    paths = [str(p) for p in (exc.filename, exc.filename2) if p is not None]
    text = f"{' -> '.join(paths)}: {exc.strerror or exc}" if paths else str(exc)
    if isinstance(exc, FileExistsError) and paths and os.path.islink(paths[0]):
        text += f" (a link to {os.readlink(paths[0])}, which does not exist)"
    return text


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0
    if argv[0] in ("-V", "--version"):
        from grip import __version__

        print(f"grip {__version__}")
        return 0
    found = _resolve(argv)
    if found is None:
        groups = _groups()
        if argv[0] in groups:
            subs = ", ".join(w[1] for w in groups[argv[0]] if len(w) > 1)
            print(f"grip {argv[0]}: choose one of: {subs}", file=sys.stderr)
        else:
            print(f"grip: unknown command {argv[0]!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    words, rest = found
    module_name, help_ = COMMANDS[words]
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        return _missing_package(words, exc)
    parser = argparse.ArgumentParser(prog=f"grip {' '.join(words)}", description=help_)
    module.add_arguments(parser)
    args = parser.parse_args(rest)
    try:
        return int(module.run(args) or 0)
    except ModuleNotFoundError as exc:  # a command's lazy import of an extra's package (torch, ...)
        return _missing_package(words, exc)
    except GripError as exc:
        print(f"grip {' '.join(words)}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a file or folder the command could not read or make (named by the OS error)
        print(f"grip {' '.join(words)}: error: {_os_error(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
