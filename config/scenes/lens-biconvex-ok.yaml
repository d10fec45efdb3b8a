# Defect-free biconvex lens (Thorlabs LB1471, N-BK7 at 632.8 nm): the reference part
# of the simulated experiments in thesis 6.1.3.1 and 7.2.1.
name: lens-biconvex-ok
description: defect-free biconvex lens LB1471 (R ±50.6 mm, tc 5.24 mm, EFL 50 mm)
seed: 1
object: {kind: lens, diameter_mm: 25.4, center_thickness_mm: 5.24, front_radius_mm: 50.6, back_radius_mm: -50.6, ior: 1.51509}
variation: {radius_rel_sigma: 0.002, thickness_sigma_mm: 0.01, ior_sigma: 0.0002, shift_sigma_mm: 0.02}
scanner: {field_mm: [28, 28], spatial: [96, 96], angular: [9, 9], max_angle_deg: 20, beam_diameter_mm: 0.3, rays_per_beam: 16}
camera: {shape: [96, 96], pixel_mm: 0.3, acceptance_deg: 1.0, samples_per_pixel: 16}
