# The default pipeline: `cargo run --release -- run` runs it on the bundled aircraft.
#
# What exists so far of the method: parametric variants of every bundled aircraft (part-
# labelled meshes, CAD surfaces, IGES), isotropic remeshing of each (pymeshlab, in a
# Python environment hangar creates on first use), mesh settings and meshing scripts per
# variant from the rules database (labelled with the CAD surfaces' true parts), the GNN
# segmenter trained on all aircraft but the held-out one, predictions on its calibration and
# test meshes, APS calibration, CAD-surface voting, the evaluation table
# (build/evaluation/evaluation.md), per-mesh part statistics and a summary. Add an aircraft
# to examples/aircraft/ (with its entry in examples/specs/aircraft.yaml) and run again:
# only its branch and the summary recompute.
name: default
params:
  variants: 2
  seed: 7
  density: 1.0
  remesh_targets_pct: [0.6, 1.0]
  maxsurfdist_pct: 0.5
  flow: { mach: 0.65, altitude_m: 0, yplus: 1 }
  holdout: [turboprop]            # base aircraft held out for calibration and test
  train: { preset: small, epochs: 20, lr: 0.003, lr_decays: 3, features: xyz+normal, seed: 7 }
  alpha: 0.05
inputs:
  # Every aircraft file in the folder, OpenVSP or Hangar's YAML (each needs a spec entry).
  aircraft: { glob: ["examples/aircraft/*.yaml", "examples/aircraft/*.yml", "examples/aircraft/*.vsp3"] }
# Numbers each run records (`hangar log`, `hangar report`).
metrics: [build/model/metrics.json, build/evaluation/evaluation.json]
stages:
  variants:
    description: base aircraft -> variants (labelled OBJ, CAD JSON, IGES, params)
    foreach: aircraft
    uses: variants
    with:
      aircraft: "${item}"
      spec: examples/specs/aircraft.yaml
      count: "${params.variants}"
      seed: "${params.seed}"
      density: "${params.density}"
    outs: ["build/variants/${item.stem}/"]
  remesh:
    description: isotropic remeshing at every target (pymeshlab), labels carried over
    foreach: { stage: variants, glob: "*.obj" }
    uses: remesh
    env: { python: stages/requirements-remesh.txt }
    with:
      mesh: "${in}"
      script: stages/remesh.py
      targets: "${params.remesh_targets_pct}"
      maxsurfdist: "${params.maxsurfdist_pct}"
    outs: ["build/remesh/${item.stem}/"]
    timeout: 20m
  mesh_settings:
    description: CAD surfaces + part labels -> mesh settings and scripts (JSON, CSV, Glyph, Gmsh)
    foreach: { stage: variants, glob: "*.cad.json" }
    uses: rules
    with:
      cad: "${in}"
      db: examples/rules
      mach: "${params.flow.mach}"
      altitude_m: "${params.flow.altitude_m}"
      yplus: "${params.flow.yplus}"
    outs: ["build/mesh-settings/${item.stem}/"]
  train:
    description: the GNN face segmenter (small preset), on every mesh of the other aircraft
    uses: train
    deps: [variants, remesh]
    with:
      holdout: "${params.holdout}"
      preset: "${params.train.preset}"
      epochs: "${params.train.epochs}"
      lr: "${params.train.lr}"
      lr_decays: "${params.train.lr_decays}"
      features: "${params.train.features}"
      seed: "${params.train.seed}"
    outs: [build/model/]
    resources: { cpus: 2 }
  predict_calibration:
    description: per-face class probabilities of the held-out calibration meshes
    uses: predict
    deps: [train]
    with: { checkpoint: build/model, split: val }
    outs: [build/predict/calibration/]
  predict_test:
    description: per-face class probabilities of the held-out test meshes
    uses: predict
    deps: [train]
    with: { checkpoint: build/model, split: test }
    outs: [build/predict/test/]
  calibrate:
    description: APS threshold at alpha on the calibration meshes
    uses: calibrate
    deps: [predict_calibration]
    with: { predictions: build/predict/calibration, alpha: "${params.alpha}" }
    outs: [build/calibration/]
  cadmap:
    description: test faces -> nearest CAD surface -> votes (top-1 and conformal sets)
    uses: cadmap
    deps: [predict_test, calibrate, variants, remesh]
    with:
      predictions: build/predict/test
      meshes: [build/variants, build/remesh]
      cad: build/variants
      calibration: build/calibration/calibration.json
      db: examples/rules
      mach: "${params.flow.mach}"
      altitude_m: "${params.flow.altitude_m}"
    outs: [build/cadmap/]
  evaluate:
    description: face accuracy, coverage, and the paper's surface table with and without conformal
    uses: evaluate
    deps: [cadmap, predict_test, calibrate]
    with: { predictions: build/predict/test, cadmap: build/cadmap, calibration: build/calibration/calibration.json, model: GAT (small) }
    outs: [build/evaluation/]
  part_stats:
    description: faces per part of one labelled mesh
    foreach: { stage: variants, glob: "*.obj" }
    run: >-
      awk '/^g /{g=$2} /^f /{n[g]++} END{for (k in n) print k, n[k]}' ${in} | sort
      | sed "s|^|$(basename ${in} .obj) |" > ${out}
    outs: ["build/part-stats/${item.stem}.txt"]
  summary:
    description: every mesh's part counts in one table
    deps: [part_stats]
    uses: concat
    with: { header: "mesh part faces" }
    outs: [build/summary.txt]
