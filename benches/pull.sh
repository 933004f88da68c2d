#!/usr/bin/env bash
# `hangar pull` of N jobs of SIZE bytes (default 16 KiB) into a fresh clone: a pipeline
# of N `cp` jobs is run once writing the remote (timed: the copies and the push), then a
# copy holding only the pipeline, its data and `hangar.lock` pulls it, ROUNDS times;
# prints seconds, jobs/s and MB/s per round; on a file:// remote, `hangar push` of the same
# cache to a fresh remote too, ROUNDS times. BASELINE=path of another hangar binary
# alternates it with this one in both (side by side on the same remote; the run writing
# the remote is this one's).
#
#   benches/pull.sh [N] [URL]            # default: 5000 jobs, a temporary file:// remote
#   SIZE=67108864 benches/pull.sh 10     # ten 64 MiB objects
#   DVC=/path/to/dvc benches/pull.sh      # and `dvc push` / `dvc pull` of the same files
#                                         # (a `dvc add`ed folder) to a local remote, beside
#                                         # (file:// only; default: `dvc` on PATH if any)
#   eval "$(.ci/garage-up.sh)"; AWS_ACCESS_KEY_ID=$HANGAR_TEST_S3_KEY_ID \
#     AWS_SECRET_ACCESS_KEY=$HANGAR_TEST_S3_SECRET AWS_REGION=$HANGAR_TEST_S3_REGION \
#     AWS_ENDPOINT_URL=$HANGAR_TEST_S3_ENDPOINT benches/pull.sh 2000 s3://$HANGAR_TEST_S3_BUCKET/pull-$$
set -euo pipefail
cd "$(dirname "$0")/.."
n=${1:-5000}
size=${SIZE:-16384}
hangar=${HANGAR:-$PWD/target/release/hangar}
[ -x "$hangar" ] || cargo build --release --locked --quiet
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
url=${2:-file://$work/remote}
mkdir -p "$work/src/data"
cd "$work/src"
python3 -c "
import random
r = random.Random(7)
for i in range($n):
    open(f'data/i{i:05d}.bin', 'wb').write(r.randbytes($size))
"
printf 'inputs:\n  items: { glob: "data/*.bin" }\nstages:\n  copy:\n    foreach: items\n    run: cp ${item} ${out}\n    outs: ["out/${item.stem}.bin"]\n' > p.yaml
touch .hangar.yaml
# Seconds, jobs/s and MB/s of a step that took from $1 to $2.
rate() { python3 -c "s = $2 - $1; print(f'{s:7.2f} s  {$n / s:7.0f} jobs/s  {$n * $size / s / 1e6:7.1f} MB/s')"; }
start=$(date +%s.%N)
"$hangar" run p.yaml --remote "$url" --remote-mode write > /dev/null 2>&1
end=$(date +%s.%N)
echo "pull of $n jobs x $size B from $url (load $(cut -d' ' -f1 /proc/loadavg))"
echo "  run writing the remote (copies and push)        $(rate "$start" "$end")"
bins=("$hangar")
[ -n "${BASELINE:-}" ] && bins=("$BASELINE" "$hangar")
if [[ "$url" == file://* ]]; then
    # The push alone, of the same cache, to a fresh second remote, by each binary.
    for round in $(seq 1 "${ROUNDS:-2}"); do
        for bin in "${bins[@]}"; do
            rm -rf "$work/remote-push"
            start=$(date +%s.%N)
            "$bin" push p.yaml --remote "file://$work/remote-push" > /dev/null
            end=$(date +%s.%N)
            printf '  push alone, round %s  %-29s %s\n' "$round" "$bin" "$(rate "$start" "$end")"
        done
    done
fi
for round in $(seq 1 "${ROUNDS:-2}"); do
    for bin in "${bins[@]}"; do
        rm -rf "$work/clone" && mkdir "$work/clone"
        cp -r p.yaml .hangar.yaml data hangar.lock "$work/clone/"
        cd "$work/clone"
        start=$(date +%s.%N)
        "$bin" pull p.yaml --remote "$url" > /dev/null
        end=$(date +%s.%N)
        cmp -s out/i00000.bin data/i00000.bin || { echo "pulled bytes differ" >&2; exit 1; }
        printf '  round %s  %-40s %s\n' "$round" "$bin" "$(rate "$start" "$end")"
        cd "$work/src"
    done
done

# DVC on the same bytes: the jobs' outputs as one `dvc add`ed folder (DVC's way to track a
# dataset of many files), pushed to and pulled from a local remote, the pull into a copy
# holding only what a clone would (the .dvc file and the config), cache type `copy`.
dvc=${DVC:-$(command -v dvc || true)}
case "$url" in file://*) ;; *) dvc= ;; esac
[ -n "$dvc" ] || exit 0
mkdir -p "$work/dvc-src" && cp -r "$work/src/out" "$work/dvc-src/out"
cd "$work/dvc-src"
"$dvc" init --no-scm -q
"$dvc" config cache.type copy
"$dvc" remote add -d -q local "$work/dvc-remote"
"$dvc" add -q out
start=$(date +%s.%N)
"$dvc" push -q
end=$(date +%s.%N)
echo "dvc $("$dvc" --version) on the same $n files, local remote:"
echo "  dvc push                                        $(rate "$start" "$end")"
for round in $(seq 1 "${ROUNDS:-2}"); do
    rm -rf "$work/dvc-clone" && mkdir -p "$work/dvc-clone/.dvc"
    cp "$work/dvc-src/out.dvc" "$work/dvc-clone/"
    cp "$work/dvc-src/.dvc/config" "$work/dvc-clone/.dvc/"
    cd "$work/dvc-clone"
    start=$(date +%s.%N)
    "$dvc" pull -q
    end=$(date +%s.%N)
    cmp -s out/i00000.bin "$work/src/data/i00000.bin" || { echo "dvc pulled bytes differ" >&2; exit 1; }
    printf '  round %s  %-40s %s\n' "$round" "dvc pull" "$(rate "$start" "$end")"
done
