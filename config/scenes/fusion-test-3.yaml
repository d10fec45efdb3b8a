# Test object 3 (thesis 6.3.4.3): a cluster of small enclosed air bubbles in one corner
# (visible in only a few channels) and absorbing contaminants that only the bright
# field shows.
name: fusion-test-3
description: ripple lens, a cluster of small bubbles, absorbing contaminants
seed: 21
object:
  kind: freeform
  width_mm: 24.0
  height_mm: 24.0
  thickness_mm: 3.0
  base_radius_mm: 60.0
  ior: 1.49
  features:
    - {kind: ripple, region_mm: [-12, 2, 0, 12], amplitude_mm: 0.08, period_mm: 2.0, angle_deg: 0.0}
    - {kind: ripple, region_mm: [2, -12, 12, 0], amplitude_mm: 0.06, period_mm: 1.6, angle_deg: 90.0}
# the ripple-structured front faces the camera (and the camera-side sources)
pose: {tilt_deg: [180, 0]}
variation: {thickness_sigma_mm: 0.01, radius_rel_sigma: 0.002, phase_sigma_deg: 6.0}
camera: {shape: [56, 56], pixel_mm: 0.45, acceptance_deg: 1.0, samples_per_pixel: 24}
defects:
  - {kind: bubble, name: small-bubble-1, center_mm: [6.5, 6.5, -0.4], radius_mm: 0.08}
  - {kind: bubble, name: small-bubble-2, center_mm: [8.0, 7.5, 0.2], radius_mm: 0.07}
  - {kind: bubble, name: small-bubble-3, center_mm: [7.0, 8.8, 0.5], radius_mm: 0.08}
  - {kind: absorber, name: contaminant-1, center_mm: [-4.0, -7.0, 0.0], radius_mm: 0.25}
  - {kind: absorber, name: contaminant-2, center_mm: [1.0, 1.0, 0.0], radius_mm: 0.2}
