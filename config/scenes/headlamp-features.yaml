# Headlamp cover: curved freeform with design features (ripple zones, prism rows),
# absorbing particles and scattering impurities (thesis 6.1.3.2).
name: headlamp-features
description: curved headlamp cover with ripple zones, prism rows, absorbers and bubbles
seed: 9
object:
  kind: freeform
  width_mm: 40.0
  height_mm: 30.0
  thickness_mm: 2.5
  base_radius_mm: 120.0
  ior: 1.49
  features:
    - {kind: ripple, region_mm: [-20, -15, 0, 0], amplitude_mm: 0.03, period_mm: 2.5, angle_deg: 0.0}
    - {kind: ripple, region_mm: [0, -15, 20, 0], amplitude_mm: 0.02, period_mm: 1.5, angle_deg: 90.0}
    - {kind: prisms, region_mm: [-20, 5, 20, 15], pitch_mm: 2.0, angle_deg: 8.0, orientation_deg: 0.0}
defects:
  - {kind: absorber, name: particle, center_mm: [-8.0, 2.0, 0.0], radius_mm: 0.3}
  - {kind: bubble, name: impurity-1, center_mm: [6.0, 2.5, 0.2], radius_mm: 0.25}
  # In the clear band between the ripple zones and the prism rows: a defect inside a zone
  # the recipes exclude can never be found (it lay in the right ripple zone before).
  - {kind: bubble, name: impurity-2, center_mm: [12.0, 2.5, -0.3], radius_mm: 0.2}
variation: {thickness_sigma_mm: 0.01, phase_sigma_deg: 20.0}
scanner: {field_mm: [42, 32], spatial: [64, 84], angular: [9, 9], max_angle_deg: 15, beam_diameter_mm: 0.3, rays_per_beam: 16}
camera: {shape: [64, 84], pixel_mm: 0.5, acceptance_deg: 1.0, samples_per_pixel: 16}
