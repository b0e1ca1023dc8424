"""``grip register --checkpoint CKPT ...``: the torch half of grip/cli/register.py (imported only when
a checkpoint is given). The torch model of a checkpoint runs stage 1 and, for a stage-2 checkpoint, stage 2
at stage 1's pose (or at ``initial_pose``: stage 1's matching and PnP are skipped); preprocessing, matching,
PnP, the acceptance rule and the response JSON are grip's (grip.runtime.preprocess, grip.runtime.pipeline,
grip.runtime.response), the very code the ONNX engine runs.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from grip.errors import GripInputError
from grip.runtime.pipeline import Registration, finish, register_with_up

SOLVERS = {"ransac": "score_ransac", "weighted": "weighted", "opencv": "opencv"}


def model_json(card: dict[str, Any], weights: Path | None, name: str) -> dict[str, Any]:
    """{"name", "version", "sha256", "stage"} of a checkpoint (sha256: a published card's, else computed)."""
    import hashlib

    sha = card.get("sha256")
    if sha is None and weights is not None and weights.is_file():
        sha = hashlib.sha256(weights.read_bytes()).hexdigest()
    stage = int(card.get("stage", 1))
    version = card.get("version") or f"stage{stage}-step{card.get('step')}"
    return {"name": name, "version": str(version), "sha256": sha, "stage": stage}


def registration_with_checkpoint(
    checkpoint: str | Path,
    rgb: np.ndarray,
    cloud: np.ndarray,
    K: np.ndarray,
    *,
    initial_pose: np.ndarray | None = None,
    solver: str | None = None,
    cloud_source: str = "cloud",
    loaded: tuple | None = None,
    threads: int | None = None,
    hypotheses: int = 1,
    cloud_up: Any = None,
) -> Registration:
    """Load ``checkpoint`` (stage 1 or 2; or pass ``loaded`` = load_any_checkpoint's result) and register
    ``rgb`` (H,W,3) uint8 with ``cloud`` (N,3) given ``K`` (3,3) -> a grip.runtime.pipeline.Registration
    (timings without ``decode`` / ``total``, which the caller owns). ``solver``: ransac / weighted / opencv
    (None: the config's); ``threads``: torch intra-op threads; ``hypotheses``: stage 2's T0 hypotheses
    (engine); ``cloud_up``: the up direction of the cloud's frame (grip.runtime.pipeline.register_with_up)."""
    if threads:
        import torch

        torch.set_num_threads(int(threads))
    from model.inference import (
        checkpoint_paths,
        checkpoint_stage,
        inference_spec,
        register_sample,
        sample_from_arrays,
    )
    from model.inference_stage2 import load_any_checkpoint, register_sample_stage2

    net, cfg, card = load_any_checkpoint(checkpoint) if loaded is None else loaded
    stage = checkpoint_stage(card)
    if initial_pose is not None and stage != 2:
        raise GripInputError("--initial-pose", "stage 1 does not take an initial pose: it needs a stage-2 "
                             "checkpoint", field="stage")  # fmt: skip
    method = None if solver is None else SOLVERS[solver]

    def run(cloud: np.ndarray, initial_pose: np.ndarray | None) -> Registration:
        t = time.perf_counter()
        sample = sample_from_arrays(rgb, cloud, K, cfg, source=cloud_source)
        timings: dict[str, float | None] = {"preprocess": 1000.0 * (time.perf_counter() - t)}
        if stage == 2:
            reg2 = register_sample_stage2(net, sample, cfg, initial_pose=initial_pose, method=method,
                                          use_depth_mask=False, hypotheses=hypotheses)  # fmt: skip
            final, stage1, T_init, refined = reg2.final, reg2.stage1, reg2.T_init, reg2.refined
            runs, chosen = reg2.runs, reg2.chosen_hypothesis
            timings.update(reg2.timings_ms)
        else:
            t = time.perf_counter()
            final = register_sample(net, sample, cfg, method=method, use_depth_mask=False)
            network_ms = 1000.0 * (time.perf_counter() - t) - final.pose_ms - final.match_ms
            timings.update(stage1=network_ms, stage1_matching=final.match_ms, stage1_pose=final.pose_ms)
            stage1, T_init, refined = final, None, False
            runs, chosen = [], 0
        model = model_json(card, checkpoint_paths(checkpoint)[0], cfg.name)
        acceptance = inference_spec(cfg).acceptance
        return finish(final, stage1, T_init, refined, acceptance, timings, model, stage2_expected=stage == 2,
                      runs=runs, chosen=chosen)  # fmt: skip

    return register_with_up(run, cloud, initial_pose, cloud_up, cloud_source)
