# Session 16 (issue 28): the chain's recipe (cpu-e16-c1-ft2k) with real pairs in the mix: the train split of
# tum-fr1-rpy cut in time (its first 70 % of frames; the next 15 % are its val, the last 15 % its test) as 10 %
# of each epoch's pairs. Build the real bench first:
#   grip data prepare --format tum --root ../shared/data/real/tum-fr1-rpy --out data/tum-rpy \
#       --frames-per-fragment 10 --split-by time --time-split 0.7,0.15
# (386 train / 20 val / 28 test pairs). SUN3D and TUM fr3 cabinet stay the zero-shot test. Measure against
# cpu-e16-c1-ft2k from the same --init and --seed at equal pairs. Not run yet.
base: cpu-e16-c1-ft2k.yaml
name: cpu-e16-c1-mix10
train:
  mix_bench: data/tum-rpy
  mix_share: 0.1
