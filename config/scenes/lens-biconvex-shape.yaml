# Incomplete shape: a sphere cut out of the front surface by CSG difference
# (thesis 6.1.3.1 "shape defect", Fig. 7.6 test object 1).
name: lens-biconvex-shape
description: biconvex lens with a spherical cap removed from the front surface
seed: 4
object: {kind: lens, diameter_mm: 25.4, center_thickness_mm: 5.24, front_radius_mm: 50.6, back_radius_mm: -50.6, ior: 1.51509}
defects:
  - {kind: surface_cut, name: cut-front, center_mm: [4.0, 3.0, -3.2], radius_mm: 1.5}
scanner: {field_mm: [28, 28], spatial: [96, 96], angular: [9, 9], max_angle_deg: 20, beam_diameter_mm: 0.3, rays_per_beam: 16}
camera: {shape: [96, 96], pixel_mm: 0.3, acceptance_deg: 1.0, samples_per_pixel: 16}
