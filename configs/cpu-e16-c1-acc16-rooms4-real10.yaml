# Session 21 (issue 28's real-frame A/B, its real arm): cpu-e16-c1-acc16-rooms4 with 10 % of each epoch's pairs
# from the train split of tum-fr1-rpy (its first 70 % of frames in time; the next 15 % are its val, the last 15 %
# its test; docs/data.md), taken from the new rooms' share (train.mix_share 0.9 -> 0.8, train.real_share 0.1):
#   grip data prepare --format tum --root ../shared/data/real/tum-fr1-rpy --out data/tum-rpy \
#       --frames-per-fragment 10 --split-by time --time-split 0.7,0.15
# SUN3D and TUM fr3 cabinet stay the zero-shot test. The control is cpu-e16-c1-acc16-rooms4 from the same --init
# and --seed, one core each (c13: git show 60c08ce:weights/stage1-cpu-e16-c1-c13.safetensors):
#   OMP_NUM_THREADS=1 grip train --config configs/cpu-e16-c1-acc16-rooms4-real10.yaml --epochs 8 --bench data/synth-c1 \
#       --stage 1 --out RUN --init c13.safetensors --seed 10 --threads 1 --max-hours 1.5
base: cpu-e16-c1-acc16-rooms4.yaml
name: cpu-e16-c1-acc16-rooms4-real10
train:
  mix_share: 0.8
  real_bench: data/tum-rpy
  real_share: 0.1
