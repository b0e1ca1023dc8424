# benchmarks/allocator.sh (session 23): the chain's recipe (cpu-e16-c1-acc8-rooms5) one pair per step, every step
# logged and no validation inside a short run, so --max-steps N measures N training steps with data loading.
base: cpu-e16-c1-acc8-rooms5.yaml
name: cpu-e16-c1-throughput
train:
  accumulate: 1
  log_every: 1
  val_pairs: 2
