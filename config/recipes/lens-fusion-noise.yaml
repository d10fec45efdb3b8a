# Ripple-zone plastic lens, noise-based selective channel fusion (thesis 6.3.3.1): the
# 20 dark-field sources are switched one at a time (light controller), one frame each;
# three good parts teach the mean noise component (Eq. 6.32, outliers rejected) and
# each channel's reflection zones (mu_hat >= t, Eq. 6.33), the fused image averages the
# channels free of reflections (6.34). Judged against the good parts' per-pixel k·σ.
id: lens-fusion-noise
method: fusion-noise
description: ripple lens, 20 dark-field channels, noise-based selective fusion
acquisition:
  exposure_us: 40000         # dark field is dim: a 4 % surface reflection gives 1600 e-
  pixel_mm: 0.45             # the scenes' telecentric pixel pitch
  reflection_threshold: 0.01 # t: a channel is blind where mu_hat >= 1 % of full scale
  guard_px: 1                # reflection zones grown by one pixel
  outlier_k: 4.0
threshold: {strategy: sigma, k: 6.0, per_pixel: true, dilate_px: 1}
masks:
  part: {rect_mm: [-11.5, -11.5, 11.5, 11.5]}   # dark field shows no outline: the fixture places it
  edge_margin_mm: 0.5
tolerance: "1/1×0.1"
min_area_px: 1
teach:
  parts: [fusion-lens-ok#1, fusion-lens-ok#2, fusion-lens-ok#3]
