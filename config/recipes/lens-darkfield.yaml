# Ripple-zone plastic lens under the conventional dark field: all 20 sources on at once,
# one frame (the thesis's "all channel dark field" baseline of 6.3.4). Reflections and
# ripple zones are as bright as defects; the good parts' per-pixel k·σ is the threshold.
id: lens-darkfield
method: darkfield
description: ripple lens, all 20 dark-field sources at once, one frame
acquisition:
  exposure_us: 40000        # dark field is dim: a 4 % surface reflection gives 1600 e-
  pixel_mm: 0.45
threshold: {strategy: sigma, k: 6.0, per_pixel: true, dilate_px: 1}
masks:
  part: {rect_mm: [-11.5, -11.5, 11.5, 11.5]}
  edge_margin_mm: 0.5
tolerance: "1/1×0.1"
min_area_px: 1
teach:
  parts: [fusion-lens-ok#1, fusion-lens-ok#2, fusion-lens-ok#3]
