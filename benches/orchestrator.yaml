# The synthetic fan-in of `hangar bench orchestrator` and benches/snakemake.sh (one
# definition for both): a `tr` job per input file, and one aggregate over all of them.
name: bench
inputs:
  items: { glob: "data/*.txt" }
stages:
  per_item:
    foreach: items
    run: tr a-z A-Z < ${item} > ${out}
    outs: ["out/${item.stem}.txt"]
  aggregate:
    deps: [per_item]
    run: xargs cat < ${deps_file} > ${out}
    outs: [total.txt]
