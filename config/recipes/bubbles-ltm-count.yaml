# The light-transport experiment of thesis 6.4.2 (config/scenes/bubbles-subpixel.yaml):
# sub-pixel air bubbles of 0.5, 1.0 and 1.5 camera-pixel areas in a biconvex lens, found by
# ScatterCount (Eq. 6.42). The 500×500 display is driven as 31×31 sources (1023 Hadamard
# S-matrix images instead of 250 000 single-pixel images, 4.5). No teaching: the feature
# does not depend on the part's geometry (6.4.3); a clean line of sight through the
# telecentric stop (±1°, 30 mm to the display) lands on at most 2×2 blocks of 1.9 mm.
id: bubbles-ltm-count
method: ltm-count
description: 6.4.2 bubbles, transport matrix on 31×31 display blocks, ScatterCount
acquisition:
  exposure_us: 8000
  pixel_mm: 0.3
  blocks: [31, 31]
  mode: hadamard
  display_pixel_mm: 0.12   # the 500×500 display (60 mm), centred on the axis
threshold: {strategy: fixed, value: 4.5}   # a clean line of sight lands on at most 2×2 blocks
masks:
  edge_margin_mm: 1.0
tolerance: "1/2×0.25"
min_area_px: 1
