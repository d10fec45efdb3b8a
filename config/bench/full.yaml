# Full suite (`station bench accuracy --full`): the quick suite at the scenes' own
# sampling (96×96 lens) with larger lots, more sweep points, and the sub-pixel bubbles of
# thesis 6.4.2 for the transport features. Tens of minutes on two cores.
name: full
description: lens family at 96×96 samples, lots of 24; gob, headlamp, door glass, sub-pixel bubbles
seed: 0
noise: {bit_depth: 12, full_well_e: 20000, read_noise_counts: 1.5, laser_drift: 0.01, psd_noise_scale: 1.0}
scanner: {spatial: [96, 96]}
threshold: {strategy: taught-max, margin: 1.25}
edge_margin_mm: 0.6
families:
  - name: lens
    good: lens-biconvex-ok
    teach_parts: 8
    lot_parts: 24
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
  # The real-part experiments of thesis 6.1.3.2 and 6.2.1, analogues in the simulator: the
  # defect-free part type is the example scene without its defects.
  - name: gob
    good: gob-particles
    good_changes: {defects: []}
    teach_parts: 6
    lot_parts: 12
    scanner: {spatial: [96, 72]}
    parts: [{scene: gob-particles}]
  - name: headlamp
    good: headlamp-features
    good_changes: {defects: []}
    teach_parts: 6
    lot_parts: 12
    scanner: {spatial: [64, 84]}
    # ripple zones and prism rows masked out as in thesis Fig. 6.6
    exclude: [{rect_mm: [-20, -15, 0, 0]}, {rect_mm: [0, -15, 20, 0]}, {rect_mm: [-20, 5, 20, 15]}]
    parts: [{scene: headlamp-features}]
  - name: door
    good: doorglass-scratch
    good_changes: {defects: []}
    teach_parts: 6
    lot_parts: 12
    scanner: {spatial: [128, 128]}
    parts: [{scene: doorglass-scratch}]
  - name: bubbles
    good: bubbles-subpixel
    good_changes: {defects: []}
    teach_parts: 4
    lot_parts: 8
    parts: [{scene: bubbles-subpixel}]
# Labels without a resolution use the scene's own detector (lens, gob, headlamp: 9×9 ... see
# config/scenes; door glass: 3×3, as in the thesis) and the family's spatial sampling.
variants:
  - {label: "CMD", method: cmd, families: [lens, gob, headlamp, door]}
  - {label: "CMD 5×5", method: cmd, acquisition: {angular: [5, 5]}, families: [lens]}
  - {label: "CMD 3×3", method: cmd, acquisition: {angular: [3, 3]}, families: [lens]}
  - {label: "CMD 48×48 px", method: cmd, acquisition: {spatial: [48, 48]}, families: [lens]}
  - {label: "CMD float64", method: cmd, precision: float64, families: [lens]}
  # The same CMD score judged by the station's other threshold strategies: taught per-pixel
  # mean + 8σ (follows the nominal structure, so it moves with nothing) and the part's own
  # median + 8·MAD (the recipe default).
  # dilate_px 2 as the shipped scanner recipes (config/recipes/lens-cmd.yaml): a
  # one-sample-wide line of the score that moves by two samples between good parts (the
  # gob's flank line under the surface undulation's phase; a tilted headlamp's zone
  # shadow) stays under the threshold of its neighbours.
  - {label: "CMD k·σ per pixel", method: cmd, threshold: {strategy: sigma, k: 8, per_pixel: true, dilate_px: 2}, families: [lens, gob, headlamp]}
  # The registered variation model on the EMD score (registration: station.inspection.registration).
  - {label: "EMD k·σ per pixel", method: emd, threshold: {strategy: sigma, k: 8, per_pixel: true, dilate_px: 2}, families: [lens, gob, headlamp]}
  - {label: "CMD k·MAD", method: cmd, threshold: {strategy: mad, k: 8}, families: [lens]}
  - {label: "EMD", method: emd, families: [lens, gob, headlamp, door]}
  - {label: "EMD 3×3", method: emd, acquisition: {angular: [3, 3]}, families: [lens]}
  - {label: "Euclidean", method: euclidean, families: [lens, gob, headlamp, door]}
  - {label: "PSD", method: psd, families: [lens, gob, headlamp, door]}
  - {label: "bright field", method: brightfield}
  - {label: "collimated bright field", method: collimated, families: [lens]}
  - {label: "schlieren CMD", method: schlieren-cmd, families: [lens, gob]}
  - {label: "inverse LF", method: inverse-lf, families: [lens]}
  - {label: "ScatterCount", method: ltm-count, families: [lens, bubbles]}
  - {label: "ScatterWidth", method: ltm-width, families: [lens, bubbles]}
stability_variants: ["CMD", "CMD k·σ per pixel", "EMD", "EMD k·σ per pixel", "Euclidean", "PSD", "bright field", "inverse LF"]
sweeps:
  - {parameter: shift_x_mm, family: lens, part: {scene: lens-biconvex-bubble}, values: [0.0, 0.5, 1.0, 2.0, 4.0], lot_parts: 8}
  - {parameter: shift_z_mm, family: lens, part: {scene: lens-biconvex-bubble}, values: [0.0, 1.0, 2.0, 4.0], lot_parts: 8}
  - {parameter: tilt_deg, family: lens, part: {scene: lens-biconvex-bubble}, values: [0.0, 1.0, 2.0, 5.0], lot_parts: 8}
  - {parameter: ior_rel, family: lens, part: {scene: lens-biconvex-bubble}, values: [0.0, 0.01, 0.03, 0.1], lot_parts: 8}
  - {parameter: variation_scale, family: lens, part: {scene: lens-biconvex-bubble}, values: [1.0, 3.0, 10.0, 30.0], lot_parts: 8}
  - {parameter: noise_scale, family: lens, part: {scene: lens-biconvex-bubble}, values: [1.0, 2.0, 4.0, 8.0], lot_parts: 8}
  - {parameter: laser_drift, family: lens, part: {scene: lens-biconvex-bubble}, values: [0.01, 0.05, 0.1, 0.2], lot_parts: 8}
  - {parameter: defect_radius_mm, family: lens, part: {scene: lens-biconvex-bubble}, values: [0.4, 0.2, 0.1, 0.05], lot_parts: 8}
  # The line's combined placement (issue 29): every part of one lot at its own random shift
  # within ±2 mm and tilt within ±5° (value 1), the recipe taught on the lot's own parts.
  - {parameter: placement, reteach: true, family: lens, part: {scene: lens-biconvex-bubble}, values: [0.0, 0.5, 1.0], lot_parts: 8, variants: ["CMD k·σ per pixel", "EMD k·σ per pixel"]}
  - {parameter: placement, reteach: true, family: gob, part: {scene: gob-particles}, values: [0.0, 1.0], lot_parts: 8, variants: ["CMD k·σ per pixel", "EMD k·σ per pixel"]}
  - {parameter: placement, reteach: true, family: headlamp, part: {scene: headlamp-features}, values: [0.0, 1.0], lot_parts: 8, variants: ["CMD k·σ per pixel", "EMD k·σ per pixel"]}
  # Lot size: the recipe taught on the first n good parts, at the suite's (fine) sampling
  # and at half of it (coarse).
  - {parameter: teach_parts, reteach: true, family: lens, part: {scene: lens-biconvex-bubble}, values: [4, 8, 16, 32], lot_parts: 8, variants: ["CMD k·σ per pixel", "EMD k·σ per pixel"]}
  - {parameter: teach_parts, reteach: true, family: lens, part: {scene: lens-biconvex-bubble}, values: [4, 8, 16, 32], lot_parts: 8, scanner: {spatial: [48, 48]}, variants: ["CMD k·σ per pixel", "EMD k·σ per pixel"]}
