# Quick suite for `make bench` / `station bench accuracy|stability`: the biconvex lens
# family of thesis 6.1.3.1 and 7.2.1 at 64×64 samples with the speed settings, plus the
# gob, headlamp and door-glass analogues of 6.1.3.2 / 6.2.1 for the thesis's tables;
# a few minutes on two cores. Keys: config/bench/README.md.
name: quick
description: lens family at 64×64 samples with speed settings; gob, headlamp, door glass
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
  # The real-part experiments of thesis 6.1.3.2 and 6.2.1, analogues in the simulator: the
  # defect-free part type is the example scene without its defects.
  - name: gob
    good: gob-particles
    good_changes: {defects: []}
    teach_parts: 3
    lot_parts: 4
    # The scene's native sampling (1/3 mm): at 0.5 mm the 0.25–0.3 mm particles are
    # sub-sample (measured: CMD median CNR 2.5 at 64×48, 15.7 at 96×72).
    scanner: {spatial: [96, 72]}
    parts: [{scene: gob-particles}]
  - name: headlamp
    good: headlamp-features
    good_changes: {defects: []}
    teach_parts: 3
    lot_parts: 4
    scanner: {spatial: [64, 84]}
    # ripple zones and prism rows masked out as in thesis Fig. 6.6
    exclude: [{rect_mm: [-20, -15, 0, 0]}, {rect_mm: [0, -15, 20, 0]}, {rect_mm: [-20, 5, 20, 15]}]
    parts: [{scene: headlamp-features}]
  - name: door
    good: doorglass-scratch
    good_changes: {defects: []}
    teach_parts: 3
    lot_parts: 4
    scanner: {spatial: [128, 128]}
    parts: [{scene: doorglass-scratch}]
  # Thesis 6.4.2: bubbles of 0.5, 1.0, 1.5 camera-pixel areas for the transport features.
  - name: bubbles
    good: bubbles-subpixel
    good_changes: {defects: []}
    teach_parts: 2
    lot_parts: 2
    parts: [{scene: bubbles-subpixel}]
# Labels without a resolution use the scene's own detector (lens, gob, headlamp: 9×9 ... see
# config/scenes; door glass: 3×3, as in the thesis) and the family's spatial sampling.
variants:
  - {label: "CMD", method: cmd, families: [lens, gob, headlamp, door]}
  - {label: "CMD 5×5", method: cmd, acquisition: {angular: [5, 5]}, families: [lens]}
  - {label: "CMD 3×3", method: cmd, acquisition: {angular: [3, 3]}, families: [lens]}
  - {label: "CMD 32×32 px", method: cmd, acquisition: {spatial: [32, 32]}, families: [lens]}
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
  - {parameter: shift_x_mm, family: lens, part: {scene: lens-biconvex-bubble}, values: [0.0, 0.5, 1.0, 2.0, 4.0], lot_parts: 3}
  - {parameter: shift_z_mm, family: lens, part: {scene: lens-biconvex-bubble}, values: [0.0, 1.0, 2.0, 4.0], lot_parts: 3}
  - {parameter: tilt_deg, family: lens, part: {scene: lens-biconvex-bubble}, values: [0.0, 1.0, 2.0, 5.0], lot_parts: 3}
  - {parameter: ior_rel, family: lens, part: {scene: lens-biconvex-bubble}, values: [0.0, 0.01, 0.03, 0.1], lot_parts: 3}
  - {parameter: variation_scale, family: lens, part: {scene: lens-biconvex-bubble}, values: [1.0, 3.0, 10.0, 30.0], lot_parts: 3}
  - {parameter: noise_scale, family: lens, part: {scene: lens-biconvex-bubble}, values: [1.0, 2.0, 4.0, 8.0], lot_parts: 3}
  - {parameter: laser_drift, family: lens, part: {scene: lens-biconvex-bubble}, values: [0.01, 0.05, 0.1, 0.2], lot_parts: 3}
  - {parameter: defect_radius_mm, family: lens, part: {scene: lens-biconvex-bubble}, values: [0.4, 0.2, 0.1, 0.05], lot_parts: 3}
  # The registered variation model (issue 11) on the lens, gob and headlamp: lot variation
  # with the recipe prepared on each lot's own good parts (a plant teaches on the lot it
  # produces; `variation_scale` above keeps the nominal teaching: drift since teaching),
  # and placement and tilt on the gob and the headlamp.
  - {parameter: variation_scale, reteach: true, family: lens, part: {scene: lens-biconvex-bubble}, values: [1.0, 3.0, 10.0, 30.0], lot_parts: 3, variants: ["CMD k·σ per pixel", "EMD k·σ per pixel"]}
  - {parameter: shift_x_mm, family: gob, part: {scene: gob-particles}, values: [0.0, 2.0, 4.0], lot_parts: 3, variants: ["CMD k·σ per pixel", "EMD k·σ per pixel"]}
  - {parameter: tilt_deg, family: gob, part: {scene: gob-particles}, values: [0.0, 2.0, 5.0], lot_parts: 3, variants: ["CMD k·σ per pixel", "EMD k·σ per pixel"]}
  - {parameter: variation_scale, family: gob, part: {scene: gob-particles}, values: [1.0, 3.0, 10.0, 30.0], lot_parts: 3, variants: ["CMD k·σ per pixel", "EMD k·σ per pixel"]}
  - {parameter: variation_scale, reteach: true, family: gob, part: {scene: gob-particles}, values: [1.0, 3.0, 10.0, 30.0], lot_parts: 3, variants: ["CMD k·σ per pixel", "EMD k·σ per pixel"]}
  # The same lots with a recipe whose field holds them: the ×30 lot's placement (σ 1.5 mm)
  # and radius (σ 9 %) scatter carries its parts past the 24 × 32 mm field of the gob's
  # recipe (1 mm to spare at each end, 2 mm at each side); 30 × 40 mm at the same 1/3 mm pitch.
  - {parameter: variation_scale, reteach: true, family: gob, part: {scene: gob-particles}, values: [1.0, 10.0, 30.0], lot_parts: 3, scanner: {field_mm: [30, 40], spatial: [120, 90]}, variants: ["CMD k·σ per pixel", "EMD k·σ per pixel"]}
  - {parameter: shift_x_mm, family: headlamp, part: {scene: headlamp-features}, values: [0.0, 2.0, 4.0], lot_parts: 3, variants: ["CMD k·σ per pixel", "EMD k·σ per pixel"]}
  - {parameter: tilt_deg, family: headlamp, part: {scene: headlamp-features}, values: [0.0, 2.0, 5.0], lot_parts: 3, variants: ["CMD k·σ per pixel", "EMD k·σ per pixel"]}
  - {parameter: variation_scale, family: headlamp, part: {scene: headlamp-features}, values: [1.0, 3.0, 10.0, 30.0], lot_parts: 3, variants: ["CMD k·σ per pixel", "EMD k·σ per pixel"]}
  - {parameter: variation_scale, reteach: true, family: headlamp, part: {scene: headlamp-features}, values: [1.0, 3.0, 10.0, 30.0], lot_parts: 3, variants: ["CMD k·σ per pixel", "EMD k·σ per pixel"]}
  # A noisier acquisition than at teach time (a laser ageing, a detector degrading) on the
  # gob and the headlamp: the variation model as shipped (the noise-aware widening,
  # station.inspection.decide.acquisition_noise, is an opt-in: threshold.noise_tolerance).
  - {parameter: noise_scale, family: gob, part: {scene: gob-particles}, values: [1.0, 2.0, 4.0], lot_parts: 3, variants: ["CMD k·σ per pixel", "EMD k·σ per pixel"]}
  - {parameter: noise_scale, family: headlamp, part: {scene: headlamp-features}, values: [1.0, 2.0, 4.0], lot_parts: 3, variants: ["CMD k·σ per pixel", "EMD k·σ per pixel"]}
  # The line's combined placement (issue 29): every part of one lot — the teach parts
  # (re-taught), the judged lot and the defective part — at its own random shift within
  # ±2 mm and tilt within ±5° (value 1; 0: the nominal pose). Gob and headlamp, and the
  # lot-size sweep, in the full suite (each placement is a render of its own).
  - {parameter: placement, reteach: true, family: lens, part: {scene: lens-biconvex-bubble}, values: [0.0, 1.0], lot_parts: 3, variants: ["CMD k·σ per pixel", "EMD k·σ per pixel"]}
