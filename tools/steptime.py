"""Measure the stage-1 training step time of a config on one pair (benchmark pair or the toy room).

    python -m tools.steptime --config configs/cpu-small.yaml --threads 1 [--bench BENCH] [--steps 8]

Prints the parameter count, the pyramid sizes and the median forward and forward+backward+Adam times
(the first step is a warm-up and not counted), with glibc malloc tuned as ``grip train`` tunes it
(``grip.allocator``; ``GRIP_MALLOC=default`` for glibc's defaults). Neighbour limits not in the config
are calibrated on the measured pair.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tools.steptime", description=__doc__.splitlines()[0])
    parser.add_argument("--config", required=True)
    parser.add_argument("--bench", default=None, help="use the first train pair of this benchmark")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--steps", type=int, default=8)
    args = parser.parse_args(argv)

    from grip.allocator import tune_malloc

    tuned = tune_malloc()  # as grip train does (GRIP_MALLOC=default: glibc's defaults)
    import torch

    torch.set_num_threads(args.threads)
    from grip.runtime.pyramid import PyramidConfig, calibrate_neighbor_limits
    from model.config import load_config
    from model.data import load_pair_arrays, prepare_sample, subset
    from model.inference import torch_inputs
    from model.stage1 import Stage1Net, count_parameters
    from model.train import Stage1Training, target_tensors

    cfg = load_config(args.config)
    if args.bench:
        from grip.data.benchmark import load_pairs

        pair = load_pairs(args.bench, "train")[0]
        rgb, depth, cloud = load_pair_arrays(pair)
        K, T = pair.K, pair.T_camera_from_cloud
    else:
        from grip.data.toy import toy_pair

        rgb, depth, cloud, K, T = toy_pair(480, 640, seed=3)
    if cfg.point.neighbor_limits is None:
        pc = cfg.point
        limits = (1,) * pc.num_stages
        pcfg = PyramidConfig(pc.num_stages, pc.base_voxel, pc.radius_factor, limits, pc.max_points)
        cloud_s = subset(cloud, pc.train_points, np.random.default_rng(0))
        cfg = cfg.with_neighbor_limits(calibrate_neighbor_limits([cloud_s], pcfg))
    sample = prepare_sample(rgb, depth, cloud, K, T, cfg, train=True, rng=np.random.default_rng(0))
    torch.manual_seed(0)
    net = Stage1Net(cfg)
    wrapper = Stage1Training(net)
    opt = torch.optim.Adam(net.parameters(), lr=1e-4)
    inputs, targets = torch_inputs(sample), target_tensors(sample)
    fwd, full = [], []
    for _ in range(args.steps + 1):
        t0 = time.perf_counter()
        out = wrapper(inputs, targets)
        t1 = time.perf_counter()
        opt.zero_grad()
        out["loss"].backward()
        opt.step()
        fwd.append(t1 - t0)
        full.append(time.perf_counter() - t0)
    t_prep = time.perf_counter()
    prepare_sample(rgb, depth, cloud, K, T, cfg, train=True, rng=np.random.default_rng(1))
    prep = time.perf_counter() - t_prep
    report = {
        "config": cfg.name,
        "threads": args.threads,
        "parameters": count_parameters(net),
        "points_per_level": [len(p) for p in sample.pyramid.points],
        "neighbor_limits": list(cfg.point.neighbor_limits or ()),
        "forward_s": round(float(np.median(fwd[1:])), 4),
        "step_s": round(float(np.median(full[1:])), 4),
        "data_prep_s": round(prep, 4),
        "pair": "bench" if args.bench else "toy",
        "malloc_tuned": tuned,
    }
    print(json.dumps(report))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
