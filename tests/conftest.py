"""Fixtures shared by the torch tests: one intra-op thread, the tiny config and a toy training sample.

A torch test module opts in with
``pytestmark = [pytest.mark.torch, pytest.mark.usefixtures("one_torch_thread")]`` and asks for ``cfg`` /
``sample`` by name (nothing here imports torch or model/ unless a test uses it). ``load_benchmark_script``
imports one of the ``benchmarks/`` scripts for its tests.
"""

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "configs" / "tiny.yaml"


def load_benchmark_script(name: str):
    """Import ``benchmarks/NAME.py`` (a folder of scripts, not a package) as the module ``NAME``."""
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


@pytest.fixture
def one_torch_thread():
    """Small tensors: one intra-op thread is faster, and much faster on a busy 2-core machine."""
    torch = pytest.importorskip("torch")
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


@pytest.fixture(scope="session")
def stage2_bundle(tmp_path_factory):
    """The committed stage-2 checkpoint (weights/stage2-*.safetensors) exported once per test session: the
    trained stage-2 bundle the stage-2 engine tests run (the shipped bundle may be a stage-1 one)."""
    torch = pytest.importorskip("torch")
    pytest.importorskip("onnxscript")
    from export.bundle import export_bundle

    (checkpoint,) = sorted((ROOT / "weights").glob("stage2-*.safetensors"))
    out = tmp_path_factory.mktemp("stage2-bundle") / "bundle"
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        export_bundle(checkpoint, out)
    finally:
        torch.set_num_threads(old)
    return out


@pytest.fixture(scope="module")
def cfg():
    """The tiny model config (configs/tiny.yaml)."""
    from model.config import load_config

    return load_config(TINY)


@pytest.fixture(scope="module")
def sample(cfg):
    """A training sample (with targets) of toy pair 0 at 128x160 under the tiny config."""
    from grip.data.toy import toy_pair
    from model.data import prepare_sample

    rgb, depth, cloud, K, T = toy_pair(128, 160, seed=0)
    return prepare_sample(rgb, depth, cloud, K, T, cfg, train=True, rng=np.random.default_rng(0))


@pytest.fixture
def assert_overfits():
    """``assert_overfits(step, optimizer, steps)``: run ``steps`` optimiser steps on ``step()`` (a dict of
    losses with "loss", "coarse", "fine") and check that all three fall (the last five steps' mean total below
    0.6x the first). Returns the history (one dict of floats per step)."""

    def run(step, optimizer, steps):
        history = []
        for _ in range(steps):
            out = step()
            optimizer.zero_grad()
            out["loss"].backward()
            optimizer.step()
            history.append({k: float(v.detach()) for k, v in out.items()})
        first, last = history[0], history[-5:]
        assert np.mean([h["loss"] for h in last]) < 0.6 * first["loss"]
        assert np.mean([h["coarse"] for h in last]) < first["coarse"]
        assert np.mean([h["fine"] for h in last]) < first["fine"]
        return history

    return run


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    """A toy benchmark (grip.data.toy) with 2 train, 1 val and 2 test pairs at 128x160."""
    from grip.data.toy import write_toy_bench

    return write_toy_bench(tmp_path_factory.mktemp("bench"), {"train": 2, "val": 1, "test": 2}, 128, 160)


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory, cfg):
    """Randomly initialised tiny checkpoints: {"stage1": s1.safetensors, "stage2": s2.safetensors}; the
    stage-2 one holds the very same stage 1 (frozen) as the stage-1 one."""
    import torch

    from model.stage1 import Stage1Net
    from model.stage2 import GripNet
    from model.train import save_checkpoint

    out = tmp_path_factory.mktemp("checkpoints")
    torch.manual_seed(0)
    s1 = Stage1Net(cfg)
    net = GripNet(cfg, s1)
    paths = {"stage1": out / "s1.safetensors", "stage2": out / "s2.safetensors"}
    save_checkpoint(paths["stage1"], s1, cfg, {"stage": 1, "step": 0}, None)
    save_checkpoint(paths["stage2"], net, cfg, {"stage": 2, "step": 0}, None)
    return paths


@pytest.fixture(scope="module")
def pair(bench):
    """The first test pair of :func:`bench` (a grip.data.benchmark.Pair)."""
    from grip.data.benchmark import load_pairs

    return load_pairs(bench, "test")[0]


@pytest.fixture(scope="module")
def bundle(checkpoints, tmp_path_factory):
    """The ONNX bundle of the tiny stage-2 checkpoint (exported once per process: test_service_support)."""
    from test_service_support import tiny_bundle

    return tiny_bundle(checkpoints["stage2"], tmp_path_factory.mktemp("service-bundle"))
