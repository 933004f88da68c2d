# The default pipeline: `cargo run --release -- run` runs it on the bundled aircraft.
#
# What exists so far of the method: parametric variants of every bundled aircraft (part-
# labelled meshes, CAD surfaces, IGES), isotropic remeshing of each (pymeshlab, in a
# Python environment hangar creates on first use), mesh settings and meshing scripts per
# variant from the rules database (labels: the CAD surfaces' true parts until the trained
# model's votes exist), per-mesh part statistics, a summary. Training, calibration and
# CAD voting join as their stages land. Add an aircraft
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
inputs:
  aircraft: { glob: "examples/aircraft/*.yaml" }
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
