#!/usr/bin/env bash
# Side-by-side training benchmark: hangar's candle network vs the PyTorch Geometric twin
# (benches/pyg_train.py), same synthetic meshes (16 x ~20k vertices by default), CPU, 2 threads.
# Needs the candle side wired as `hangar bench train` (hangar::seg::bench::bench_train), and
# network access to pip for the venv (torch is a ~3 GB download).
# UNTESTED in the session that wrote it.
set -euo pipefail
cd "$(dirname "$0")/.."
PRESET=${PRESET:-small} MESHES=${MESHES:-16} VERTICES=${VERTICES:-20000} EPOCHS=${EPOCHS:-3}
VENV=${VENV:-target/bench-venv}
if [ ! -x "$VENV/bin/python" ]; then
  python3 -m venv "$VENV"
  "$VENV/bin/pip" install --quiet torch torch_geometric numpy
fi
export RAYON_NUM_THREADS=2 CANDLE_NUM_THREADS=${CANDLE_NUM_THREADS:-1}
cargo build --release --quiet
echo "candle:"; ./target/release/hangar bench train --preset "$PRESET" --meshes "$MESHES" --vertices "$VERTICES" --epochs "$EPOCHS"
echo "pyg:"; "$VENV/bin/python" benches/pyg_train.py --preset "$PRESET" --meshes "$MESHES" --vertices "$VERTICES" --epochs "$EPOCHS" --threads 2
