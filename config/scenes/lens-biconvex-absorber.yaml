# Two opaque spheres at the positions of the bubbles (thesis 7.2.1.1 "absorbing contaminants").
name: lens-biconvex-absorber
description: biconvex lens with two opaque inclusions (centre, bottom border)
seed: 3
object: {kind: lens, diameter_mm: 25.4, center_thickness_mm: 5.24, front_radius_mm: 50.6, back_radius_mm: -50.6, ior: 1.51509}
defects:
  - {kind: absorber, name: absorber-center, center_mm: [0.0, 0.0, 0.0], radius_mm: 0.4}
  - {kind: absorber, name: absorber-border, center_mm: [0.0, -8.0, 0.0], radius_mm: 0.4}
scanner: {field_mm: [28, 28], spatial: [96, 96], angular: [9, 9], max_angle_deg: 20, beam_diameter_mm: 0.3, rays_per_beam: 16}
camera: {shape: [96, 96], pixel_mm: 0.3, acceptance_deg: 1.0, samples_per_pixel: 16}
