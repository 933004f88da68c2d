#!/usr/bin/env bash
# The PyTorch venv of the point segmenters' twins, made once outside the clone (in
# $HANGAR_TOOLS, default /opt/hangar-tools: ~2 minutes from PyPI, ~4.4 GB) and reused while
# it imports and was made from the current requirements file (its copy, written last,
# marks a finished install). Prints its Python's path on stdout. The requirements file is
# the pinned closure (--no-deps), and pip keeps no cache: the CI machine's disk is shared
# with a debug build, and a cache would hold a second copy of its 3.5 GB of wheels.
set -euo pipefail
cd "$(dirname "$0")/.."
tools="${HANGAR_TOOLS:-/opt/hangar-tools}"
req=.ci/requirements-torch.txt
venv="$tools/torch-venv"
stamp="$venv/requirements.done"
if ! cmp -s "$req" "$stamp" || ! "$venv/bin/python" -c 'import torch, numpy, safetensors' 2>/dev/null; then
    echo "torch-up: installing $req into $venv" >&2
    mkdir -p "$tools"
    rm -rf "$venv"
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet --disable-pip-version-check --no-cache-dir --no-deps -r "$req" >&2
    cp "$req" "$stamp"
fi
echo "$venv/bin/python"
