# Ripple-zone plastic lens, SNR-based weighted channel fusion (thesis 6.3.3.2): as
# lens-fusion-noise, plus a signal sample (bubbles on a 5 x 5 grid of 4 mm pitch) whose
# series gives each channel's SNR at the grid's supports (Eq. 6.35-6.37), interpolated
# between them (6.38); the reflection-free channels are weighted by it (6.39).
id: lens-fusion-snr
method: fusion-snr
description: ripple lens, 20 dark-field channels, SNR-weighted fusion with a signal sample
acquisition:
  exposure_us: 40000         # dark field is dim: a 4 % surface reflection gives 1600 e-
  pixel_mm: 0.45             # the scenes' telecentric pixel pitch
  reflection_threshold: 0.01 # t: a channel is blind where mu_hat >= 1 % of full scale
  guard_px: 1                # reflection zones grown by one pixel
  outlier_k: 4.0
  signal_grid: {center_mm: [0, 0], pitch_mm: [4, 4], shape: [5, 5]}
  signal_radius_px: 1.5      # U_s: the engraved bubble's image
  noise_radius_px: 3.0       # U_n
threshold: {strategy: sigma, k: 6.0, per_pixel: true, dilate_px: 1}
masks:
  part: {rect_mm: [-11.5, -11.5, 11.5, 11.5]}   # dark field shows no outline: the fixture places it
  edge_margin_mm: 0.5
tolerance: "1/1×0.1"
min_area_px: 1
teach:
  parts: [fusion-lens-ok#1, fusion-lens-ok#2, fusion-lens-ok#3]
  signal_sample: fusion-signal-sample
