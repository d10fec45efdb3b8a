# Sub-pixel air bubbles for the light transport experiments of thesis 6.4.2: cross-section
# areas of r = 0.5, 1.0, 1.5 camera-pixel areas (pixel 0.3 mm), three of each from the centre
# towards the left border (one row per size). Camera 100x100 pixels, display 500x500 pixels.
name: bubbles-subpixel
description: biconvex lens with bubbles of 0.5, 1.0 and 1.5 pixel cross-section areas
seed: 14
object: {kind: lens, diameter_mm: 25.4, center_thickness_mm: 5.24, front_radius_mm: 50.6, back_radius_mm: -50.6, ior: 1.51509}
defects:
  - {kind: bubble, name: r0.5-0, center_mm: [0.0, -6.0, 0.0], radius_mm: 0.1197}
  - {kind: bubble, name: r0.5-1, center_mm: [-4.0, -6.0, 0.0], radius_mm: 0.1197}
  - {kind: bubble, name: r0.5-2, center_mm: [-8.0, -6.0, 0.0], radius_mm: 0.1197}
  - {kind: bubble, name: r1-0, center_mm: [0.0, 0.0, 0.0], radius_mm: 0.1693}
  - {kind: bubble, name: r1-1, center_mm: [-4.0, 0.0, 0.0], radius_mm: 0.1693}
  - {kind: bubble, name: r1-2, center_mm: [-8.0, 0.0, 0.0], radius_mm: 0.1693}
  - {kind: bubble, name: r1.5-0, center_mm: [0.0, 6.0, 0.0], radius_mm: 0.2073}
  - {kind: bubble, name: r1.5-1, center_mm: [-4.0, 6.0, 0.0], radius_mm: 0.2073}
  - {kind: bubble, name: r1.5-2, center_mm: [-8.0, 6.0, 0.0], radius_mm: 0.2073}
scanner: {field_mm: [30, 30], spatial: [100, 100], angular: [9, 9], max_angle_deg: 20, beam_diameter_mm: 0.3, rays_per_beam: 16}
camera: {shape: [100, 100], pixel_mm: 0.3, acceptance_deg: 0.2, samples_per_pixel: 64}
emitters:
  display: {distance_mm: 30.0, pixels: [500, 500], pixel_mm: 0.12, cone_deg: 60.0}
