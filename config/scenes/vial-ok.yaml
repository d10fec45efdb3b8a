# Reference vial body (thin-walled glass tube, axis vertical) for the inverse light field
# experiments of thesis 7.2.2.3.
name: vial-ok
description: reference vial (outer radius 8 mm, wall 1.0 mm)
seed: 11
object: {kind: vial, outer_radius_mm: 8.0, wall_thickness_mm: 1.0, height_mm: 30.0, axis: y, ior: 1.49}
variation: {radius_rel_sigma: 0.001, thickness_sigma_mm: 0.01, shift_sigma_mm: 0.02}
scanner: {field_mm: [24, 24], spatial: [64, 64], angular: [9, 9], max_angle_deg: 30, beam_diameter_mm: 0.3, rays_per_beam: 16}
camera: {shape: [80, 80], pixel_mm: 0.3, acceptance_deg: 1.0, samples_per_pixel: 16}
emitters:
  lfg: {distance_mm: 20.0, lens_grid: [60, 60], pitch_mm: 0.65, lens_diameter_mm: 0.645, f_ml_mm: 3.0, display: [600, 600], display_pixel_mm: 0.0645}
