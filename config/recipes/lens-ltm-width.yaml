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
  width: chebyshev
threshold: {strategy: mad, k: 8}
masks:
  edge_margin_mm: 0.6
tolerance: "1/2×0.25"
min_area_px: 1
