# Drug vial body under inverse light-field illumination (thesis 7.2.2.3): a shifted vial or
# one with a thicker wall (the wrong type) goes dark as a whole and is rejected with the
# global reason instead of a flood of defects.
id: vial-inverse-lf
method: inverse-lf
description: vial body, inverse light field, one image per part
acquisition:
  exposure_us: 8000
  pixel_mm: 0.3
  read_noise_dn: 4.1
  gain_dn_per_e: 0.41
  dark_fraction: 0.5
  global_limit: 0.15
masks:
  edge_margin_mm: 0.3
tolerance: "1/2×0.25"
min_area_px: 1
teach:
  reference: vial-ok
