# Light transport matrix, ScatterWidth (thesis Eq. 6.43-6.45): the spread (in display
# blocks, Chebyshev) of the sources a camera pixel sees above the noise threshold.
id: lens-ltm-width
method: ltm-width
description: biconvex lens, transport matrix on 15×15 display blocks, ScatterWidth
acquisition:
  exposure_us: 8000
  pixel_mm: 0.3
  blocks: [15, 15]
  mode: hadamard
  display_pixel_mm: 0.3    # the scenes' default display (100×100 pixels, 30 mm)
  width: chebyshev
threshold: {strategy: sigma, k: 6, per_pixel: true, floor: 1.5}   # spread beyond the good parts by more than a block
masks:
  edge_margin_mm: 0.6
tolerance: "1/2×0.25"
min_area_px: 1
teach:
  parts: [lens-biconvex-ok#1, lens-biconvex-ok#2, lens-biconvex-ok#3, lens-biconvex-ok#4]
