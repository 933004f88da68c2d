# The default pipeline: `cargo run --release -- run` runs it.
#
# Until the method's stages land (variants, remesh, train, calibrate, cadmap, rules), it is
# a small domain-free pipeline over examples/demo/*.txt that shows the orchestrator's
# behaviour: one job per input file, a param read by one stage only, a built-in aggregate.
# Add a file to examples/demo/ and run again: only its jobs and the aggregates re-run.
name: default
params:
  top: 3
inputs:
  texts: { glob: "examples/demo/*.txt" }
stages:
  words:
    description: one word per line, lower case
    foreach: texts
    run: tr -cs 'A-Za-z' '\n' < ${item} | tr A-Z a-z | sed '/^$/d' > ${out}
    outs: ["build/words/${item.stem}.txt"]
  counts:
    description: how often each word occurs in one file
    foreach: { stage: words }
    run: sort ${in} | uniq -c | sort -rn > ${out}
    outs: ["build/counts/${item.stem}.txt"]
  all_words:
    deps: [words]
    uses: concat
    outs: [build/all-words.txt]
  top:
    description: the most frequent words over all files
    deps: [build/all-words.txt]
    run: sort build/all-words.txt | uniq -c | sort -rn | head -n ${params.top} > ${out}
    outs: [build/top.txt]
