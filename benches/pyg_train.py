"""PyTorch Geometric twin of hangar's `seg` GAT network, timed on the same synthetic meshes.

Mirrors `crates/seg/src/bench.rs::synthetic_mesh` (closed tube, about V nodes) and
`crates/seg/src/gat.rs` (T-Net, Dense + 2 ResP, T-Net, 4 GATConv, Dense + 2 ResP, T-Net,
min|mean|max face pooling, MLP), the `small` and `paper` presets of `crates/seg/src/model.rs`, and
the training step of `crates/seg/src/train.rs` (cross entropy on a face budget + 0.1 * T-Net
regularisers, Adam). The wobble of the synthetic meshes is not bit-identical to the Rust
RNG (same sizes and topology, which is what the timing depends on).

Usage: python pyg_train.py --preset small --meshes 16 --vertices 20000 --epochs 3 --threads 2
Prints one JSON line: {"preset", "parameters", "torch", "median_seconds_per_epoch",
"seconds_per_epoch", "peak_rss_mib"}. Run it through benches/run.sh, which prints both sides
and the ratio. Not mirrored: hangar's scheduled augmentation (cheap next to the network).
"""
import argparse, json, resource, time

import torch
import torch.nn as nn
import torch.nn.functional as F
from torch_geometric.nn import GATConv

from synthetic import tube

PRESETS = {
    "small": dict(embed=16, heads=2, gat=[16] * 4, post=32, tnet=8, head=[32]),
    "paper": dict(embed=128, heads=8, gat=[64, 64, 128, 128], post=128, tnet=64, head=[512, 1024, 1024]),
}


class Norm(nn.Module):  # per-feature over the mesh's nodes, like crates/seg/src/layers.rs::Norm
    def __init__(s, d):
        super().__init__(); s.g = nn.Parameter(torch.ones(d)); s.b = nn.Parameter(torch.zeros(d))

    def forward(s, x):
        m = x.mean(0, keepdim=True); v = ((x - m) ** 2).mean(0, keepdim=True)
        return (x - m) / torch.sqrt(v + 1e-5) * s.g + s.b


class Dense(nn.Module):
    def __init__(s, i, o):
        super().__init__(); s.fc = nn.Linear(i, o); s.n = Norm(o)

    def forward(s, x):
        return F.relu(s.n(s.fc(x)))


class ResP(nn.Module):
    def __init__(s, d):
        super().__init__(); s.f1 = nn.Linear(d, d); s.n1 = Norm(d); s.f2 = nn.Linear(d, d); s.n2 = Norm(d)

    def forward(s, x):
        return F.relu(x + s.n2(s.f2(F.relu(s.n1(s.f1(x))))))


class TNet(nn.Module):
    def __init__(s, k, w):
        super().__init__(); s.k = k
        s.p1, s.p2 = Dense(k, w), Dense(w, 2 * w); s.d1 = nn.Linear(2 * w, w); s.d2 = nn.Linear(w, k * k)

    def forward(s, x):
        g = s.p2(s.p1(x)).max(0, keepdim=True).values
        a = s.d2(F.relu(s.d1(g))).view(s.k, s.k) + torch.eye(s.k)
        return x @ a, a


class Net(nn.Module):
    def __init__(s, c):
        super().__init__()
        s.t0 = TNet(3, c["tnet"]); s.embed = Dense(3, c["embed"])
        s.prime = nn.ModuleList([ResP(c["embed"]) for _ in range(2)]); s.t1 = TNet(c["embed"], c["tnet"])
        d, s.gats = c["embed"], nn.ModuleList()
        for f in c["gat"]:
            s.gats.append(GATConv(d, f, heads=c["heads"], dropout=0.1, add_self_loops=False)); d = f * c["heads"]
        s.proj = Dense(d, c["post"]); s.post = nn.ModuleList([ResP(c["post"]) for _ in range(2)])
        s.t2 = TNet(c["post"], c["tnet"])
        s.hidden = nn.ModuleList([Dense(i, o) for i, o in zip([3 * c["post"]] + c["head"][:-1], c["head"])])
        s.out = nn.Linear(c["head"][-1], 4)

    def forward(s, x, ei, faces):
        x, a0 = s.t0(x); x = s.embed(x)
        for b in s.prime: x = b(x)
        x, a1 = s.t1(x)
        for g in s.gats: x = F.elu(g(x, ei))
        x = s.proj(x)
        for b in s.post: x = b(x)
        x, a2 = s.t2(x)
        v = [x[faces[:, k]] for k in range(3)]
        f = torch.cat([torch.minimum(torch.minimum(v[0], v[1]), v[2]), (v[0] + v[1] + v[2]) / 3,
                       torch.maximum(torch.maximum(v[0], v[1]), v[2])], 1)
        for h in s.hidden: f = h(f)
        return s.out(f), [a0, a1, a2]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--preset", default="small"); ap.add_argument("--meshes", type=int, default=16)
    ap.add_argument("--vertices", type=int, default=20000); ap.add_argument("--epochs", type=int, default=3)
    ap.add_argument("--face-budget", type=int, default=20000); ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    torch.set_num_threads(a.threads); torch.manual_seed(1)
    data = [tube(a.vertices, i) for i in range(a.meshes)]
    net = Net(PRESETS[a.preset]); opt = torch.optim.Adam(net.parameters(), lr=1e-4)
    secs = []
    for _ in range(a.epochs):
        t0 = time.perf_counter()
        for pos, ei, faces, labels in data:
            sel = torch.randperm(len(faces))[: a.face_budget] if a.face_budget else torch.arange(len(faces))
            logits, mats = net(pos, ei, faces[sel])
            loss = F.cross_entropy(logits, labels[sel])
            for m in mats:
                loss = loss + 0.1 * ((torch.eye(m.shape[0]) - m @ m.T) ** 2).sum()
            opt.zero_grad(); loss.backward(); opt.step()
        secs.append(time.perf_counter() - t0)
    print(json.dumps({"preset": a.preset, "parameters": sum(p.numel() for p in net.parameters()),
                      "torch": torch.__version__, "seconds_per_epoch": secs,
                      "median_seconds_per_epoch": sorted(secs)[len(secs) // 2],
                      "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}))


if __name__ == "__main__":
    main()
