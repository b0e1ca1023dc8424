# Session 17 (issue 26, the data lever): stage 1 scores IR 19.0 % on its own training pairs against 8.8 % on the
# val pairs of the same rooms (docs/stage1.md), so it memorises synth-c1's 1,964 training pairs (416 fragments,
# seen ~26 times by the chain). This arm: cpu-e16-c1-acc16 with the train split of synth-c1b, 64 new rooms of the
# same generator and settings (seed 1), as half of each epoch's pairs; validation stays on synth-c1. Build it:
#   grip data synth --out data/synth-c1b-raw --scenes 64 --sequences 3 --frames 200 --size 320x240 --seed 1 --workers 2
#   grip data prepare --format 7scenes --root data/synth-c1b-raw --out data/synth-c1b --workers 2
# The neighbour limits are the chain's (calibrated on synth-c1's training clouds), pinned so the mixed clouds do
# not recalibrate them (they would read 46 / 43 / 40).
base: cpu-e16-c1-acc16.yaml
name: cpu-e16-c1-acc16-c1b
train:
  mix_bench: data/synth-c1b
  mix_share: 0.5
point:
  neighbor_limits: [45, 43, 41]
