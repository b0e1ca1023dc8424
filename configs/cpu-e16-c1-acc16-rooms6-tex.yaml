# Session 23 (issue 26's texture A/B, its texture arm): cpu-e16-c1-acc16-rooms6 with the new rooms rendered from
# the same generator seed with 40 more procedural variants of every texture kind (48 instead of 8; the test
# textures and the photographs unchanged): on rooms no run trained on, c15 scores IR 21.8 / RR 51.7 % where they
# wear training textures (synth-c1w) and 18.1 / 33.3 % where they wear the test textures (synth-c1v).
#   grip data synth --out data/synth-c1h-raw --scenes 32 --sequences 3 --frames 200 --size 320x240 --seed 6 \
#       --test-every 0 --extra-textures 40 --workers 2
#   grip data prepare --format 7scenes --root data/synth-c1h-raw --out data/synth-c1h --workers 2
# Same command as the control with this config.
base: cpu-e16-c1-acc16-rooms6.yaml
name: cpu-e16-c1-acc16-rooms6-tex
train:
  mix_bench: [data/synth-c1h]
