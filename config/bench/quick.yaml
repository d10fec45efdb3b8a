# Quick suite for `make bench` / `station bench accuracy`: the biconvex lens family of
# thesis 6.1.3.1 and 7.2.1 at 64×64 samples, a few minutes on two cores.
name: quick
description: biconvex lens LB1471 family at 64×64 samples; lot of 8 defect-free parts
seed: 0
noise: {bit_depth: 12, full_well_e: 20000, read_noise_counts: 1.5, laser_drift: 0.01, psd_noise_scale: 1.0}
scanner: {spatial: [64, 64]}
threshold: {strategy: taught-max, margin: 1.25}
edge_margin_mm: 0.6
families:
  - name: lens
    good: lens-biconvex-ok
    teach_parts: 4
    lot_parts: 8
    parts:
      - {scene: lens-biconvex-bubble}
      - {scene: lens-biconvex-absorber}
      - {scene: lens-biconvex-shape}
      # A grey (Beer) absorber: light is attenuated, its direction unchanged — the "pure
      # absorber" that normalised distances and the mean deflection cannot see.
      - base: lens-biconvex-ok
        name: lens-grey-absorber
        changes:
          variation: {}
          defects:
            - {kind: absorber, name: grey-absorber, center_mm: [-4.0, 3.0, 0.0], radius_mm: 0.5, absorption_per_mm: 1.0}
      # A finely rough scratch: each beam covers ~150 grains, so its deflection distribution
      # broadens symmetrically while its mean stays (512 rays per beam so the render, like
      # a real beam, averages the grains instead of sampling a few of them).
      - base: lens-biconvex-ok
        name: lens-scratch
        scanner: {rays_per_beam: 512}
        changes:
          variation: {}
          defects:
            - {kind: scratch, name: scratch, start_mm: [-4.0, 0.0], end_mm: [4.0, 0.0], width_mm: 0.8, roughness_deg: 15.0, grain_mm: 0.002, surface: front}
      - {scene: lens-biconvex-ior10}
variants:
  - {label: "CMD 9×9", method: cmd}
  - {label: "CMD 5×5", method: cmd, acquisition: {angular: [5, 5]}}
  - {label: "CMD 3×3", method: cmd, acquisition: {angular: [3, 3]}}
  - {label: "CMD 9×9 32×32", method: cmd, acquisition: {spatial: [32, 32]}}
  - {label: "CMD 9×9 float64", method: cmd, precision: float64}
  - {label: "EMD 9×9", method: emd}
  - {label: "EMD 3×3", method: emd, acquisition: {angular: [3, 3]}}
  - {label: "Euclidean 9×9", method: euclidean}
  - {label: "PSD", method: psd}
  - {label: "bright field", method: brightfield}
  - {label: "collimated bright field", method: collimated}
  - {label: "schlieren CMD", method: schlieren-cmd}
  - {label: "inverse LF", method: inverse-lf}
  - {label: "ScatterCount", method: ltm-count}
  - {label: "ScatterWidth", method: ltm-width}
stability_variants: ["CMD 9×9", "EMD 9×9", "Euclidean 9×9", "PSD", "bright field", "inverse LF"]
sweeps:
  - {parameter: shift_x_mm, family: lens, part: {scene: lens-biconvex-bubble}, values: [0.0, 0.5, 1.0, 2.0, 4.0]}
  - {parameter: shift_z_mm, family: lens, part: {scene: lens-biconvex-bubble}, values: [0.0, 1.0, 2.0, 4.0]}
  - {parameter: tilt_deg, family: lens, part: {scene: lens-biconvex-bubble}, values: [0.0, 1.0, 2.0, 5.0]}
  - {parameter: ior_rel, family: lens, part: {scene: lens-biconvex-bubble}, values: [0.0, 0.01, 0.03, 0.1]}
  - {parameter: variation_scale, family: lens, part: {scene: lens-biconvex-bubble}, values: [1.0, 3.0, 10.0, 30.0]}
  - {parameter: noise_scale, family: lens, part: {scene: lens-biconvex-bubble}, values: [1.0, 2.0, 4.0, 8.0]}
  - {parameter: laser_drift, family: lens, part: {scene: lens-biconvex-bubble}, values: [0.01, 0.05, 0.1, 0.2]}
  - {parameter: defect_radius_mm, family: lens, part: {scene: lens-biconvex-bubble}, values: [0.4, 0.2, 0.1, 0.05]}
