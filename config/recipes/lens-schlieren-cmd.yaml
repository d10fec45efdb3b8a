# Schlieren deflectometer (thesis 4.3.2): a display in the focal plane of a 100 mm
# collimator tilts the illumination over 9×9 angle bins within ±8° (every display pixel of a
# bin lit, Hadamard-multiplexed: 127 images), the telecentric camera keeps the light that
# leaves parallel to the axis;
# the deflection map goes through the CMD gradient like the scanner's. Teaching learns the
# per-pixel spread of the score on good lenses (the lens's own bin crossings).
id: lens-schlieren-cmd
method: schlieren-cmd
description: biconvex lens, schlieren deflectometer 9×9 angles over ±8°, CMD gradient
acquisition:
  exposure_us: 6000        # multiplexed images stay below saturation (~65 % of full scale)
  pixel_mm: 0.3
  angular: [9, 9]
  max_angle_deg: 8.0
  collimator_focal_mm: 100.0
  display_pixel_mm: 1.0
  multiplex: true
threshold: {strategy: sigma, k: 6, per_pixel: true, floor: 0.05}
masks:
  edge_margin_mm: 1.5
tolerance: "1/2×0.25"
min_area_px: 2
teach:
  parts: [lens-biconvex-ok#1, lens-biconvex-ok#2, lens-biconvex-ok#3, lens-biconvex-ok#4,
          lens-biconvex-ok#5, lens-biconvex-ok#6, lens-biconvex-ok#7, lens-biconvex-ok#8]
