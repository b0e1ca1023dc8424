# Issue 26: cpu-e16 with the departures from 2D3D-MATR that a review found in the stage-1 network and loss
# mended (docs/stage1.md "Results (session 15)"): the backbones' coarse features layer-normalised before the
# transformer's in-projections, the positional encodings on the tokens (not on every query / key), the fine
# context L2-normalised and weighted 0.5 against the unit backbone features, coarse positives and negatives
# from the smaller of the two overlaps, the point decoder's inverse-distance upsampling over 3 coarser
# points. Everything else (widths, the 3 stages from 5 cm, schedule, data) is cpu-e16's.
base: cpu-e16.yaml
name: cpu-e16-fix
transformer:
  input_norm: true
  pos_mode: tokens
  fine_context_norm: true
  fine_context_weight: 0.5
point:
  upsampling: idw
loss:
  coarse_overlap: min
