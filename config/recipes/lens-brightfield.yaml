# Conventional bright field (diffuse area light, telecentric camera): the comparison
# baseline of thesis 6.4.2 and 7.2.1. Absorbers appear dark; scattering bubbles barely.
id: lens-brightfield
method: brightfield
description: biconvex lens, area light, telecentric camera
acquisition:
  exposure_us: 8000
  pixel_mm: 0.3
  background_window: 15    # median window (px) that defines the expected level
threshold: {strategy: fixed, value: 0.3}   # lost 30 % of the local level
masks:
  edge_margin_mm: 0.6
tolerance: "1/2×0.25"
min_area_px: 1
