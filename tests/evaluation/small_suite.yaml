# A small, deterministic suite for tests/evaluation: the lens family at 64×64 samples.
name: test-small
seed: 0
scanner: {spatial: [64, 64]}
camera: {}
threshold: {strategy: taught-max, margin: 1.25}
edge_margin_mm: 0.6
families:
  - name: lens
    good: lens-biconvex-ok
    teach_parts: 2
    lot_parts: 3
    parts:
      - {scene: lens-biconvex-bubble}
      - {scene: lens-biconvex-absorber}
      - base: lens-biconvex-ok
        name: lens-grey-absorber
        changes:
          variation: {}
          defects:
            - {kind: absorber, name: grey-absorber, center_mm: [-4.0, 3.0, 0.0], radius_mm: 0.5, absorption_per_mm: 1.0}
      - base: lens-biconvex-ok
        name: lens-scratch
        scanner: {rays_per_beam: 512}
        changes:
          variation: {}
          defects:
            - {kind: scratch, name: scratch, start_mm: [-4.0, 0.0], end_mm: [4.0, 0.0], width_mm: 0.8, roughness_deg: 15.0, grain_mm: 0.002, surface: front}
variants:
  - {label: "CMD", method: cmd}
  - {label: "EMD", method: emd}
  - {label: "Euclidean", method: euclidean}
  - {label: "PSD", method: psd}
