"""The synthetic mesh of `crates/seg/src/bench.rs::synthetic_mesh` for the PyTorch twins
(benches/pyg_train.py, benches/point_twins.py): a closed tube of about V nodes with faces
labelled by region. The wobble is not bit-identical to the Rust RNG (same sizes and
topology, which is what the timing depends on)."""
import math

import numpy as np
import torch


def tube(vertices, seed):
    rng = np.random.default_rng(seed)
    cols = max(int(round(math.sqrt(vertices / 4.0))), 4)
    rows = max((vertices - 2) // cols, 2)
    w = rng.uniform(-0.05, 0.05, 6)
    pos = []
    for r in range(rows):
        x = r / (rows - 1)
        for c in range(cols):
            a = 2 * math.pi * c / cols
            rad = 0.15 * (1 + w[0] * math.sin(3 * a) + w[1] * math.cos(2 * math.pi * x))
            pos.append([x, 0.5 + rad * math.cos(a) * (1 + w[2]), 0.5 + rad * math.sin(a)])
    tip = len(pos)
    pos += [[0, 0.5, 0.5], [1, 0.5, 0.5]]
    idx = lambda r, c: r * cols + c % cols
    faces, labels = [], []
    for r in range(rows - 1):
        x = (r + 0.5) / (rows - 1)
        for c in range(cols):
            a = 2 * math.pi * (c + 0.5) / cols
            l = 1 if x > 0.85 else 3 if (0.3 <= x < 0.6 and abs(math.cos(a)) > 0.8) else 2 if 0.2 <= x < 0.3 else 0
            faces += [[idx(r, c), idx(r + 1, c), idx(r + 1, c + 1)], [idx(r, c), idx(r + 1, c + 1), idx(r, c + 1)]]
            labels += [l, l]
    for c in range(cols):
        faces += [[tip, idx(0, c), idx(0, c + 1)], [tip + 1, idx(rows - 1, c + 1), idx(rows - 1, c)]]
        labels += [0, 1]
    faces = np.array(faces)
    und = set()
    for f in faces:
        for k in range(3):
            a, b = int(f[k]), int(f[(k + 1) % 3])
            und.add((min(a, b), max(a, b)))
    e = np.array(sorted(und)).T
    n = len(pos)
    loops = np.arange(n)
    src = np.concatenate([e[0], e[1], loops])
    dst = np.concatenate([e[1], e[0], loops])
    return (torch.tensor(pos, dtype=torch.float32), torch.tensor(np.stack([src, dst])),
            torch.tensor(faces), torch.tensor(labels))
