# The light-transport experiment of thesis 6.4.2 (config/scenes/bubbles-subpixel.yaml):
# sub-pixel air bubbles of 0.5, 1.0 and 1.5 camera-pixel areas in a biconvex lens, found by
# ScatterWidth (Eq. 6.43-6.45, as the Chebyshev spread in blocks). The 500×500 display is
# driven as 31×31 sources (1023 Hadamard S-matrix images instead of 250 000 single-pixel
# images, 4.5). No teaching: the feature does not depend on the part's geometry (6.4.3).
id: bubbles-ltm-width
method: ltm-width
description: 6.4.2 bubbles, transport matrix on 31×31 display blocks, ScatterWidth
acquisition:
  exposure_us: 8000
  pixel_mm: 0.3
  blocks: [31, 31]
  mode: hadamard
  display_pixel_mm: 0.12   # the 500×500 display (60 mm), centred on the axis
  width: chebyshev
threshold: {strategy: fixed, value: 1.5}   # clean: within two neighbouring blocks
masks:
  edge_margin_mm: 1.0
tolerance: "1/2×0.25"
min_area_px: 1
