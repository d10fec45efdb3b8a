# Plastic lens with ripple-structured zones (thesis 6.3.4), defect-free: its lot
# (fusion-lens-ok#k, seeded manufacturing variation) is what the fusion methods learn
# the noise component from. 20 small dark-field sources around it (emitters.darkfield
# default: 8 + 6 on the camera side, 6 behind), telecentric camera.
name: fusion-lens-ok
description: ripple-zone plastic lens, defect-free (the fusion methods' good-part lot)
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
