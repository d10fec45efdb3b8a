# Biconvex lens LB1471 under inverse light-field illumination (thesis ch. 7): teach the
# light field on a defect-free reference lens with the Gray-coded series (42 images on the
# 600×600 generator), then inspect every lens with one image. The score is the share of its
# expected light a pixel lost; the method judges it against `dark_fraction` itself.
id: lens-inverse-lf
method: inverse-lf
description: biconvex lens, inverse light field, one image per part
acquisition:
  exposure_us: 8000        # simulated camera: ~8000 e- for a fully lit pixel (full well 10000)
  pixel_mm: 0.3            # object-side pixel pitch of the telecentric lens
  read_noise_dn: 4.1       # camera noise model (EMVA 1288) for the coded-series bits
  gain_dn_per_e: 0.41
  code: gray
  dark_fraction: 0.5       # a defect pixel lost at least half of its light
  global_limit: 0.15       # more dark area than this: misaligned or wrong part type
masks:
  edge_margin_mm: 0.3
tolerance: "1/2×0.25"      # ISO 10110-3: at most 2 bubbles/inclusions of grade 0.25 mm
min_area_px: 1
teach:
  reference: lens-biconvex-ok
