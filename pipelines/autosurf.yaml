# The paper's configuration: ten OpenVSP bases from a folder (the reference data by
# default, or a lab's own hangar of .vsp3 models with their Data_Breakdown.json), 20
# variants each, four remesh targets plus the original, the `paper` preset for 200 epochs
# on the paper's xyz input, two bases held out (calibration + test), alpha 0.05; PointNet++,
# PointMLP, the naive GCN baseline, the model and the model without augmentation, ten seeds
# each, and the paper's Table 1 and Table 2 from the `tables` stage (build/autosurf/tables/tables.md).
#
#   hangar run pipelines/autosurf.yaml --dry-run        # validates, lists the 210 variants' jobs
#   hangar run pipelines/autosurf.yaml --jobs 2         # full run: training wants a GPU
#
# pipelines/autosurf-cpu.yaml is the same experiment sized for 2 CPU cores (about an hour).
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
  train: { preset: paper, epochs: 200, lr: 0.0001, lr_decays: 15, features: xyz }
  alpha: 0.05
  flow: { mach: 0.65, altitude_m: 0, yplus: 1 }
inputs:
  aircraft: { glob: "${params.data}/*.vsp3" }
metrics:
  - build/autosurf/tables/tables.json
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
    description: "PointNet++, PointMLP, the naive GCN, the model and the model without augmentation, ten seeds each (the paper: 10 runs)"
    uses: train
    deps: [variants, remesh]
    matrix: { model: [pointnet2, pointmlp, gcn, gat, gat-noaug], seed: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10] }
    with:
      holdout: "${params.holdout}"
      model: "${matrix.model}"
      preset: "${params.train.preset}"
      epochs: "${params.train.epochs}"
      lr: "${params.train.lr}"
      lr_decays: "${params.train.lr_decays}"
      features: "${params.train.features}"
      seed: "${matrix.seed}"
      split_seed: "${params.seed}"
    outs: ["build/autosurf/model-${matrix.model}-s${matrix.seed}/"]
    resources: { cpus: 2 }
  predict_calibration:
    uses: predict
    deps: [train]
    matrix: { model: [pointnet2, pointmlp, gcn, gat, gat-noaug], seed: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10] }
    with: { checkpoint: "build/autosurf/model-${matrix.model}-s${matrix.seed}", split: val }
    outs: ["build/autosurf/predict-${matrix.model}-s${matrix.seed}/calibration/"]
  predict_test:
    uses: predict
    deps: [train]
    matrix: { model: [pointnet2, pointmlp, gcn, gat, gat-noaug], seed: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10] }
    with: { checkpoint: "build/autosurf/model-${matrix.model}-s${matrix.seed}", split: test }
    outs: ["build/autosurf/predict-${matrix.model}-s${matrix.seed}/test/"]
  calibrate:
    uses: calibrate
    deps: [predict_calibration]
    matrix: { model: [pointnet2, pointmlp, gcn, gat, gat-noaug], seed: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10] }
    with: { predictions: "build/autosurf/predict-${matrix.model}-s${matrix.seed}/calibration", alpha: "${params.alpha}" }
    outs: ["build/autosurf/calibration-${matrix.model}-s${matrix.seed}/"]
  calibrate_aps_randomized:
    description: randomised APS (Romano et al. as published), the sets the pipeline votes with (docs/autosurf-cpu.md says why)
    uses: calibrate
    deps: [predict_calibration]
    matrix: { model: [pointnet2, pointmlp, gcn, gat, gat-noaug], seed: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10] }
    with: { predictions: "build/autosurf/predict-${matrix.model}-s${matrix.seed}/calibration", alpha: "${params.alpha}", randomized: true, seed: "${matrix.seed}" }
    outs: ["build/autosurf/calibration-${matrix.model}-s${matrix.seed}-aps_randomized/"]
  calibrate_raps:
    description: RAPS with temperature scaling (Angelopoulos et al.), k_reg and lambda chosen on a tuning split
    uses: calibrate
    deps: [predict_calibration]
    matrix: { model: [pointnet2, pointmlp, gcn, gat, gat-noaug], seed: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10] }
    with: { predictions: "build/autosurf/predict-${matrix.model}-s${matrix.seed}/calibration", alpha: "${params.alpha}", method: raps }
    outs: ["build/autosurf/calibration-${matrix.model}-s${matrix.seed}-raps/"]
  cadmap:
    uses: cadmap
    deps: [predict_test, calibrate_aps_randomized, variants, remesh]
    matrix: { model: [pointnet2, pointmlp, gcn, gat, gat-noaug], seed: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10] }
    with:
      predictions: "build/autosurf/predict-${matrix.model}-s${matrix.seed}/test"
      meshes: [build/autosurf/variants, build/autosurf/remesh]
      cad: build/autosurf/variants
      calibration: "build/autosurf/calibration-${matrix.model}-s${matrix.seed}-aps_randomized/calibration.json"
      db: examples/rules
      mach: "${params.flow.mach}"
      altitude_m: "${params.flow.altitude_m}"
    outs: ["build/autosurf/cadmap-${matrix.model}-s${matrix.seed}/"]
  evaluate:
    uses: evaluate
    deps: [cadmap, predict_test, calibrate, calibrate_aps_randomized, calibrate_raps]
    matrix: { model: [pointnet2, pointmlp, gcn, gat, gat-noaug], seed: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10] }
    with:
      predictions: "build/autosurf/predict-${matrix.model}-s${matrix.seed}/test"
      cadmap: "build/autosurf/cadmap-${matrix.model}-s${matrix.seed}"
      calibration: "build/autosurf/calibration-${matrix.model}-s${matrix.seed}-aps_randomized/calibration.json"
      compare_calibrations:
        - "build/autosurf/calibration-${matrix.model}-s${matrix.seed}/calibration.json"
        - "build/autosurf/calibration-${matrix.model}-s${matrix.seed}-raps/calibration.json"
      model: "${matrix.model}"
      seed: "${matrix.seed}"
    outs: ["build/autosurf/evaluation-${matrix.model}-s${matrix.seed}/"]
  tables:
    description: the paper's Table 1 (face accuracy, mean ± std over seeds) and Table 2 (CAD surfaces)
    uses: tables
    deps: [evaluate, train]
    outs: [build/autosurf/tables/]
