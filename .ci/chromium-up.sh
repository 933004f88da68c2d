#!/usr/bin/env bash
# Debian's Chromium for the report's browser check in tests/pipeline_e2e.rs (installed if
# missing; needs root). Retries apt-get, which sometimes fails on a fresh machine.
set -euo pipefail
command -v chromium >/dev/null && exit 0
echo "chromium-up: installing chromium" >&2
export DEBIAN_FRONTEND=noninteractive
for i in 1 2 3; do
    if apt-get update -qq && apt-get install -y -qq --no-install-recommends chromium >/dev/null; then
        exit 0
    fi
    echo "chromium-up: apt-get failed (try $i of 3); retrying in 5 s" >&2
    sleep 5
done
echo "chromium-up: error: cannot install chromium with apt-get" >&2
exit 1
