# Light transport matrix, ScatterCount (thesis 4.5, 6.4, Eq. 6.42): a display behind the
# part split into 15×15 sources, acquired with 255 Hadamard S-matrix images; a camera pixel
# whose line of sight is scattered sees many sources above the noise threshold. The lens's
# steep rim spreads clean lines of sight too, so teaching learns the per-pixel count.
id: lens-ltm-count
method: ltm-count
description: biconvex lens, transport matrix on 15×15 display blocks, ScatterCount
acquisition:
  exposure_us: 8000
  pixel_mm: 0.3
  blocks: [15, 15]
  mode: hadamard
  display_pixel_mm: 0.3    # the scenes' default display (100×100 pixels, 30 mm)
  false_per_pixel: 0.0001  # expected noise entries above the threshold per camera pixel
threshold: {strategy: sigma, k: 6, per_pixel: true, floor: 2}   # at least two more sources than the good parts
masks:
  edge_margin_mm: 0.6
tolerance: "1/2×0.25"
min_area_px: 1
teach:
  parts: [lens-biconvex-ok#1, lens-biconvex-ok#2, lens-biconvex-ok#3, lens-biconvex-ok#4]
