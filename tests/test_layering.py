"""The package layering of DESIGN §2, checked on the source: ``grip/`` never imports ``model/``, ``export/``,
``service/`` or ``tools/`` at module level; the only places it reaches up (lazily, inside a function) are the
documented CLI ones; inside ``grip/`` imports go one way (core <- data / runtime <- cli / loadtest) and no
project module takes part in an import cycle; ``tools`` is not an installed package; the trainer's modules
import no CLI command module; and ``grip``'s CLI reports a missing third-party package by name but never
hides a missing module of the project's own."""

from __future__ import annotations

import ast
import subprocess
import sys
import textwrap
import types
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
UPPER = ("model", "export", "service", "tools")  # the packages above grip/

# file -> the upper packages it may import inside a function (DESIGN §2: train / export / serve, and eval /
# register with --checkpoint; `grip bench pipeline` times the same pipeline in torch eager beside the bundle)
LAZY_REACH_UPS = {
    "grip/cli/evaluate.py": {"model"},
    "grip/cli/register.py": {"model"},
    "grip/cli/serve.py": {"service"},
    "grip/cli/bench_pipeline.py": {"model"},
}
# CLI commands whose module lives above grip/ (grip.cli imports it only when the command runs)
UPPER_COMMANDS = {("train",), ("export",), ("bench", "splat")}


def _imports(path: Path) -> list[tuple[int, str, bool]]:
    """(line, imported module, inside a function) of every absolute import in a file: ``import x``,
    ``from x import y`` and ``importlib.import_module("x")`` / ``__import__("x")`` with a literal name."""
    out: list[tuple[int, str, bool]] = []

    def visit(node: ast.AST, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            names: list[str] = []
            if isinstance(child, ast.Import):
                names = [a.name for a in child.names]
            elif isinstance(child, ast.ImportFrom) and child.level == 0 and child.module:
                names = [child.module]
            elif isinstance(child, ast.Call) and child.args and isinstance(child.args[0], ast.Constant):
                func = child.func
                called = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
                if called in ("import_module", "__import__") and isinstance(child.args[0].value, str):
                    names = [child.args[0].value]
            out.extend((child.lineno, n, in_function) for n in names)
            visit(
                child, in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            )

    visit(ast.parse(path.read_text(), filename=str(path)), False)
    return out


def _grip_files() -> list[Path]:
    files = sorted((ROOT / "grip").rglob("*.py"))
    assert len(files) > 20
    return files


def test_grip_never_imports_an_upper_package_at_module_level():
    hits = [
        f"{path.relative_to(ROOT)}:{line}: {name}"
        for path in _grip_files()
        for line, name, in_function in _imports(path)
        if not in_function and name.split(".")[0] in UPPER
    ]
    assert not hits, "grip/ imports these at module level (DESIGN §2 allows lazy CLI reach-ups only):\n" + (
        "\n".join(hits)
    )


def test_grip_reaches_up_lazily_only_where_documented():
    hits = []
    for path in _grip_files():
        rel = path.relative_to(ROOT).as_posix()
        allowed = LAZY_REACH_UPS.get(rel, set())
        for line, name, _ in _imports(path):
            top = name.split(".")[0]
            if top in UPPER and top not in allowed:
                hits.append(f"{rel}:{line}: {name}")
    assert not hits, "undocumented reach-ups from grip/ (DESIGN §2):\n" + "\n".join(hits)


def test_cli_table_reaches_up_only_for_train_export_and_bench_splat():
    from grip.cli import COMMANDS, PROJECT_PACKAGES

    upper = {words: module for words, (module, _) in COMMANDS.items() if module.split(".")[0] != "grip"}
    assert set(upper) == UPPER_COMMANDS, upper
    assert all(m.split(".")[0] in UPPER for m in upper.values()), upper
    assert set(UPPER) | {"grip"} == set(PROJECT_PACKAGES)


def test_the_scanner_sees_every_kind_of_import(tmp_path):
    src = tmp_path / "m.py"
    src.write_text(
        textwrap.dedent(
            """
            import model.stage1
            from export import bundle
            from . import sibling
            if True:
                import service
            def f():
                import importlib
                importlib.import_module("tools.publish")
                from model.train import x
            """
        )
    )
    got = [(n, f) for _, n, f in _imports(src)]
    assert got == [
        ("model.stage1", False),
        ("export", False),
        ("service", False),
        ("importlib", True),
        ("tools.publish", True),
        ("model.train", True),
    ]


def test_importing_grip_imports_no_upper_package():
    mods = []
    for path in _grip_files():
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__main__":  # runs the CLI
            continue
        mods.append(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
    code = "import sys, importlib\n" + "".join(f"importlib.import_module({m!r})\n" for m in mods)
    code += f"bad = sorted(m for m in sys.modules if m.split('.')[0] in {UPPER!r})\nassert not bad, bad\n"
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert res.returncode == 0, res.stdout + res.stderr


def test_no_model_module_imports_a_cli_command_module():
    """CLI command modules (model/commands_*.py) are leaves: a trainer importing one made the
    commands_train <-> train_stage2 cycle."""
    hits = [
        f"{path.relative_to(ROOT)}:{line}: {name}"
        for path in sorted((ROOT / "model").rglob("*.py"))
        if not path.name.startswith("commands_")
        for line, name, _ in _imports(path)
        if name.startswith("model.commands_")
    ]
    assert not hits, hits


# ----------------------------------------------------------------------------- grip's folders, cycles
# grip/'s layers (DESIGN §2): what a module of each may import from grip (all imports, lazy ones too)
LAYERS = {
    "core": {"core"},
    "data": {"core", "data"},
    "runtime": {"core", "runtime"},
    "cli": {"core", "data", "runtime", "cli", "loadtest"},
    "loadtest": {"core", "data", "loadtest"},
}
FACADES = {"grip", "grip.__main__", "grip.cli.__main__"}  # the package root (grip.Registrar) and `python -m`
PROJECT = ("grip", "model", "export", "service", "tools")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _project_modules() -> dict[str, Path]:
    files = [p for top in PROJECT for p in sorted((ROOT / top).rglob("*.py"))]
    return {_module_name(p): p for p in files}


def _resolve(name: str, node_names: list[str], modules: dict[str, Path]) -> list[str]:
    """The project modules one import statement names: ``from P import x`` is P.x when that is a module."""
    subs = [f"{name}.{n}" for n in node_names if f"{name}.{n}" in modules]
    return subs or ([name] if name in modules else [])


def _graph(modules: dict[str, Path]) -> dict[str, set[str]]:
    """module -> the project modules it imports (module level and inside functions; the implicit import of a
    parent package is not an edge)."""
    graph: dict[str, set[str]] = {}
    for mod, path in modules.items():
        edges: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                for alias in node.names:
                    edges.update(_resolve(alias.name, [], modules))
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                edges.update(_resolve(node.module, [a.name for a in node.names], modules))
        graph[mod] = edges - {mod}
    return graph


def _layer(mod: str) -> str:
    parts = mod.split(".")
    return parts[1] if len(parts) > 2 and parts[1] in LAYERS else "core"


def test_grip_imports_go_one_way_between_its_folders():
    modules = _project_modules()
    graph = _graph(modules)
    hits = [
        f"{mod} ({_layer(mod)}) imports {dep} ({_layer(dep)})"
        for mod, deps in sorted(graph.items())
        if mod.split(".")[0] == "grip" and mod not in FACADES
        for dep in sorted(deps)
        if dep.split(".")[0] == "grip" and dep not in FACADES and _layer(dep) not in LAYERS[_layer(mod)]
    ]
    assert not hits, (
        "imports against grip/'s layering (core <- data / runtime <- cli / loadtest):\n" + "\n".join(hits)
    )


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_import_cycle_in_the_project():
    graph = {m: d - FACADES for m, d in _graph(_project_modules()).items() if m not in FACADES}
    cycles = _cycles(graph)
    assert not cycles, "modules that import each other (directly or around a loop):\n" + "\n".join(
        " <-> ".join(c) for c in cycles
    )


def test_the_cycle_finder_finds_a_loop_and_only_a_loop():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set(), "c": {"b"}}) == []


def test_tools_is_not_an_installed_package():
    import tomllib

    find = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]["find"]
    from setuptools import find_packages

    installed = find_packages(str(ROOT), include=find["include"])
    assert "tools" not in installed and "grip.data" in installed and "grip.runtime" in installed, installed
    assert {p.split(".")[0] for p in installed} == {"grip", "model", "export", "service"}


# ----------------------------------------------------------------------------- missing packages
HIDE = textwrap.dedent(
    """
    import importlib.abc, sys

    class Hide(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name == {name!r} or name.startswith({name!r} + "."):
                raise ModuleNotFoundError(name + " is hidden in this process", name=name)
            return None

    sys.meta_path.insert(0, Hide())
    """
)


def _grip_without(module: str, args: list[str], tmp_path: Path) -> subprocess.CompletedProcess:
    (tmp_path / "sitecustomize.py").write_text(HIDE.format(name=module))
    env = {"PYTHONPATH": f"{tmp_path}:{ROOT}", "PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}
    return subprocess.run(
        [sys.executable, "-m", "grip", *args], cwd=ROOT, capture_output=True, text=True, env=env
    )


def test_grip_train_without_torch_names_the_missing_package(tmp_path):
    for stage in ("1", "2"):
        args = ["train", "--config", "configs/tiny.yaml", "--bench", str(tmp_path),
                "--out", str(tmp_path / "r"), "--stage", stage]  # fmt: skip
        res = _grip_without("torch", args, tmp_path)
        assert res.returncode == 2, res.stdout + res.stderr
        assert "needs the missing package 'torch'" in res.stderr and "Traceback" not in res.stderr


def test_a_missing_module_of_the_project_is_not_reported_as_a_missing_package(tmp_path):
    pytest.importorskip("torch")
    args = ["train", "--config", "configs/tiny.yaml", "--bench", str(tmp_path), "--out", str(tmp_path / "r"),
            "--stage", "2"]  # fmt: skip
    res = _grip_without("model.train_stage2", args, tmp_path)
    assert res.returncode == 1 and "Traceback" in res.stderr, res.stderr
    assert "ModuleNotFoundError" in res.stderr and "needs the missing package" not in res.stderr


def test_cli_missing_package_report_in_process(monkeypatch, capsys):
    from grip import cli

    fake = types.ModuleType("fake_command")
    fake.add_arguments = lambda parser: None

    def run(args):
        raise ModuleNotFoundError("No module named 'fancy_extra.core'", name="fancy_extra.core")

    fake.run = run
    monkeypatch.setitem(sys.modules, "fake_command", fake)
    monkeypatch.setitem(cli.COMMANDS, ("fake",), ("fake_command", "a test command"))
    assert cli.main(["fake"]) == 2
    assert "needs the missing package 'fancy_extra'" in capsys.readouterr().err
    monkeypatch.setitem(cli.COMMANDS, ("gone",), ("model.no_such_module", "a command whose module is gone"))
    with pytest.raises(ModuleNotFoundError, match="model.no_such_module"):
        cli.main(["gone"])
