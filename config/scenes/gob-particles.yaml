# Glass gob (cylindrical preform) with surface undulations, enclosed absorbing particles
# and bubbles, seen from the side (thesis 6.1.3.2, schlieren deflectometer).
name: gob-particles
description: glass gob with undulating surface, absorbing particles and bubbles
seed: 8
object: {kind: cylinder, radius_mm: 10.0, length_mm: 30.0, axis: y, ior: 1.52, undulation: {amplitude_mm: 0.05, period_mm: 6.0, phase_deg: 0.0}}
defects:
  - {kind: absorber, name: particle-1, center_mm: [1.5, 4.0, 2.0], radius_mm: 0.3}
  - {kind: absorber, name: particle-2, center_mm: [-3.0, -6.0, -1.0], radius_mm: 0.25}
  - {kind: bubble, name: bubble-1, center_mm: [-1.0, 8.0, 0.0], radius_mm: 0.4}
  - {kind: bubble, name: bubble-2, center_mm: [3.5, -2.0, 3.0], radius_mm: 0.3}
variation: {radius_rel_sigma: 0.003, phase_sigma_deg: 30.0, shift_sigma_mm: 0.05}
scanner: {field_mm: [24, 32], spatial: [96, 72], angular: [9, 9], max_angle_deg: 30, beam_diameter_mm: 0.3, rays_per_beam: 16}
camera: {shape: [96, 72], pixel_mm: 0.33, acceptance_deg: 1.0, samples_per_pixel: 16}
emitters:
  schlieren: {distance_mm: 40.0, focal_mm: 100.0, aperture_mm: 80.0, pixels: [41, 41], pixel_mm: 2.0}
