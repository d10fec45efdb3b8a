# Axial misalignment: the part moved 2 mm along the optical axis towards the camera,
# within the depth of field (thesis 7.2.1.1 "misaligned position").
name: lens-biconvex-shift
description: biconvex lens shifted 2 mm along the optical axis
seed: 6
object: {kind: lens, diameter_mm: 25.4, center_thickness_mm: 5.24, front_radius_mm: 50.6, back_radius_mm: -50.6, ior: 1.51509}
pose: {shift_mm: [0.0, 0.0, 2.0], tilt_deg: [0.0, 0.0]}
scanner: {field_mm: [28, 28], spatial: [96, 96], angular: [9, 9], max_angle_deg: 20, beam_diameter_mm: 0.3, rays_per_beam: 16}
camera: {shape: [96, 96], pixel_mm: 0.3, acceptance_deg: 1.0, samples_per_pixel: 16}
