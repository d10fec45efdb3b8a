# Signal sample (thesis 6.3.2.2): the ripple lens with small air bubbles on a 5 x 5
# Cartesian grid of 4 mm pitch (laser-engraved in the thesis), at mid depth. The
# fusion-snr recipe names the grid as its support positions.
name: fusion-signal-sample
description: ripple lens with a 5 x 5 grid of engraved bubbles (SNR signal sample)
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
  - {kind: bubble, center_mm: [-8, -8, 0.0], radius_mm: 0.15}
  - {kind: bubble, center_mm: [-4, -8, 0.0], radius_mm: 0.15}
  - {kind: bubble, center_mm: [0, -8, 0.0], radius_mm: 0.15}
  - {kind: bubble, center_mm: [4, -8, 0.0], radius_mm: 0.15}
  - {kind: bubble, center_mm: [8, -8, 0.0], radius_mm: 0.15}
  - {kind: bubble, center_mm: [-8, -4, 0.0], radius_mm: 0.15}
  - {kind: bubble, center_mm: [-4, -4, 0.0], radius_mm: 0.15}
  - {kind: bubble, center_mm: [0, -4, 0.0], radius_mm: 0.15}
  - {kind: bubble, center_mm: [4, -4, 0.0], radius_mm: 0.15}
  - {kind: bubble, center_mm: [8, -4, 0.0], radius_mm: 0.15}
  - {kind: bubble, center_mm: [-8, 0, 0.0], radius_mm: 0.15}
  - {kind: bubble, center_mm: [-4, 0, 0.0], radius_mm: 0.15}
  - {kind: bubble, center_mm: [0, 0, 0.0], radius_mm: 0.15}
  - {kind: bubble, center_mm: [4, 0, 0.0], radius_mm: 0.15}
  - {kind: bubble, center_mm: [8, 0, 0.0], radius_mm: 0.15}
  - {kind: bubble, center_mm: [-8, 4, 0.0], radius_mm: 0.15}
  - {kind: bubble, center_mm: [-4, 4, 0.0], radius_mm: 0.15}
  - {kind: bubble, center_mm: [0, 4, 0.0], radius_mm: 0.15}
  - {kind: bubble, center_mm: [4, 4, 0.0], radius_mm: 0.15}
  - {kind: bubble, center_mm: [8, 4, 0.0], radius_mm: 0.15}
  - {kind: bubble, center_mm: [-8, 8, 0.0], radius_mm: 0.15}
  - {kind: bubble, center_mm: [-4, 8, 0.0], radius_mm: 0.15}
  - {kind: bubble, center_mm: [0, 8, 0.0], radius_mm: 0.15}
  - {kind: bubble, center_mm: [4, 8, 0.0], radius_mm: 0.15}
  - {kind: bubble, center_mm: [8, 8, 0.0], radius_mm: 0.15}
