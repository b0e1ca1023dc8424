"""The committed weights under weights/: each file is the one its card names (sha256), loads into the config
its card holds, and produces finite unit features on a toy pair."""

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from grip.data.toy import toy_pair  # noqa: E402
from model.data import prepare_sample  # noqa: E402
from model.inference import load_checkpoint, torch_inputs  # noqa: E402
from model.inference_stage2 import load_stage2_checkpoint  # noqa: E402

WEIGHTS = Path(__file__).resolve().parents[1] / "weights"
pytestmark = [pytest.mark.torch, pytest.mark.usefixtures("one_torch_thread")]
CARDS = sorted(WEIGHTS.glob("*.json"))


def test_weights_hold_the_latest_checkpoint_of_each_stage_with_its_lineage():
    """weights/ keeps one checkpoint per stage (older ones live in git history, named by the lineage)."""
    stages = [json.loads(p.read_text()).get("stage", 1) for p in CARDS]
    assert sorted(stages) == [1, 2], [p.stem for p in CARDS]
    for path in CARDS:
        lineage = json.loads(path.read_text())["lineage"]
        assert lineage and all({"name", "step", "commit"} <= set(e) for e in lineage), path.stem


@pytest.mark.parametrize("card_path", CARDS, ids=[p.stem for p in CARDS])
def test_committed_weights_match_their_card_and_load(card_path):
    card = json.loads(card_path.read_text())
    weights = card_path.with_suffix(".safetensors")
    assert hashlib.sha256(weights.read_bytes()).hexdigest() == card["sha256"]
    assert weights.stat().st_size <= 25e6
    assert {"data", "command", "evaluations"} <= set(card)
    assert card["name"] == card_path.stem  # what a bundle exported from it calls the model
    if card.get("stage", 1) == 2:
        load_stage2_checkpoint(weights)
        return
    net, cfg, _ = load_checkpoint(weights)
    rgb, depth, cloud, K, T = toy_pair(cfg.image.input_height, cfg.image.input_width, seed=3)
    sample = prepare_sample(rgb, depth, cloud, K, T, cfg, train=False, rng=np.random.default_rng(0))
    with torch.no_grad():
        for t in net(*torch_inputs(sample)):
            assert torch.isfinite(t).all()
            torch.testing.assert_close(t.norm(dim=1), torch.ones(len(t)), atol=1e-3, rtol=0)
