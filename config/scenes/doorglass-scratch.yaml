# Washing-machine door glass (thick curved pane) with a scratch, scattering impurities and
# a shape defect; scanned with a 3x3 detector as in Fig. 4.15.
name: doorglass-scratch
description: curved door glass with a scratch, bubbles and a shape defect
seed: 10
object: {kind: plate, width_mm: 60.0, height_mm: 60.0, thickness_mm: 4.0, radius_mm: 150.0, ior: 1.52}
defects:
  - {kind: scratch, name: scratch, start_mm: [-20.0, 10.0], end_mm: [15.0, 18.0], width_mm: 0.4, roughness_deg: 4.0, grain_mm: 0.05, surface: front}
  - {kind: bubble, name: impurity-1, center_mm: [8.0, -6.0, 0.0], radius_mm: 0.35}
  - {kind: bubble, name: impurity-2, center_mm: [-12.0, -15.0, 0.5], radius_mm: 0.3}
  - {kind: surface_cut, name: shape-defect, center_mm: [15.0, -18.0, -1.2], radius_mm: 2.0}
variation: {radius_rel_sigma: 0.005, thickness_sigma_mm: 0.02}
scanner: {field_mm: [64, 64], spatial: [128, 128], angular: [3, 3], max_angle_deg: 3, beam_diameter_mm: 0.5, rays_per_beam: 16}
camera: {shape: [128, 128], pixel_mm: 0.5, acceptance_deg: 1.0, samples_per_pixel: 16}
