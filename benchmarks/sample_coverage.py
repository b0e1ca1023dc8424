"""How many distinct training pairs a run draws: the trainer's pair order (``model.train.epoch_order``) over
``--steps`` optimizer steps of a config, for each ``train.epoch_sampling``, without training anything.

    python benchmarks/sample_coverage.py --config configs/cpu-e16-c1-acc8-rooms3.yaml --bench data/synth-c1 \
        --steps 744 --world 2 --seed 7        # c12: 744 steps of 2 ranks x 8 pairs

Prints the size of the training set (the bench's train split with the config's mix), the pairs drawn and
how many of them are distinct, per sampling mode.
"""

from __future__ import annotations

import argparse

from model.config import load_config
from model.data import PairDataset
from model.train import DistInfo, epoch_order


def distinct_draws(num_pairs: int, pairs_per_epoch: int, world: int, steps: int, accumulate: int, seed: int,
                   sampling: str) -> tuple[int, int]:  # fmt: skip
    """(pairs drawn, distinct pairs) over ``steps`` optimizer steps, as ``model.train`` deals them."""
    per_rank = max(1, pairs_per_epoch // world // accumulate)  # optimizer steps per epoch
    seen: set[int] = set()
    drawn = 0
    for step0 in range(0, steps, per_rank):
        epoch, n = step0 // per_rank, min(per_rank, steps - step0)
        for rank in range(world):
            info = DistInfo(rank, world)
            order = epoch_order(num_pairs, per_rank * accumulate, seed, epoch, 0, info, sampling)
            seen.update(order[: n * accumulate].tolist())
            drawn += n * accumulate
    return drawn, len(seen)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", required=True)
    ap.add_argument("--bench", required=True)
    ap.add_argument("--steps", type=int, required=True, help="optimizer steps of the run")
    ap.add_argument("--world", type=int, default=1, help="DDP ranks")
    ap.add_argument("--seed", type=int, default=None, help="the run's --seed (default: the config's)")
    args = ap.parse_args()
    cfg = load_config(args.config)
    tc = cfg.train
    n = len(PairDataset(args.bench, "train", cfg, train=True))
    seed = tc.seed if args.seed is None else args.seed
    print(f"training set: {n} pairs; {args.steps} steps x {args.world} ranks x {tc.accumulate} pairs")
    for sampling in ("permutation", "sweep"):
        drawn, distinct = distinct_draws(n, tc.steps_per_epoch or n, args.world, args.steps, tc.accumulate,
                                         seed, sampling)  # fmt: skip
        print(f"{sampling:>11}: {drawn} drawn, {distinct} distinct ({100 * distinct / drawn:.1f} %)")


if __name__ == "__main__":
    main()
