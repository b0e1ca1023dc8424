# Session 17 (issue 26, the lever "a larger effective batch with a scaled lr"): cpu-e16-c1-acc8 for ONE
# process: 16 pairs per Adam step by accumulation alone (acc8 gets its 16 from 8 x 2 DDP ranks), lr 4e-4
# (sqrt(16) x the chain's 1e-4), warm-up 25 steps (400 pairs). The A/B against cpu-e16-c1-ft2k (1 pair per
# step, lr 1e-4) runs one core each, same --init and --seed, equal pairs: docs/stage1.md.
base: cpu-e16-c1-acc8.yaml
name: cpu-e16-c1-acc16
train:
  accumulate: 16
