"""Stage-1 trainer: Adam, lr x decay per epoch, gradient clipping, safetensors + JSON checkpoints,
``--resume``, CSV (and TensorBoard when installed) logs, per-epoch validation (IR / FMR / RR via
grip.metrics), best checkpoint chosen on the val split only. DDP with ``torchrun`` (gloo) works: each
rank trains on its shard of the pairs, rank 0 validates and writes.

Run folder layout: ``config.json`` (resolved), ``log.csv``, ``val.jsonl`` (one line per validation),
``last.{safetensors,json}`` (model + optimizer, for --resume), ``best.{safetensors,json}`` (model only).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from torch import Tensor, nn

from grip import metrics
from grip.errors import GripInputError
from grip.pyramid import calibrate_neighbor_limits
from model import losses
from model.config import ModelConfig, config_to_dict
from model.data import PairDataset, Sample, compute_targets, load_pair_arrays, subset
from model.inference import Registration, pair_result, register_sample, torch_inputs
from model.stage1 import Stage1Net, count_parameters


# ----------------------------------------------------------------------------- the training wrapper
class Stage1Training(nn.Module):
    """Wraps the network: forward(inputs, targets) -> dict of losses (targets stay out of the network)."""

    def __init__(self, net: Stage1Net):
        super().__init__()
        self.net = net
        self.cfg = net.config

    def forward(self, inputs: tuple[Any, ...], t: dict[str, Tensor]) -> dict[str, Tensor]:
        img_c, pcd_c, img_f, pcd_f = self.net(*inputs)
        total, coarse, fine = losses.circle_losses(img_c, pcd_c, img_f, pcd_f, t, self.cfg.loss)
        with torch.no_grad():  # collapse monitor: mean per-channel spread of the coarse features
            spread = 0.5 * (img_c.std(dim=0).mean() + pcd_c.std(dim=0).mean())
        return {"loss": total, "coarse": coarse, "fine": fine, "spread": spread}


def target_tensors(sample: Sample, device: torch.device | str = "cpu") -> dict[str, Tensor]:
    if sample.targets is None:
        raise GripInputError("sample", "sample was prepared without targets", field="targets")
    t = {k: torch.from_numpy(np.ascontiguousarray(v)).to(device) for k, v in sample.targets.items()}
    t["img_patch_mask"] = torch.from_numpy(sample.img_patch_mask).to(device)
    t["pcd_node_mask"] = torch.from_numpy(sample.pcd_node_mask).to(device)
    return t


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
            st = {k.split(".", 2)[2]: v for k, v in tensors.items() if k.startswith(f"optim.{i}.")}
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
    from grip.pyramid import PyramidConfig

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


def _init_distributed() -> DistInfo:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return DistInfo()
    import torch.distributed as dist

    if not dist.is_initialized():
        dist.init_process_group("gloo")
    return DistInfo(dist.get_rank(), dist.get_world_size())


def _log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def validate(
    net: Stage1Net, cfg: ModelConfig, dataset: PairDataset, limit: int | None, method: str | None = None
) -> dict[str, Any]:
    """IR / FMR / RR ... of ``limit`` pairs evenly spread over ``dataset`` (grip.metrics.aggregate)."""
    net.eval()
    n = len(dataset) if limit is None else min(limit, len(dataset))
    indices = np.unique(np.linspace(0, len(dataset) - 1, n).round().astype(int))  # spread over the scenes
    results, pir, hub = [], [], []
    with torch.no_grad():
        for i in indices:
            sample = dataset[int(i)]
            reg = register_sample(net, sample, cfg, method=method)
            results.append(pair_result(sample, reg))
            pir.append(patch_inlier_ratio(sample, cfg, reg))
            hub.append(hub_share(reg))
    net.train()
    out = metrics.aggregate(results, config={"name": cfg.name})
    out["mean"]["PIR"] = 100.0 * float(np.mean(pir)) if pir else 0.0
    out["mean"]["HUB"] = 100.0 * float(np.mean(hub)) if hub else 0.0
    return out


def patch_inlier_ratio(sample: Sample, cfg: ModelConfig, reg: Registration) -> float:
    """Fraction of the coarse (patch, node) matches with ground-truth overlap > 0 (the peers' PIR)."""
    m = reg.matches
    if len(m.coarse_img) == 0:
        return 0.0
    overlaps = compute_targets(sample, cfg, np.random.default_rng(0))["overlaps"]
    return float((overlaps[m.coarse_img, m.coarse_pcd] > 0).mean())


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


# ----------------------------------------------------------------------------- the loop
def train_stage1(
    cfg: ModelConfig, bench: str | Path, out: str | Path, *, resume: bool = False, init: str | None = None,
    max_steps: int | None = None, quiet: bool = False,
) -> dict[str, Any]:  # fmt: skip
    """Train stage 1 on ``bench`` into ``out``. Returns a summary (steps, best val metrics, timing)."""
    dist_info = _init_distributed()
    out = Path(out)
    tc = cfg.train
    torch.manual_seed(tc.seed)
    train_set = PairDataset(bench, "train", cfg, train=True, seed=tc.seed)
    if len(train_set) == 0:
        raise GripInputError(str(bench), "the train split has no pairs", field="train")
    last = out / "last.safetensors"
    card: dict[str, Any] = {}
    if resume:
        if not last.is_file():
            raise GripInputError(
                str(last), "--resume: no last checkpoint in the run folder", code="not_found"
            )
        from model.config import config_from_dict

        wanted_hours = cfg.train.max_hours  # the caller's time budget applies to the resumed run
        cfg = config_from_dict(json.loads(last.with_suffix(".json").read_text())["config"], str(last))
        cfg = cfg.replace(train=dataclasses.replace(cfg.train, max_hours=wanted_hours))
        tc = cfg.train
    else:
        cfg = calibrate(cfg, train_set)
    train_set.cfg = cfg
    val_set = None
    try:
        val_set = PairDataset(bench, "val", cfg, train=False)
    except GripInputError:
        _log("no val split: validation skipped")
    net = Stage1Net(cfg)
    if init and not resume:
        from model.inference import load_checkpoint

        src, _, _ = load_checkpoint(init)
        net.load_state_dict(src.state_dict())
    wrapper: nn.Module = Stage1Training(net)
    optimizer = torch.optim.Adam(net.parameters(), lr=tc.lr, weight_decay=tc.weight_decay)
    step, epoch, epoch_step, best = 0, 0, 0, None
    if resume:
        card = load_training_state(last, net, optimizer)
        step, epoch, epoch_step = int(card["step"]), int(card["epoch"]), int(card.get("epoch_step", 0))
        best = card.get("best")
    if dist_info.world > 1:
        wrapper = nn.parallel.DistributedDataParallel(wrapper)
    if dist_info.main:
        out.mkdir(parents=True, exist_ok=True)
        (out / "config.json").write_text(json.dumps(config_to_dict(cfg), indent=1))
        _log(f"stage 1 '{cfg.name}': {count_parameters(net):,} parameters, {len(train_set)} train pairs, "
             f"neighbor limits {cfg.point.neighbor_limits}, world {dist_info.world}")  # fmt: skip
    writer = None
    if dist_info.main:
        try:
            from torch.utils.tensorboard import SummaryWriter

            writer = SummaryWriter(str(out / "tb"))
        except Exception:  # tensorboard is optional
            writer = None
    log_path = out / "log.csv"
    fields = [
        "step",
        "epoch",
        "loss",
        "coarse",
        "fine",
        "spread",
        "lr",
        "step_s",
        "data_s",
        "points",
        "nodes",
        "gt",
    ]
    log_file = None
    if dist_info.main:
        new = not log_path.is_file() or not resume
        log_file = open(log_path, "w" if new else "a", newline="")
        log_csv = csv.DictWriter(log_file, fieldnames=fields)
        if new:
            log_csv.writeheader()
    steps_per_epoch = tc.steps_per_epoch or len(train_set)
    steps_per_epoch = max(1, steps_per_epoch // dist_info.world)
    t_start = time.time()
    stop = False
    from tqdm import tqdm

    summary: dict[str, Any] = {"parameters": count_parameters(net)}
    step_times: list[float] = []

    def checkpoint(kind: str, val: dict[str, Any] | None = None) -> None:
        c = {"stage": 1, "step": step, "epoch": epoch, "epoch_step": epoch_step, "best": best,
             "metrics": val, "time": time.time()}  # fmt: skip
        save_checkpoint(out / f"{kind}.safetensors", net, cfg, c, optimizer if kind == "last" else None)

    while epoch < tc.epochs and not stop:
        lr = tc.lr * tc.lr_decay**epoch
        for g in optimizer.param_groups:
            g["lr"] = lr
        train_set.set_epoch(epoch)
        perm = np.random.default_rng([tc.seed, epoch]).permutation(len(train_set))
        order = np.resize(perm, steps_per_epoch * dist_info.world)[dist_info.rank :: dist_info.world]
        order = order[epoch_step:]
        loader = torch.utils.data.DataLoader(
            train_set, batch_size=None, sampler=order.tolist(), collate_fn=_identity,
            num_workers=tc.num_workers, persistent_workers=False,
        )  # fmt: skip
        bar = tqdm(total=steps_per_epoch, initial=epoch_step, desc=f"epoch {epoch}", disable=quiet or None,
                   mininterval=5.0, file=sys.stderr)  # fmt: skip
        t_data = time.time()
        for sample in loader:
            data_s = time.time() - t_data
            t0 = time.time()
            inputs = torch_inputs(sample)
            out_losses = wrapper(inputs, target_tensors(sample))
            optimizer.zero_grad(set_to_none=True)
            out_losses["loss"].backward()
            if tc.grad_clip and tc.grad_clip > 0:
                torch.nn.utils.clip_grad_norm_(net.parameters(), tc.grad_clip)
            optimizer.step()
            step += 1
            epoch_step += 1
            step_s = time.time() - t0
            step_times.append(step_s)
            bar.update(1)
            vals = {k: float(v.detach()) for k, v in out_losses.items()}
            if dist_info.main and (step % tc.log_every == 0 or step == 1):
                row = {"step": step, "epoch": epoch, **{k: round(v, 5) for k, v in vals.items()}, "lr": lr,
                       "step_s": round(step_s, 4), "data_s": round(data_s, 4),
                       "points": len(sample.pyramid.points[0]), "nodes": len(sample.pyramid.points[-1]),
                       "gt": len(sample.targets["gt_pixel"])}  # fmt: skip
                log_csv.writerow(row)
                log_file.flush()
                if writer is not None:
                    for k, v in vals.items():
                        writer.add_scalar(f"train/{k}", v, step)
                bar.set_postfix(
                    loss=f"{vals['loss']:.3f}", c=f"{vals['coarse']:.3f}", f=f"{vals['fine']:.3f}"
                )
            if dist_info.main and tc.save_every and step % tc.save_every == 0:
                checkpoint("last")
            want_stop = (max_steps is not None and step >= max_steps) or (
                tc.max_hours is not None and time.time() - t_start > tc.max_hours * 3600
            )
            if dist_info.world > 1:  # all ranks stop at the same step
                import torch.distributed as dist

                flag = torch.tensor([1.0 if want_stop else 0.0])
                dist.all_reduce(flag, op=dist.ReduceOp.MAX)
                want_stop = bool(flag.item() > 0)
            if want_stop:
                stop = True
                break
            t_data = time.time()
        bar.close()
        epoch_done = epoch_step >= steps_per_epoch
        if epoch_done:
            epoch += 1
            epoch_step = 0
        val = None
        if dist_info.main:
            if val_set is not None and (epoch_done or stop):
                t_v = time.time()
                summary_v = validate(net, cfg, val_set, tc.val_pairs)
                val = summary_v["mean"]
                with open(out / "val.jsonl", "a") as fh:
                    fh.write(json.dumps({"step": step, "epoch": epoch, **val}) + "\n")
                _log(f"val after step {step}: PIR {val['PIR']:.1f} (hub {val['HUB']:.0f}) IR {val['IR']:.1f} "
                     f"FMR {val['FMR']:.1f} RR {val['RR']:.1f} ({time.time() - t_v:.0f} s)")  # fmt: skip
                if writer is not None:
                    for k in ("IR", "FMR", "RR"):
                        writer.add_scalar(f"val/{k}", val[k], step)
                if _better(val, best):
                    best = dict(val, step=step, epoch=epoch)
                    checkpoint("best", val)
            elif val_set is None:
                checkpoint("best")
            checkpoint("last", val)
        if dist_info.world > 1:
            import torch.distributed as dist

            dist.barrier()
    if log_file is not None:
        log_file.close()
    if writer is not None:
        writer.close()
    summary.update(
        steps=step,
        epochs=epoch,
        best=best,
        hours=(time.time() - t_start) / 3600,
        median_step_s=float(np.median(step_times)) if step_times else None,
    )
    if dist_info.main:
        (out / "summary.json").write_text(json.dumps(summary, indent=1))
    if dist_info.world > 1:
        import torch.distributed as dist

        dist.destroy_process_group()
    return summary
