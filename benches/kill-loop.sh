#!/usr/bin/env bash
# The long fault-injection loop of issue 15: KILLS (default 300) SIGKILLs of `hangar run`
# (alternately hangar alone and its whole process group) at seeded random points of
# 200-job runs, each followed by `hangar verify` and a completing run. Prints the figures:
# kills, re-runs of jobs published before a kill (must be 0), re-runs of unpublished ones,
# seconds. CI runs the same test with 20 kills.
#
#   benches/kill-loop.sh            # KILLS=1000 benches/kill-loop.sh for a longer one
set -euo pipefail
cd "$(dirname "$0")/.."
HANGAR_KILLS=${KILLS:-300} cargo test --release --locked --quiet --test integrity \
  kills_at_random_points -- --nocapture 2>&1 | grep -E "kill loop|panicked|test result"
