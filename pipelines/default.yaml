# The default pipeline: `cargo run --release -- run` runs it on the bundled aircraft.
#
# What exists so far of the method: parametric variants of every bundled aircraft (part-
# labelled meshes, CAD surfaces, IGES), per-mesh part statistics, and a summary. Remeshing,
# training, calibration, CAD voting and rules join as their stages land. Add an aircraft
# to examples/aircraft/ (with its entry in examples/specs/aircraft.yaml) and run again:
# only its branch and the summary recompute.
name: default
params:
  variants: 2
  seed: 7
  density: 1.0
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
