# Session 16 (issue 26, the lever "a larger effective batch with a scaled lr"): the chain's recipe
# (cpu-e16-c1-ft2k: a fresh Adam, warm-up + cosine to 5 %) with each Adam step averaging 8 pairs per rank
# (train.accumulate; 16 pairs with 2 DDP ranks) and the lr scaled by sqrt(16) = 4 from 1e-4. An epoch keeps
# its 500 pairs (31 steps of 16 pairs with 2 ranks); the warm-up is the chain's 400 pairs (25 steps).
# Compare against cpu-e16-c1-ft2k from the same --init and --seed at equal pairs. Not run yet.
base: cpu-e16-c1-ft2k.yaml
name: cpu-e16-c1-acc8
train:
  accumulate: 8
  lr: 0.0004
  warmup_steps: 25
