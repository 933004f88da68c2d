#!/usr/bin/env bash
# Hangar beside Snakemake on the same synthetic fan-in pipeline (N `tr` jobs and one
# aggregate), same machine, `--jobs 2` / `--cores 2`: a cold run each, then no-op and
# add-one runs alternated between the two tools ROUNDS times, so that load and caches
# treat them alike. Prints the median seconds of each and the ratios.
#
#   benches/snakemake.sh [N=5000] [ROUNDS=3]
#   LOAD=1 benches/snakemake.sh ...   # then the same rounds again beside a writer: a
#                                     # process writing 256 MB files with fsync, one after
#                                     # another, into the bench's folder (the same disk)
#
# Snakemake is installed once into $HANGAR_BENCH_VENV (default ~/.cache/hangar-bench/
# snakemake) from PyPI; hangar is target/release/hangar (built when missing).
set -euo pipefail
cd "$(dirname "$0")/.."
n="${1:-5000}"
rounds="${2:-3}"
venv="${HANGAR_BENCH_VENV:-$HOME/.cache/hangar-bench/snakemake}"
if [ ! -x "$venv/bin/snakemake" ]; then
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet --disable-pip-version-check "snakemake>=9,<10"
fi
[ -x target/release/hangar ] || cargo build --release --locked
hangar="$PWD/target/release/hangar"
snakemake="$venv/bin/snakemake"

work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
for tool in hangar snakemake; do
    mkdir -p "$work/$tool/data"
    for i in $(seq 0 $((n - 1))); do printf 'item number %d\n' "$i" >"$work/$tool/data/item-$(printf %06d "$i").txt"; done
done
# The pipeline `hangar bench orchestrator` runs (one definition for both benches).
cp benches/orchestrator.yaml "$work/hangar/bench.yaml"
cat >"$work/snakemake/Snakefile" <<'EOF'
import glob, os
ITEMS = sorted(os.path.basename(p)[:-4] for p in glob.glob("data/*.txt"))
rule all:
    input: "total.txt"
rule per_item:
    input: "data/{i}.txt"
    output: "out/{i}.txt"
    shell: "tr a-z A-Z < {input} > {output}"
rule aggregate:
    input: expand("out/{i}.txt", i=ITEMS)
    output: "total.txt"
    shell: "cat {input} > {output}"
EOF

# Seconds one command takes (its output discarded; a failure stops the bench).
secs() {
    local t0 t1
    t0=$(date +%s.%N)
    "$@" >/dev/null 2>&1 || { echo "benches/snakemake.sh: failed: $*" >&2; exit 1; }
    t1=$(date +%s.%N)
    echo "$t1 - $t0" | bc -l
}
run_hangar() { (cd "$work/hangar" && secs "$hangar" run bench.yaml --jobs 2); }
# The greedy scheduler: the default ILP one spent minutes per scheduling round at 5,000 jobs.
run_snakemake() { (cd "$work/snakemake" && secs "$snakemake" --cores 2 --scheduler greedy --quiet all); }
median() { sort -g | awk '{a[NR]=$1} END {print (NR % 2) ? a[(NR + 1) / 2] : (a[NR / 2] + a[NR / 2 + 1]) / 2}'; }

echo "fan-in pipeline, $n items + 1 aggregate, 2 cores; $rounds alternated rounds" >&2
cold_h=$(run_hangar)
cold_s=$(run_snakemake)
# ROUNDS no-op and add-one runs of each tool, alternated; the added inputs are named
# after $1. Fills noop_h, noop_s, add_h, add_s.
alternate() {
    noop_h=() noop_s=() add_h=() add_s=()
    for r in $(seq 1 "$rounds"); do
        noop_h+=("$(run_hangar)")
        noop_s+=("$(run_snakemake)")
        for tool in hangar snakemake; do printf 'one more, %s %d\n' "$1" "$r" >"$work/$tool/data/$1-$r.txt"; done
        add_h+=("$(run_hangar)")
        add_s+=("$(run_snakemake)")
    done
}
m() { printf '%s\n' "$@" | median; }
table() {
    printf '%-10s %12s %12s %8s\n' scenario snakemake hangar ratio
    for row in "$@"; do
        set -- $row
        printf '%-10s %11.3fs %11.3fs %7.1fx\n' "$1" "$2" "$3" "$(echo "$2 / $3" | bc -l)"
    done
}
alternate extra
table "cold $cold_s $cold_h" "no-op $(m "${noop_s[@]}") $(m "${noop_h[@]}")" "add-one $(m "${add_s[@]}") $(m "${add_h[@]}")"
[ "${LOAD:-0}" = 1 ] || exit 0
# The same rounds beside a writer on the same disk (what a laptop's other work does).
(while :; do dd if=/dev/zero of="$work/load.bin" bs=1M count=256 conv=fsync status=none; done) &
writer=$!
trap 'kill "$writer" 2>/dev/null; wait "$writer" 2>/dev/null; rm -rf "$work"' EXIT
sleep 2
alternate loaded
echo "beside a writer of 256 MB files with fsync on the same disk:"
table "no-op $(m "${noop_s[@]}") $(m "${noop_h[@]}")" "add-one $(m "${add_s[@]}") $(m "${add_h[@]}")"
