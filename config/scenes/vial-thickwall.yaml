# A second vial type with a slightly thicker wall: the wrong part (thesis 7.2.2.3).
name: vial-thickwall
description: vial with a 1.3 mm wall instead of 1.0 mm
seed: 13
object: {kind: vial, outer_radius_mm: 8.0, wall_thickness_mm: 1.3, height_mm: 30.0, axis: y, ior: 1.49}
scanner: {field_mm: [24, 24], spatial: [64, 64], angular: [9, 9], max_angle_deg: 30, beam_diameter_mm: 0.3, rays_per_beam: 16}
camera: {shape: [80, 80], pixel_mm: 0.3, acceptance_deg: 1.0, samples_per_pixel: 16}
emitters:
  lfg: {distance_mm: 20.0, lens_grid: [60, 60], pitch_mm: 0.65, lens_diameter_mm: 0.645, f_ml_mm: 3.0, display: [600, 600], display_pixel_mm: 0.0645}
