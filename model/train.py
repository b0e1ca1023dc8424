"""Stage-1 trainer: Adam, lr per epoch or per step (:func:`lr_at`), gradient clipping, safetensors + JSON
checkpoints, ``--resume``, CSV (and TensorBoard when installed) logs, per-epoch validation (IR / FMR / RR via
grip.metrics), best checkpoint chosen on the val split only. DDP with ``torchrun`` (gloo) works: each
rank trains on its shard of the pairs, rank 0 validates and writes. The loop itself
(:func:`run_training`) is the stage-2 trainer's too (model.train_stage2): each stage passes a
:class:`StageLoop` with its network and optimiser, one step (losses and log.csv fields), its validation
and which val metrics are better.

Run folder layout: ``config.json`` (resolved), ``log.csv``, ``val.jsonl`` (one line per validation),
``last.{safetensors,json}`` (model + optimizer, for --resume), ``best.{safetensors,json}`` (model only).
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import json
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from torch import Tensor, nn

from grip import metrics
from grip.errors import GripInputError
from grip.runtime.pyramid import calibrate_neighbor_limits
from model import losses
from model.config import ModelConfig, TrainConfig, config_from_dict, config_to_dict
from model.data import PairDataset, Sample, coarse_overlaps_of, load_pair_arrays, subset
from model.inference import Registration, pair_result, register_sample, torch_inputs
from model.stage1 import Stage1Net, count_parameters


# ----------------------------------------------------------------------------- the training wrapper
class Stage1Training(nn.Module):
    """Wraps the network: forward(inputs, targets) -> dict of losses (targets stay out of the network).
    ``bf16``: the network runs under bfloat16 autocast on the inputs' device, its outputs go to the losses
    in float32."""

    def __init__(self, net: Stage1Net, bf16: bool = False):
        super().__init__()
        self.net = net
        self.cfg = net.config
        self.bf16 = bf16

    def forward(
        self, inputs: tuple[Any, ...], t: dict[str, Tensor] | list[dict[str, Tensor]]
    ) -> dict[str, Tensor]:
        """inputs: (images (K, 3, H, W), points, neighbors, subsampling, upsampling) of one fragment; t: the
        targets of each image (a list of K, or one dict for K = 1). The point side runs once; the losses are
        the means over the K images."""
        image, points, neighbors, _, upsampling = inputs
        views = t if isinstance(t, list) else [t]
        with torch.autocast(image.device.type, dtype=torch.bfloat16, enabled=self.bf16):
            pcd = self.net.point_features(*inputs[1:])
            feats = [self.net.image_features(image[k : k + 1], points, pcd, neighbors, upsampling)
                     for k in range(len(views))]  # fmt: skip
        terms = [self._losses(f, tk) for f, tk in zip(feats, views)]
        return {key: sum(x[key] for x in terms) / len(terms) for key in terms[0]}

    def _losses(self, f: Any, t: dict[str, Tensor]) -> dict[str, Tensor]:
        """The losses of one image's Stage1Features, in float32 -> {"loss", "coarse", "fine", "spread"}."""
        img_c, pcd_c = f.img_feats_c.float(), f.pcd_feats_c.float()
        total, coarse, fine = losses.circle_losses(
            img_c, pcd_c, f.img_feats_f.float(), f.pcd_feats_f.float(), t, self.cfg.loss
        )
        with torch.no_grad():  # collapse monitor: mean per-channel spread of the coarse features
            spread = 0.5 * (img_c.std(dim=0).mean() + pcd_c.std(dim=0).mean())
        out = {"coarse": coarse, "fine": fine, "spread": spread}
        if self.cfg.loss.aux:
            aux, out["aux_depth"], out["aux_normal"] = losses.aux_losses(
                *self.net.aux_predictions(f.img_map_f.float()), t, self.cfg.loss
            )
            total = total + aux
        return {"loss": total, **out}


def target_tensors(sample: Sample, device: torch.device | str = "cpu") -> dict[str, Tensor]:
    if sample.targets is None:
        raise GripInputError("sample", "sample was prepared without targets", field="targets")
    t = {k: torch.from_numpy(np.ascontiguousarray(v)).to(device) for k, v in sample.targets.items()}
    t["img_patch_mask"] = torch.from_numpy(sample.img_patch_mask).to(device)
    t["pcd_node_mask"] = torch.from_numpy(sample.pcd_node_mask).to(device)
    return t


def views_inputs(
    views: list[Sample], device: torch.device | str = "cpu"
) -> tuple[tuple[Any, ...], list[dict[str, Tensor]]]:
    """:class:`Stage1Training`'s arguments for K samples of one fragment (``model.data.prepare_views``):
    ((images (K, 3, H, W), points, neighbors, subsampling, upsampling), [targets of each view])."""
    inputs = torch_inputs(views[0], device)
    if len(views) > 1:
        inputs = (torch.cat([torch.from_numpy(v.image[None]) for v in views]).to(device), *inputs[1:])
    return inputs, [target_tensors(v, device) for v in views]


# ----------------------------------------------------------------------------- checkpoints
def save_checkpoint(
    path: Path,
    model: nn.Module,
    cfg: ModelConfig,
    card: dict[str, Any],
    optimizer: torch.optim.Optimizer | None,
) -> None:
    """Write ``path`` (.safetensors: ``model.*`` and optionally ``optim.*``) and its JSON card."""
    tensors = {f"model.{k}": v.detach().contiguous().cpu() for k, v in model.state_dict().items()}
    card = dict(card)
    card["config"] = config_to_dict(cfg)
    card["format"] = "grip-checkpoint-v1"
    if optimizer is not None:
        groups = []
        params = [p for g in optimizer.param_groups for p in g["params"]]
        for i, p in enumerate(params):
            st = optimizer.state.get(p, {})
            for key, value in st.items():
                if torch.is_tensor(value):
                    tensors[f"optim.{i}.{key}"] = value.detach().contiguous().cpu().reshape(value.shape)
        for g in optimizer.param_groups:
            groups.append({k: v for k, v in g.items() if k != "params" and isinstance(v, (int, float, bool))})
        card["optimizer"] = {"param_groups": groups, "num_params": len(params)}
    tmp = path.with_suffix(".tmp")
    save_file(tensors, str(tmp))
    os.replace(tmp, path)
    path.with_suffix(".json").write_text(json.dumps(card, indent=1))


def load_training_state(
    path: Path, model: nn.Module, optimizer: torch.optim.Optimizer | None
) -> dict[str, Any]:
    tensors = load_file(str(path))
    card = json.loads(path.with_suffix(".json").read_text())
    model.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model.")})
    if optimizer is not None and "optimizer" in card:
        params = [p for g in optimizer.param_groups for p in g["params"]]
        for i, p in enumerate(params):
            # Adam's step counter stays on the CPU (non-capturable Adam), its moments go to the parameter
            st = {k.split(".", 2)[2]: v if k.endswith(".step") else v.to(p.device)
                  for k, v in tensors.items() if k.startswith(f"optim.{i}.")}  # fmt: skip
            if st:
                optimizer.state[p] = st
    return card


# ----------------------------------------------------------------------------- helpers
def calibrate(cfg: ModelConfig, dataset: PairDataset) -> ModelConfig:
    """Fill point.neighbor_limits with the 80th percentile over the first training clouds."""
    if cfg.point.neighbor_limits is not None:
        return cfg
    rng = np.random.default_rng(cfg.train.seed)
    clouds = []
    n = min(len(dataset), cfg.train.calibration_clouds)
    for i in np.linspace(0, len(dataset) - 1, n).astype(int):
        clouds.append(subset(load_pair_arrays(dataset.pairs[int(i)])[2], cfg.point.train_points, rng))
    from grip.runtime.pyramid import PyramidConfig

    pc = cfg.point
    pcfg = PyramidConfig(pc.num_stages, pc.base_voxel, pc.radius_factor, (1,) * pc.num_stages, pc.max_points)
    return cfg.with_neighbor_limits(calibrate_neighbor_limits(clouds, pcfg))


def _identity(x: Any) -> Any:
    return x


@dataclass
class DistInfo:
    rank: int = 0
    world: int = 1

    @property
    def main(self) -> bool:
        return self.rank == 0


def _init_distributed(cuda: bool = False) -> DistInfo:
    """The torchrun rank / world (gloo on the CPU, nccl with ``cuda``: one GPU per rank, by LOCAL_RANK)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return DistInfo()
    import torch.distributed as dist

    if cuda:
        torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))
    if not dist.is_initialized():
        dist.init_process_group("nccl" if cuda else "gloo")
    return DistInfo(dist.get_rank(), dist.get_world_size())


def _log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def spread_indices(total: int, limit: int | None) -> np.ndarray:
    """<= ``limit`` (all when None) indices evenly spread over range(total): pairs over all the scenes."""
    n = total if limit is None else min(limit, total)
    return np.unique(np.linspace(0, total - 1, n).round().astype(int))


def validate(
    net: Stage1Net, cfg: ModelConfig, dataset: PairDataset, limit: int | None, method: str | None = None
) -> dict[str, Any]:
    """IR / FMR / RR ... of ``limit`` pairs evenly spread over ``dataset`` (grip.metrics.aggregate)."""
    net.eval()
    indices = spread_indices(len(dataset), limit)
    results, pir, pir_any, hub = [], [], [], []
    with torch.no_grad():
        for i in indices:
            sample = dataset[int(i)]
            reg = register_sample(net, sample, cfg, method=method)
            results.append(pair_result(sample, reg))
            pir.append(patch_inlier_ratio(sample, cfg, reg, peers=True))
            pir_any.append(patch_inlier_ratio(sample, cfg, reg))
            hub.append(hub_share(reg))
    net.train()
    out = metrics.aggregate(results, config={"name": cfg.name})
    out["mean"]["PIR"] = 100.0 * float(np.mean(pir)) if pir else 0.0
    out["mean"]["PIR_any"] = 100.0 * float(np.mean(pir_any)) if pir_any else 0.0
    out["mean"]["HUB"] = 100.0 * float(np.mean(hub)) if hub else 0.0
    return out


PEER_PIR_OVERLAP = 0.3


def patch_inlier_ratio(
    sample: Sample, cfg: ModelConfig, reg: Registration, overlaps: np.ndarray | None = None, *,
    peers: bool = False,
) -> float:  # fmt: skip
    """Fraction of the coarse (patch, node) matches that are right: ``peers`` = the peers' PIR (min of the
    image-side and point-side overlaps > 0.3), else ours (the larger overlap > 0, "PIR_any"). ``overlaps``
    (M, N_c): the sample's overlaps of that kind (min / max reduced), computed when not given."""
    m = reg.matches
    if len(m.coarse_img) == 0:
        return 0.0
    if overlaps is None:
        overlaps = coarse_overlaps_of(sample, cfg, reduce="min" if peers else "max")
    ov = overlaps[m.coarse_img, m.coarse_pcd]
    return float((ov > PEER_PIR_OVERLAP).mean() if peers else (ov > 0).mean())


def hub_share(reg: Registration) -> float:
    """Share of the coarse matches that go to the most-matched node: near 1 when one node is the nearest
    neighbour of almost every patch (the hubness seen in under-trained stage-1 models)."""
    nodes = reg.matches.coarse_pcd
    return float(np.bincount(nodes).max() / len(nodes)) if len(nodes) else 0.0


def _better(new: dict[str, Any], old: dict[str, Any] | None) -> bool:
    if old is None:
        return True
    key = lambda m: (m.get("RR") or 0.0, m.get("IR") or 0.0, m.get("PIR") or 0.0)  # noqa: E731
    return key(new) > key(old)


# ----------------------------------------------------------------------------- the loop both stages run
def lr_at(tc: TrainConfig, step: int, epoch: int, total_steps: int) -> float:
    """The learning rate of optimiser step ``step`` (0-based) in epoch ``epoch`` of a run planned for
    ``total_steps`` steps (train.schedule: "exponential" = lr x lr_decay^epoch; "cosine" = linear warm-up
    over warmup_steps, then a half cosine to lr x min_lr_ratio at total_steps, held there after)."""
    if tc.schedule == "exponential":
        return tc.lr * tc.lr_decay**epoch
    if step < tc.warmup_steps:
        return tc.lr * (step + 1) / tc.warmup_steps
    span = max(1, total_steps - tc.warmup_steps)
    t = min(1.0, (step - tc.warmup_steps) / span)
    floor = tc.lr * tc.min_lr_ratio
    return floor + 0.5 * (tc.lr - floor) * (1.0 + np.cos(np.pi * t))


@dataclass
class TrainState:
    """Where a run stands (the ``last`` card's fields): optimiser steps, the epoch, the steps done in it and
    the best val metrics so far."""

    step: int = 0
    epoch: int = 0
    epoch_step: int = 0
    best: dict[str, Any] | None = None


@dataclass
class ValReport:
    """One validation: ``metrics`` (val.jsonl fields, the checkpoints' "metrics", "best" when better),
    ``text`` (the log line after "val after step N: ") and ``extra`` (more val.jsonl fields)."""

    metrics: dict[str, Any]
    text: str
    extra: dict[str, Any] = dataclasses.field(default_factory=dict)


# one training step: (sample, pair index, epoch) -> (losses with "loss" / "coarse" / "fine", more log fields)
StepFn = Callable[[Sample, int, int], tuple[dict[str, Tensor], dict[str, Any]]]


@dataclass
class StageLoop:
    """What :func:`run_training` needs of a stage. ``card``: the first checkpoint-card fields ({"stage": 1},
    {"stage": 2, "stage1": ...}); ``net``: what the checkpoints hold; ``optimizer``: its parameters are the
    trained and clipped ones; ``validate``: None without a val split (then best = last at each epoch end);
    ``better(new, best)``: whether new val metrics beat the best; ``parameters``: summary.json's count;
    ``desc``: the progress bar's label before the epoch number."""

    card: dict[str, Any]
    net: nn.Module
    optimizer: torch.optim.Optimizer
    step: StepFn
    log_fields: list[str]
    validate: Callable[[], ValReport] | None
    better: Callable[[dict[str, Any], dict[str, Any] | None], bool]
    parameters: int
    desc: str = "epoch"
    # a context in which backward() does not all-reduce (DDP's no_sync): the accumulation micro-steps
    no_sync: Callable[[], Any] | None = None


def resume_config(cfg: ModelConfig, last: Path) -> tuple[ModelConfig, dict[str, Any]]:
    """``--resume``: the run's own config from the card of ``last``, with ``cfg``'s train.max_hours,
    train.epochs and train.num_workers (the caller's time budget, length and machine apply: ``--epochs``
    extends a finished run), and the card."""
    if not last.is_file():
        raise GripInputError(str(last), "--resume: no last checkpoint in the run folder", code="not_found")
    card = json.loads(last.with_suffix(".json").read_text())
    run_cfg = config_from_dict(card["config"], str(last))
    train = dataclasses.replace(run_cfg.train, max_hours=cfg.train.max_hours, epochs=cfg.train.epochs,
                                num_workers=cfg.train.num_workers)  # fmt: skip
    return run_cfg.replace(train=train), card


def restore_state(last: Path, net: nn.Module, optimizer: torch.optim.Optimizer) -> TrainState:
    """Load the model and optimiser of ``last`` and return where that run stood."""
    card = load_training_state(last, net, optimizer)
    return TrainState(int(card["step"]), int(card["epoch"]), int(card.get("epoch_step", 0)), card.get("best"))


def load_val_set(bench: str | Path, cfg: ModelConfig) -> PairDataset | None:
    """The validation pairs (evaluation samples): ``train.val_split`` of ``train.val_bench``, or of ``bench``
    when no val_bench is set; None (logged) when that split is missing or empty."""
    source, split = cfg.train.val_bench or bench, cfg.train.val_split
    try:
        val_set = PairDataset(source, split, cfg, train=False)
    except GripInputError:
        _log(f"no {split} split in {source}: validation skipped")
        return None
    if len(val_set) == 0:
        _log(f"the {split} split of {source} has no pairs: validation skipped")
        return None
    return val_set


def write_run_config(out: Path, cfg: ModelConfig) -> None:
    """Create the run folder and write its resolved ``config.json``."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(config_to_dict(cfg), indent=1))


def epoch_order(
    num_pairs: int, steps_per_epoch: int, seed: int, epoch: int, epoch_step: int, dist_info: DistInfo,
    sampling: str = "sweep",
) -> np.ndarray:  # fmt: skip
    """The pair indices this rank visits in ``epoch`` from its step ``epoch_step`` on, ``steps_per_epoch``
    steps per rank dealt to the ranks in turn. ``sweep`` (``train.epoch_sampling``, the default): the epochs
    walk one permutation of all pairs after the other (seeded by (seed, sweep)), so a run visits every pair
    once before any repeats even when an epoch is shorter than the set; ``permutation`` (before session 20):
    each epoch a new permutation seeded by (seed, epoch), cut or repeated to its steps, which over a run of
    E x S pairs drawn from N leaves about exp(-E S / N) of the set unseen while others repeat."""
    total = steps_per_epoch * dist_info.world
    if sampling == "permutation":
        perm = np.random.default_rng([seed, epoch]).permutation(num_pairs)
        order = np.resize(perm, total)
    else:
        pos = epoch * total + np.arange(total, dtype=np.int64)  # positions in the run's stream of pairs
        sweeps = pos // num_pairs
        order = np.empty(total, dtype=np.int64)
        for k in np.unique(sweeps):
            at = sweeps == k
            order[at] = np.random.default_rng([seed, int(k)]).permutation(num_pairs)[pos[at] % num_pairs]
    return order[dist_info.rank :: dist_info.world][epoch_step:]


class CsvLog:
    """``log.csv``: a new file with a header unless ``append`` and the file exists (then its own header's
    columns are kept, so a run resumed by a newer trainer with more fields stays aligned); flushed after each
    row. ``after_step``: on append, the rows of later steps are dropped first (a run resumed from its last
    checkpoint replays them)."""

    def __init__(self, path: Path, fields: list[str], append: bool, after_step: int | None = None):
        new = not path.is_file() or not append
        if not new:
            with open(path, newline="") as fh:
                rows = list(csv.reader(fh))
            fields = rows[0] if rows and rows[0] else fields
            if after_step is not None and "step" in fields:
                at = fields.index("step")
                kept = [r for r in rows[1:] if len(r) > at and r[at].isdigit() and int(r[at]) <= after_step]
                if len(kept) < len(rows) - 1:
                    with open(path, "w", newline="") as fh:
                        csv.writer(fh).writerows([fields, *kept])
        self.file = open(path, "w" if new else "a", newline="")
        self.csv = csv.DictWriter(self.file, fieldnames=fields, extrasaction="ignore")
        if new:
            self.csv.writeheader()

    def write(self, row: dict[str, Any]) -> None:
        self.csv.writerow(row)
        self.file.flush()

    def close(self) -> None:
        self.file.close()


def drop_jsonl_after(path: Path, step: int) -> None:
    """Remove the lines of ``path`` (JSONL with a "step" field) after ``step``: a resumed run validates those
    steps again."""
    if not path.is_file():
        return
    lines = path.read_text().splitlines()
    kept = [ln for ln in lines if ln.strip() and json.loads(ln).get("step", 0) <= step]
    if len(kept) < len(lines):
        path.write_text("".join(ln + "\n" for ln in kept))


def _summary_writer(out: Path) -> Any:
    try:
        from torch.utils.tensorboard import SummaryWriter

        return SummaryWriter(str(out / "tb"))
    except Exception:  # tensorboard is optional
        return None


class TermSignal:
    """``with TermSignal() as term``: SIGTERM sets ``term.seen`` instead of killing the process, so the loop
    stops after its current step, writes ``last`` and returns normally, closing its DataLoader workers (a
    trainer killed mid-step left its worker behind). Only in the main thread; the old handler is restored."""

    def __enter__(self) -> TermSignal:
        self.seen, self._old = False, None
        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGTERM, self._handle)
        return self

    def _handle(self, signum: int, frame: Any) -> None:
        self.seen = True

    def __exit__(self, *exc: object) -> None:
        if self._old is not None:
            signal.signal(signal.SIGTERM, self._old)


def _stop_together(want_stop: bool, dist_info: DistInfo) -> bool:
    """Whether any rank wants to stop (all ranks stop at the same step)."""
    if dist_info.world <= 1:
        return want_stop
    import torch.distributed as dist

    flag = torch.tensor([1.0 if want_stop else 0.0])
    dist.all_reduce(flag, op=dist.ReduceOp.MAX)
    return bool(flag.item() > 0)


def run_training(stage: StageLoop, cfg: ModelConfig, out: Path, train_set: PairDataset, state: TrainState,
                 **kwargs: Any) -> dict[str, Any]:  # fmt: skip
    """:func:`_train_epochs` with SIGTERM turned into a stop after the current step (:class:`TermSignal`):
    ``last`` written, no validation, ``summary["terminated"]`` true, a normal return."""
    with TermSignal() as term:
        return _train_epochs(stage, cfg, out, train_set, state, term=term, **kwargs)


def _train_epochs(
    stage: StageLoop, cfg: ModelConfig, out: Path, train_set: PairDataset, state: TrainState, *,
    resume: bool, max_steps: int | None, quiet: bool, term: TermSignal, dist_info: DistInfo | None = None,
    tensorboard: bool = False,
) -> dict[str, Any]:  # fmt: skip
    """The epochs of a run from ``state`` (updated in place): lr from :func:`lr_at`, the seeded
    order of :func:`epoch_order`, ``stage.step``, backward, gradient clipping and Adam step; ``log.csv`` every
    train.log_every steps; ``last`` every train.save_every steps; stops at ``max_steps`` / train.max_hours.
    After each epoch (or the stop): validation (``val.jsonl``, ``best`` when ``stage.better``) and ``last``.
    Rank 0 logs, validates and writes. Returns the summary, written to ``summary.json``."""
    dist_info = dist_info or DistInfo()
    tc = cfg.train
    optimizer = stage.optimizer
    params = [p for g in optimizer.param_groups for p in g["params"]]
    writer = _summary_writer(out) if tensorboard and dist_info.main else None
    log = (
        CsvLog(out / "log.csv", stage.log_fields, append=resume, after_step=state.step)
        if dist_info.main
        else None
    )
    if resume and dist_info.main:
        drop_jsonl_after(out / "val.jsonl", state.step)
    n_acc = tc.accumulate  # pairs per optimizer step and rank
    steps_per_epoch = max(1, (tc.steps_per_epoch or len(train_set)) // dist_info.world // n_acc)
    t_start = time.time()
    stop = False
    from tqdm import tqdm

    summary: dict[str, Any] = {"parameters": stage.parameters}
    step_times: list[float] = []
    s = state

    def checkpoint(kind: str, val: dict[str, Any] | None = None) -> None:
        c = {**stage.card, "step": s.step, "epoch": s.epoch, "epoch_step": s.epoch_step, "best": s.best,
             "metrics": val, "time": time.time()}  # fmt: skip
        save_checkpoint(out / f"{kind}.safetensors", stage.net, cfg, c, optimizer if kind == "last" else None)

    total_steps = tc.epochs * steps_per_epoch

    def set_lr() -> float:
        lr = lr_at(tc, s.step, s.epoch, total_steps)
        for g in optimizer.param_groups:
            g["lr"] = lr * g.get("lr_scale", 1.0)
        return lr

    while s.epoch < tc.epochs and not stop:
        lr = set_lr()
        train_set.set_epoch(s.epoch)
        order = epoch_order(len(train_set), steps_per_epoch * n_acc, tc.seed, s.epoch, s.epoch_step * n_acc,
                            dist_info, tc.epoch_sampling)  # fmt: skip
        loader = torch.utils.data.DataLoader(
            train_set, batch_size=None, sampler=order.tolist(), collate_fn=_identity,
            num_workers=tc.num_workers, persistent_workers=False,
        )  # fmt: skip
        bar = tqdm(total=steps_per_epoch, initial=s.epoch_step, desc=f"{stage.desc} {s.epoch}",
                   disable=quiet or None, mininterval=5.0, file=sys.stderr)  # fmt: skip
        t_data = time.time()
        micro, vals = 0, {}
        for index, sample in zip(order.tolist(), loader):
            if micro == 0:
                data_s = time.time() - t_data
                t0 = time.time()
                if tc.schedule != "exponential":
                    lr = set_lr()
                optimizer.zero_grad(set_to_none=True)
                vals = {}  # the mean of each loss over the step's pairs
            micro += 1
            quiet_sync = micro < n_acc and stage.no_sync is not None  # all-reduce on the last micro-step only
            with stage.no_sync() if quiet_sync else contextlib.nullcontext():
                out_losses, fields = stage.step(sample, int(index), s.epoch)
                (out_losses["loss"] / n_acc).backward()
            for k, v in out_losses.items():
                vals[k] = vals.get(k, 0.0) + float(v.detach()) / n_acc
            if micro < n_acc:
                continue
            micro = 0
            if tc.grad_clip and tc.grad_clip > 0:
                torch.nn.utils.clip_grad_norm_(params, tc.grad_clip)
            optimizer.step()
            s.step += 1
            s.epoch_step += 1
            step_s = time.time() - t0
            step_times.append(step_s)
            bar.update(1)
            if log is not None and (s.step % tc.log_every == 0 or s.step == 1):
                log.write({"step": s.step, "epoch": s.epoch, **{k: round(v, 5) for k, v in vals.items()},
                           "lr": lr, "step_s": round(step_s, 4), "data_s": round(data_s, 4),
                           **fields})  # fmt: skip
                if writer is not None:
                    for k, v in vals.items():
                        writer.add_scalar(f"train/{k}", v, s.step)
                bar.set_postfix(
                    loss=f"{vals['loss']:.3f}", c=f"{vals['coarse']:.3f}", f=f"{vals['fine']:.3f}"
                )
            if dist_info.main and tc.save_every and s.step % tc.save_every == 0:
                checkpoint("last")
            want_stop = (
                term.seen
                or (max_steps is not None and s.step >= max_steps)
                or (tc.max_hours is not None and time.time() - t_start > tc.max_hours * 3600)
            )
            if _stop_together(want_stop, dist_info):
                stop = True
                break
            t_data = time.time()
        bar.close()
        epoch_done = s.epoch_step >= steps_per_epoch
        if epoch_done:
            s.epoch += 1
            s.epoch_step = 0
        if dist_info.main:
            val = None
            if term.seen:
                _log(f"SIGTERM: stopped after step {s.step}; last saved, no validation")
            elif stage.validate is not None and (epoch_done or stop):
                t_v = time.time()
                report = stage.validate()
                val = report.metrics
                with open(out / "val.jsonl", "a") as fh:
                    fh.write(json.dumps({"step": s.step, "epoch": s.epoch, **val, **report.extra}) + "\n")
                _log(f"val after step {s.step}: {report.text} ({time.time() - t_v:.0f} s)")
                if writer is not None:
                    for k in ("IR", "FMR", "RR"):
                        writer.add_scalar(f"val/{k}", val[k], s.step)
                if stage.better(val, s.best):
                    s.best = dict(val, step=s.step, epoch=s.epoch)
                    checkpoint("best", val)
            elif stage.validate is None:
                checkpoint("best")
            checkpoint("last", val)
        if dist_info.world > 1:
            import torch.distributed as dist

            dist.barrier()
    if log is not None:
        log.close()
    if writer is not None:
        writer.close()
    summary.update(
        steps=s.step, epochs=s.epoch, best=s.best, hours=(time.time() - t_start) / 3600, terminated=term.seen,
        median_step_s=float(np.median(step_times)) if step_times else None,
    )  # fmt: skip
    if dist_info.main:
        (out / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary


# ----------------------------------------------------------------------------- the stage-1 trainer
def stage1_param_groups(
    net: Stage1Net, context_lr_scale: float, encoder_lr_scale: float = 1.0
) -> list[dict[str, Any]]:
    """Adam parameter groups: everything at the run's lr; the fine-context layers (when the config has them)
    at ``context_lr_scale`` times it and a pretrained EfficientNet encoder (``image_backbone.encoder``) at
    ``encoder_lr_scale`` times it (``lr_scale``, applied by the loop whenever it sets the lr)."""
    ctx, enc, rest = [], [], []
    for name, p in net.named_parameters():
        if name.split(".")[0] in net.CONTEXT_LAYERS:
            ctx.append(p)
        elif name.startswith("image_backbone.encoder."):
            enc.append(p)
        else:
            rest.append(p)
    groups: list[dict[str, Any]] = [{"params": rest}]
    if ctx:
        groups.append({"params": ctx, "lr_scale": float(context_lr_scale)})
    if enc:
        groups.append({"params": enc, "lr_scale": float(encoder_lr_scale)})
    return groups


def new_stage1(cfg: ModelConfig) -> Stage1Net:
    """A freshly initialised stage-1 network; with ``image.pretrained`` its encoder starts from the ImageNet
    weights of the wheel (model.efficientnet)."""
    net = Stage1Net(cfg)
    if cfg.image.pretrained:
        from model import efficientnet

        efficientnet.load_pretrained(net.image_backbone.encoder)
    return net


def init_weights(
    net: nn.Module, src: dict[str, Tensor], name: str, *, partial: bool, skip: tuple[str, ...] = ()
) -> tuple[list[str], list[str]]:
    """Load ``src`` into ``net`` for ``--init``; returns (loaded keys, skipped source keys).

    Tensors of ``net`` that ``src`` lacks keep their initialisation (a layer the source run did not have).
    A source tensor of another shape, or one ``net`` lacks, is an error unless ``partial`` (then skipped:
    e.g. the encoder and image backbone of a 4-stage run carried into a 3-stage config). Source tensors whose
    name starts with one of ``skip`` are never loaded (``--init-skip``: the same modules reset in an
    ablation's control arm as a reshaped config resets in its other arm).
    """
    own = net.state_dict()
    unknown = [p for p in skip if not any(k.startswith(p) for k in src)]
    if unknown:
        raise GripInputError(name, f"--init-skip: no tensor of the checkpoint starts with {unknown}",
                             field="weights")  # fmt: skip
    misfit = [k for k, v in src.items() if k not in own or own[k].shape != v.shape]
    skipped = [k for k in src if k in misfit or k.startswith(tuple(skip))]
    if misfit and not partial:
        detail = [f"{k} {tuple(src[k].shape)} vs {tuple(own[k].shape) if k in own else 'absent'}"
                  for k in misfit[:3]]  # fmt: skip
        raise GripInputError(name, f"--init weights do not fit the config ({len(misfit)} tensors: "
                             f"{'; '.join(detail)}); --init-partial skips them", field="weights")  # fmt: skip
    kept = {k: v for k, v in src.items() if k not in skipped}
    net.load_state_dict(kept, strict=False)
    return list(kept), skipped


LOG_FIELDS = ["step", "epoch", "loss", "coarse", "fine", "spread", "lr", "step_s", "data_s", "points",
              "nodes", "gt", "images"]  # fmt: skip


def train_stage1(
    cfg: ModelConfig, bench: str | Path, out: str | Path, *, resume: bool = False, init: str | None = None,
    init_partial: bool = False, init_skip: tuple[str, ...] = (), max_steps: int | None = None,
    quiet: bool = False, device: str = "cpu", bf16: bool = False,
) -> dict[str, Any]:  # fmt: skip
    """Train stage 1 on ``bench`` into ``out`` on ``device`` (``bf16``: :class:`Stage1Training`'s autocast).
    Returns a summary (steps, best val metrics, timing)."""
    dev = torch.device(device)
    dist_info = _init_distributed(cuda=dev.type == "cuda")
    if dev.type == "cuda" and dist_info.world > 1:
        dev = torch.device("cuda", torch.cuda.current_device())
    out = Path(out)
    torch.manual_seed(cfg.train.seed)
    train_set = PairDataset(bench, "train", cfg, train=True, seed=cfg.train.seed)
    if len(train_set) == 0:
        raise GripInputError(str(bench), "the train split has no pairs", field="train")
    last = out / "last.safetensors"
    cfg = resume_config(cfg, last)[0] if resume else calibrate(cfg, train_set)
    tc = cfg.train
    train_set.cfg = cfg
    val_set = load_val_set(bench, cfg)
    net = Stage1Net(cfg) if resume or init else new_stage1(cfg)
    if init and not resume:
        from model.inference import load_checkpoint

        src, src_cfg, _ = load_checkpoint(init)
        kept, skipped = init_weights(net, src.state_dict(), init, partial=init_partial, skip=init_skip)
        if dist_info.main and src_cfg.train.seed == tc.seed:
            _log(f"warning: --init {init} was trained with seed {tc.seed} too, so this run replays its pair "
                 "order, augmentation and fine anchors; pass --seed N for new samples")  # fmt: skip
        if dist_info.main:
            missing = [k for k in net.state_dict() if k not in kept]
            extra = f", {len(skipped)} of the source skipped {skipped[:4]}" if skipped else ""
            _log(
                f"--init {init}: {len(kept)} tensors loaded, {len(missing)} keep their initialisation "
                f"{missing[:4]}{extra}"
            )
    net.to(dev)
    wrapper: nn.Module = Stage1Training(net, bf16=bf16)
    optimizer = torch.optim.Adam(stage1_param_groups(net, tc.context_lr_scale, tc.encoder_lr_scale), lr=tc.lr,
                                 weight_decay=tc.weight_decay)  # fmt: skip
    state = restore_state(last, net, optimizer) if resume else TrainState()
    if dist_info.world > 1:
        wrapper = nn.parallel.DistributedDataParallel(
            wrapper, device_ids=[dev] if dev.type == "cuda" else None
        )
    if dist_info.main:
        write_run_config(out, cfg)
        _log(f"stage 1 '{cfg.name}': {count_parameters(net):,} parameters, {len(train_set)} train pairs, "
             f"neighbor limits {cfg.point.neighbor_limits}, world {dist_info.world}, {dev}"
             f"{' bf16' if bf16 else ''}")  # fmt: skip

    def step(
        sample: Sample | list[Sample], index: int, epoch: int
    ) -> tuple[dict[str, Tensor], dict[str, Any]]:
        views = sample if isinstance(sample, list) else [sample]  # K views with train.images_per_step
        out_losses = wrapper(*views_inputs(views, dev))
        sizes = {"points": len(views[0].pyramid.points[0]), "nodes": len(views[0].pyramid.points[-1]),
                 "gt": sum(len(v.targets["gt_pixel"]) for v in views), "images": len(views)}  # fmt: skip
        return out_losses, sizes

    def validation() -> ValReport:
        val = validate(net, cfg, val_set, tc.val_pairs)["mean"]
        text = (f"PIR {val['PIR']:.1f} (>0: {val['PIR_any']:.1f}, hub {val['HUB']:.0f}) IR {val['IR']:.1f} "
                f"FMR {val['FMR']:.1f} "
                f"RR {val['RR']:.1f}")  # fmt: skip
        return ValReport(val, text)

    stage = StageLoop(
        card={"stage": 1}, net=net, optimizer=optimizer, step=step,
        log_fields=LOG_FIELDS + (["aux_depth", "aux_normal"] if cfg.loss.aux else []),
        validate=None if val_set is None else validation, better=_better, parameters=count_parameters(net),
        no_sync=getattr(wrapper, "no_sync", None),
    )  # fmt: skip
    summary = run_training(stage, cfg, out, train_set, state, resume=resume, max_steps=max_steps, quiet=quiet,
                           dist_info=dist_info, tensorboard=True)  # fmt: skip
    if dist_info.world > 1:
        import torch.distributed as dist

        dist.destroy_process_group()
    return summary
