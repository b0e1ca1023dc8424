"""Does training collapse the features? A few Adam steps on four training pairs, printing the mean
coarse feature distance of positive / negative patch-node pairs, the per-channel spread of the coarse
features and the fine cosine of ground-truth vs shuffled pairs on the first pair.

    python -m tools.collapse_check --config configs/cpu-small.yaml --bench BENCH [--no-center] [--lr 5e-4]
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m tools.collapse_check", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--config", required=True)
    parser.add_argument("--bench", required=True)
    parser.add_argument("--lr", type=float, default=5e-4)
    parser.add_argument("--steps", type=int, default=24)
    parser.add_argument("--no-center", action="store_true", help="turn transformer.center_features off")
    args = parser.parse_args(argv)

    import torch

    torch.set_num_threads(1)
    from model.config import load_config
    from model.data import PairDataset
    from model.inference import torch_inputs
    from model.stage1 import Stage1Net
    from model.train import Stage1Training, calibrate, target_tensors

    cfg = load_config(args.config)
    if args.no_center:
        cfg = cfg.replace(transformer=dataclasses.replace(cfg.transformer, center_features=False))
    ds = PairDataset(args.bench, "train", cfg, train=True)
    cfg = calibrate(cfg, ds)
    ds.cfg = cfg
    torch.manual_seed(0)
    net = Stage1Net(cfg)
    wrapper = Stage1Training(net)
    opt = torch.optim.Adam(net.parameters(), lr=args.lr)
    n = len(ds)
    samples = [ds[i] for i in np.linspace(0, n - 1, 4).astype(int)]
    probe = samples[0]

    def stats() -> str:
        with torch.no_grad():
            ic, pc, iff, pf = (x.numpy() for x in net(*torch_inputs(probe)))
        t = probe.targets
        ov = t["overlaps"]
        valid = probe.img_patch_mask[:, None] & probe.pcd_node_mask[None]
        d = np.sqrt(np.maximum(2 - 2 * ic @ pc.T, 0))
        gt = (iff[t["gt_pixel"]] * pf[t["gt_point"]]).sum(1).mean()
        shuffled = (iff[t["gt_pixel"]] * pf[np.roll(t["gt_point"], 7)]).sum(1).mean()
        return (f"coarse dist pos {d[(ov > 0.3) & valid].mean():.3f} neg {d[(ov < 0.2) & valid].mean():.3f} "
                f"spread {ic.std(0).mean():.4f} | fine cos gt {gt:.3f} shuffled {shuffled:.3f}")  # fmt: skip

    print(f"step 0: {stats()}", flush=True)
    for i in range(args.steps):
        s = samples[i % len(samples)]
        loss = wrapper(torch_inputs(s), target_tensors(s))
        opt.zero_grad()
        loss["loss"].backward()
        opt.step()
        if (i + 1) % max(1, args.steps // 6) == 0:
            print(f"step {i + 1}: loss {float(loss['loss'].detach()):.3f} {stats()}", flush=True)
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
