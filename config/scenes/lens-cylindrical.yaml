# Cylindrical lens (curved along x) with an air bubble and a surface defect, as in the
# deflection maps of Fig. 4.2.
name: lens-cylindrical
description: plano-convex cylindrical lens with a bubble and a surface defect
seed: 7
object: {kind: lens, cylindrical: true, aperture: square, diameter_mm: 20.0, center_thickness_mm: 5.0, front_radius_mm: 30.0, back_radius_mm: null, ior: 1.51509}
defects:
  - {kind: bubble, name: bubble, center_mm: [-3.0, 2.0, 0.5], radius_mm: 0.4}
  - {kind: surface_cut, name: surface-defect, center_mm: [4.0, -4.0, -3.0], radius_mm: 1.2}
scanner: {field_mm: [22, 22], spatial: [64, 64], angular: [9, 9], max_angle_deg: 25, beam_diameter_mm: 0.3, rays_per_beam: 16}
camera: {shape: [88, 88], pixel_mm: 0.25, acceptance_deg: 1.0, samples_per_pixel: 16}
