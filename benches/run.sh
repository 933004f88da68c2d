#!/usr/bin/env bash
# Side-by-side training benchmark: hangar's candle network (`hangar bench train`) and its
# PyTorch Geometric twin (benches/pyg_train.py) on the same synthetic meshes (16 x ~20k
# vertices by default), CPU, 2 threads, one after the other in this run; prints both JSON
# lines and the ratios candle / PyG (time per epoch, peak RSS).
#
#   PRESET=small benches/run.sh        # PRESET=paper MESHES=2 EPOCHS=2 for the paper widths
#
# The venv (torch + torch_geometric from PyPI: ~3 GB of wheels, CUDA builds run on CPU) is
# made once under $VENV.
set -euo pipefail
cd "$(dirname "$0")/.."
PRESET=${PRESET:-small} MESHES=${MESHES:-16} VERTICES=${VERTICES:-20000} EPOCHS=${EPOCHS:-3}
VENV=${VENV:-target/bench-venv}
if ! "$VENV/bin/python" -c 'import torch, torch_geometric' 2>/dev/null; then
  python3 -m venv "$VENV"
  "$VENV/bin/pip" install --quiet --disable-pip-version-check -r benches/requirements-pyg.txt
fi
export RAYON_NUM_THREADS=2
cargo build --release --quiet
target=${CARGO_TARGET_DIR:-target}
candle=$("$target/release/hangar" --json bench train --preset "$PRESET" --meshes "$MESHES" --vertices "$VERTICES" --epochs "$EPOCHS")
pyg=$("$VENV/bin/python" -W ignore benches/pyg_train.py --preset "$PRESET" --meshes "$MESHES" --vertices "$VERTICES" --epochs "$EPOCHS" --threads 2)
echo "candle: $candle"
echo "pyg:    $pyg"
python3 - "$candle" "$pyg" <<'PY'
import json, sys
c, p = json.loads(sys.argv[1]), json.loads(sys.argv[2])
print(f"parameters: candle {c['parameters']}, pyg {p['parameters']}")
print(f"s/epoch: candle {c['median_seconds_per_epoch']:.2f}, pyg {p['median_seconds_per_epoch']:.2f}, "
      f"ratio candle/pyg {c['median_seconds_per_epoch'] / p['median_seconds_per_epoch']:.2f}x (target <= 1.0x)")
print(f"peak RSS MiB: candle {c['peak_rss_mib']:.0f}, pyg {p['peak_rss_mib']:.0f}, "
      f"ratio {c['peak_rss_mib'] / p['peak_rss_mib']:.2f}x (target < 1.0x)")
PY
