# Refractive index 10 % above specification (thesis 7.2.1.1 "deviations of the index").
name: lens-biconvex-ior10
description: biconvex lens whose index is 10 % too high
seed: 5
object: {kind: lens, diameter_mm: 25.4, center_thickness_mm: 5.24, front_radius_mm: 50.6, back_radius_mm: -50.6, ior: 1.51509}
defects:
  - {kind: ior_shift, name: ior-plus-10pct, relative: 0.10}
scanner: {field_mm: [28, 28], spatial: [96, 96], angular: [9, 9], max_angle_deg: 20, beam_diameter_mm: 0.3, rays_per_beam: 16}
camera: {shape: [96, 96], pixel_mm: 0.3, acceptance_deg: 1.0, samples_per_pixel: 16}
