# Two enclosed air bubbles (index 1), at the centre and towards the bottom border at the
# same depth (thesis 6.1.3.1 "scattering inclusion", 7.2.1.1 "scattering contaminants").
name: lens-biconvex-bubble
description: biconvex lens with two air bubbles (centre, bottom border)
seed: 2
object: {kind: lens, diameter_mm: 25.4, center_thickness_mm: 5.24, front_radius_mm: 50.6, back_radius_mm: -50.6, ior: 1.51509}
defects:
  - {kind: bubble, name: bubble-center, center_mm: [0.0, 0.0, 0.0], radius_mm: 0.4}
  - {kind: bubble, name: bubble-border, center_mm: [0.0, -8.0, 0.0], radius_mm: 0.4}
scanner: {field_mm: [28, 28], spatial: [96, 96], angular: [9, 9], max_angle_deg: 20, beam_diameter_mm: 0.3, rays_per_beam: 16}
camera: {shape: [96, 96], pixel_mm: 0.3, acceptance_deg: 1.0, samples_per_pixel: 16}
