# Biconvex lens LB1471 (config/scenes/lens-biconvex-*.yaml) on the laser deflection scanner,
# judged by the EMD deflection-map gradient (thesis 6.1).
# Teaching learns the per-pixel spread of the score over eight good parts, so the lens's
# own structure (curvature, bin crossings) is not a defect; the outline is masked by 1.5 mm.
id: lens-emd
method: emd
description: biconvex lens, EMD, 96×96 scan with 9×9 bins over ±20°
acquisition:
  spatial: [96, 96]        # lines × points
  field_mm: [28, 28]
  angular: [9, 9]          # simulator optics; on hardware must equal the scanner's bins
  max_angle_deg: 20
  exposure_us: 10
  beam_diameter_mm: 0.3     # the split beams' exact tangents need it (docs/optics.md)
  timeout_s: 60
threshold: {strategy: sigma, k: 6, per_pixel: true, floor: 0.05, dilate_px: 2}
masks:
  edge_margin_mm: 1.5
  exclude: []              # design features, e.g. [{circle_mm: [0, 0, 1.0]}]
tolerance: "1/2×0.25"      # ISO 10110-3: at most 2 bubbles/inclusions of grade 0.25 mm
# Lens metrology (docs/optics.md): f, decentration and prism fitted per part; the nominal
# is the teach lot's median focal length; a power off by more than ±1 % is NOK for power.
optics: {enabled: true, focal_tol_pct: 1.0}
min_area_px: 2
teach:
  parts: [lens-biconvex-ok#1, lens-biconvex-ok#2, lens-biconvex-ok#3, lens-biconvex-ok#4,
          lens-biconvex-ok#5, lens-biconvex-ok#6, lens-biconvex-ok#7, lens-biconvex-ok#8]
