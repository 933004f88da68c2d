# The paper's configuration: ten OpenVSP bases from a folder (the reference data by
# default, or a lab's own hangar of .vsp3 models with their Data_Breakdown.json), 20
# variants each, four remesh targets plus the original, the `paper` preset for 200 epochs,
# two bases held out (calibration + test), alpha 0.05, the model and the naive GCN baseline.
#
#   hangar run pipelines/autosurf.yaml --dry-run        # validates, lists the 210 variants' jobs
#   hangar run pipelines/autosurf.yaml --jobs 2         # full run: training wants a GPU or a long CPU run
#
# Set params.data to another folder to run it on other models.
name: autosurf
params:
  data: ../shared/data/autosurf-base
  variants: 20
  seed: 7
  density: 1.0
  remesh_targets_pct: [0.4, 0.6, 0.8, 1.0]
  maxsurfdist_pct: 0.5
  holdout: [fl42, fl52]
  train: { preset: paper, epochs: 200, lr: 0.0001, seed: 7 }
  alpha: 0.05
  flow: { mach: 0.65, altitude_m: 0, yplus: 1 }
inputs:
  aircraft: { glob: "${params.data}/*.vsp3" }
metrics:
  - build/autosurf/model-gat/metrics.json
  - build/autosurf/model-gcn/metrics.json
  - build/autosurf/evaluation-gat/evaluation.json
  - build/autosurf/evaluation-gcn/evaluation.json
stages:
  variants:
    foreach: aircraft
    uses: variants
    with:
      aircraft: "${item}"
      spec: "${params.data}/Data_Breakdown.json"
      count: "${params.variants}"
      seed: "${params.seed}"
      density: "${params.density}"
    outs: ["build/autosurf/variants/${item.stem}/"]
  remesh:
    foreach: { stage: variants, glob: "*.obj" }
    uses: remesh
    env: { python: stages/requirements-remesh.txt }
    with:
      mesh: "${in}"
      script: stages/remesh.py
      targets: "${params.remesh_targets_pct}"
      maxsurfdist: "${params.maxsurfdist_pct}"
    outs: ["build/autosurf/remesh/${item.stem}/"]
    timeout: 60m
  mesh_settings:
    foreach: { stage: variants, glob: "*.cad.json" }
    uses: rules
    with: { cad: "${in}", db: examples/rules, mach: "${params.flow.mach}", altitude_m: "${params.flow.altitude_m}", yplus: "${params.flow.yplus}" }
    outs: ["build/autosurf/mesh-settings/${item.stem}/"]
  train:
    uses: train
    deps: [variants, remesh]
    matrix: { model: [gat, gcn] }
    with:
      holdout: "${params.holdout}"
      model: "${matrix.model}"
      preset: "${params.train.preset}"
      epochs: "${params.train.epochs}"
      lr: "${params.train.lr}"
      seed: "${params.train.seed}"
    outs: ["build/autosurf/model-${matrix.model}/"]
    resources: { cpus: 2, gpus: 0 }
  predict_calibration:
    uses: predict
    deps: [train]
    matrix: { model: [gat, gcn] }
    with: { checkpoint: "build/autosurf/model-${matrix.model}", split: val }
    outs: ["build/autosurf/predict-${matrix.model}/calibration/"]
  predict_test:
    uses: predict
    deps: [train]
    matrix: { model: [gat, gcn] }
    with: { checkpoint: "build/autosurf/model-${matrix.model}", split: test }
    outs: ["build/autosurf/predict-${matrix.model}/test/"]
  calibrate:
    uses: calibrate
    deps: [predict_calibration]
    matrix: { model: [gat, gcn] }
    with: { predictions: "build/autosurf/predict-${matrix.model}/calibration", alpha: "${params.alpha}" }
    outs: ["build/autosurf/calibration-${matrix.model}/"]
  cadmap:
    uses: cadmap
    deps: [predict_test, calibrate, variants, remesh]
    matrix: { model: [gat, gcn] }
    with:
      predictions: "build/autosurf/predict-${matrix.model}/test"
      meshes: [build/autosurf/variants, build/autosurf/remesh]
      cad: build/autosurf/variants
      calibration: "build/autosurf/calibration-${matrix.model}/calibration.json"
      db: examples/rules
      mach: "${params.flow.mach}"
      altitude_m: "${params.flow.altitude_m}"
    outs: ["build/autosurf/cadmap-${matrix.model}/"]
  evaluate:
    uses: evaluate
    deps: [cadmap, predict_test, calibrate]
    matrix: { model: [gat, gcn] }
    with:
      predictions: "build/autosurf/predict-${matrix.model}/test"
      cadmap: "build/autosurf/cadmap-${matrix.model}"
      calibration: "build/autosurf/calibration-${matrix.model}/calibration.json"
      model: "${matrix.model}"
    outs: ["build/autosurf/evaluation-${matrix.model}/"]
  table:
    description: both models' tables in one file
    deps: [evaluate]
    run: cat build/autosurf/evaluation-gat/evaluation.md build/autosurf/evaluation-gcn/evaluation.md > ${out}
    outs: [build/autosurf/table.md]
