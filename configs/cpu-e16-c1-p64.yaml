# Session 11 (issue 12): cpu-e16-c1-ft2k with a point backbone of twice the width (KPConv 64 / 128 / 256
# instead of 32 / 64 / 128; the peers' is 128-1,024). Measured at equal steps against cpu-e16-c1-ft2k with
# the same modules reset: both arms start from the c1long weights with `--init-skip point_backbone.,pcd_in.`.
base: cpu-e16-c1-ft2k.yaml
name: cpu-e16-c1-p64
point:
  widths: [64, 128, 256]
