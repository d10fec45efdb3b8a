# Test object 2 (thesis 6.3.4.2): scattering defects inside the ripple-structured
# zones (where the all-channel dark field is dominated by reflections), a small
# bubble, and an opaque contaminant.
name: fusion-test-2
description: ripple lens, bubbles and a scratch inside the ripple zones, a small bubble, an absorber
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
  - {kind: bubble, name: bubble-in-ripples-1, center_mm: [-6.0, 7.0, 0.0], radius_mm: 0.25}
  - {kind: bubble, name: small-bubble-2, center_mm: [-2.0, -3.0, 0.3], radius_mm: 0.1}
  - {kind: scratch, name: scratch-in-ripples-3, start_mm: [5, -9], end_mm: [9, -6], width_mm: 0.2, roughness_deg: 10, surface: back}
  - {kind: absorber, name: contaminant, center_mm: [3.0, 3.0, 0.0], radius_mm: 0.3}
