#!/usr/bin/env bash
# Side-by-side training benchmark: hangar's candle network (`hangar bench train`) and its
# PyTorch twin on the same synthetic meshes, CPU, 2 threads, one after the other in this
# run; prints both JSON lines and the ratios candle / torch (time per epoch, peak RSS).
#
#   PRESET=small benches/run.sh        # the GAT network against PyTorch Geometric
#                                      # (16 x ~20k vertices by default; PRESET=paper
#                                      # MESHES=2 EPOCHS=2 for the paper widths)
#   MODEL=pointnet2 PRESET=cpu benches/run.sh   # PointNet++ / MODEL=pointmlp: PointMLP,
#                                      # against benches/point_twins.py (8 x ~3k vertices)
#
# The GAT twin's venv (torch + torch_geometric from PyPI: ~3 GB of wheels, CUDA builds run
# on CPU) is made once under $VENV; the point twins use .ci/torch-up.sh's.
set -euo pipefail
cd "$(dirname "$0")/.."
MODEL=${MODEL:-gat}
if [ "$MODEL" = gat ]; then
  PRESET=${PRESET:-small} MESHES=${MESHES:-16} VERTICES=${VERTICES:-20000} EPOCHS=${EPOCHS:-3}
  VENV=${VENV:-target/bench-venv}
  if ! "$VENV/bin/python" -c 'import torch, torch_geometric' 2>/dev/null; then
    python3 -m venv "$VENV"
    "$VENV/bin/pip" install --quiet --disable-pip-version-check -r benches/requirements-pyg.txt
  fi
  python="$VENV/bin/python"
else
  PRESET=${PRESET:-cpu} MESHES=${MESHES:-8} VERTICES=${VERTICES:-3000} EPOCHS=${EPOCHS:-3}
  python=$(.ci/torch-up.sh)
fi
export RAYON_NUM_THREADS=2
cargo build --release --quiet
target=${CARGO_TARGET_DIR:-target}
size=(--meshes "$MESHES" --vertices "$VERTICES" --epochs "$EPOCHS")
candle=$("$target/release/hangar" --json bench train --model "$MODEL" --preset "$PRESET" "${size[@]}")
if [ "$MODEL" = gat ]; then
  twin=$("$python" -W ignore benches/pyg_train.py --preset "$PRESET" "${size[@]}" --threads 2)
else
  config=$(mktemp)
  trap 'rm -f "$config"' EXIT
  python3 -c 'import json, sys; json.dump(json.loads(sys.argv[1])["config"], open(sys.argv[2], "w"))' "$candle" "$config"
  twin=$("$python" -W ignore benches/point_twins.py bench --config "$config" "${size[@]}" --threads 2)
fi
echo "candle: $candle"
echo "torch:  $twin"
python3 - "$candle" "$twin" <<'PY'
import json, sys
c, p = json.loads(sys.argv[1]), json.loads(sys.argv[2])
print(f"model {c['kind']}/{c['preset']}; parameters: candle {c['parameters']}, torch {p['parameters']}")
print(f"s/epoch: candle {c['median_seconds_per_epoch']:.2f}, torch {p['median_seconds_per_epoch']:.2f}, "
      f"ratio candle/torch {c['median_seconds_per_epoch'] / p['median_seconds_per_epoch']:.2f}x (target <= 1.0x)")
print(f"peak RSS MiB: candle {c['peak_rss_mib']:.0f}, torch {p['peak_rss_mib']:.0f}, "
      f"ratio {c['peak_rss_mib'] / p['peak_rss_mib']:.2f}x (target < 1.0x)")
PY
