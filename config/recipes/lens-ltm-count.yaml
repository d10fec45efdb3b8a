# Light transport matrix, ScatterCount (thesis 4.5, 6.4, Eq. 6.42): a display behind the
# part split into 15×15 sources, acquired with 255 Hadamard S-matrix images; a camera pixel
# whose line of sight is scattered sees many sources above the noise threshold.
id: lens-ltm-count
method: ltm-count
description: biconvex lens, transport matrix on 15×15 display blocks, ScatterCount
acquisition:
  exposure_us: 8000
  pixel_mm: 0.3
  blocks: [15, 15]
  mode: hadamard
  false_per_pixel: 0.01    # expected noise entries above the threshold per camera pixel
threshold: {strategy: mad, k: 8}
masks:
  edge_margin_mm: 0.6
tolerance: "1/2×0.25"
min_area_px: 1
