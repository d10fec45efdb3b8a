# Test object 1 (thesis 6.3.4.1): two scratches away from the surface reflections
# (the second one weak) and an absorbing inclusion that the bright field shows.
name: fusion-test-1
description: ripple lens, two scratches (one weak) and an absorbing inclusion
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
  - {kind: scratch, name: scratch-1, start_mm: [-7, -3], end_mm: [-3, -6], width_mm: 0.2, roughness_deg: 10, surface: back}
  - {kind: scratch, name: scratch-2-weak, start_mm: [1, 5], end_mm: [4, 8], width_mm: 0.12, roughness_deg: 3, surface: back}
  - {kind: absorber, name: inclusion-3, center_mm: [5.0, -8.0, 0.0], radius_mm: 0.3}
