# Collimated bright field with the telecentric camera (thesis 7.2.1): only the lens centre,
# where rays stay within the stop's acceptance, can be judged.
id: lens-collimated
method: collimated
description: biconvex lens, collimated light, telecentric camera
acquisition:
  exposure_us: 8000
  pixel_mm: 0.3
  background_window: 7
threshold: {strategy: fixed, value: 0.5}
masks:
  edge_margin_mm: 0.0
tolerance: "1/2×0.25"
min_area_px: 1
