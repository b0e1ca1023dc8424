# benchmarks/throughput.sh: cpu-e16-ft with every step logged and a 2-pair val, so short runs measure steps.
base: cpu-e16-ft.yaml
name: cpu-e16-throughput
train:
  log_every: 1
  val_pairs: 2
