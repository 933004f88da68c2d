"""PyTorch twins of hangar's point segmenters: `crates/seg/src/pointnet2.rs` (PointNet++)
and `crates/seg/src/pointmlp.rs` (PointMLP), built from the same `config.json` model
section, with the same variable names, and the same sampling and grouping rules
(`crates/seg/src/point_ops.rs`: FPS from the point farthest from the mean, ball query as the
k nearest within the radius, k-NN and 3-NN by (distance, index), distances in float64).

Two uses:

  python point_twins.py check DIR
      DIR holds config.json (a ModelConfig), model.safetensors (hangar's weights) and
      input.json ({"pos": [[x, y, z]...], "x": [[features]...]}); writes DIR/twin.json
      ({"scores": per-vertex scores}) in eval mode. crates/seg/tests/point_twins.rs compares
      it with hangar's own forward.

  python point_twins.py bench --config MODEL.json --meshes 8 --vertices 3000 --epochs 3 --threads 2
      builds the network MODEL.json describes (`hangar --json bench train`'s `config`),
      trains it on the synthetic tubes (benches/synthetic.py) like `hangar bench train`
      (without its augmentation) and prints one JSON line: {"model", "preset", "parameters", "torch", "seconds_per_epoch",
      "median_seconds_per_epoch", "peak_rss_mib"}. benches/run.sh prints both sides.
"""
import argparse, json, os, resource, sys, time

import numpy as np
import torch
import torch.nn.functional as F

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from synthetic import tube  # noqa: E402

EPS = 1e-5  # crates/seg/src/fused_norm.rs::EPS
DTYPE = torch.float32  # check's input.json may ask for float64


# ---- sampling and grouping (float64, ties to the lower index) ----

def dist2(a, b):
    """[n, m] squared distances, summed x, y, z in that order like point_ops::dist2."""
    d = a.double()[:, None, :] - b.double()[None, :, :]
    return d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1] + d[..., 2] * d[..., 2]


def farthest_points(pos, m):
    n = len(pos)
    m = min(m, n)
    mean = np.cumsum(pos.double().numpy() / n, axis=0)[-1]  # sequential, like the Rust loop
    mean = torch.tensor(mean, dtype=torch.float32)[None, :]
    last = int(torch.argmax(dist2(pos, mean)[:, 0]))
    taken = [last]
    near = torch.full((n,), float("inf"), dtype=torch.float64)
    while len(taken) < m:
        near = torch.minimum(near, dist2(pos, pos[last:last + 1])[:, 0])
        last = int(torch.argmax(near))
        taken.append(last)
    return torch.tensor(taken, dtype=torch.long)


def sorted_rows(d):
    """Per row, column indices by (distance, index)."""
    return torch.sort(d, dim=1, stable=True).indices


def knn(pos, queries, k):
    return sorted_rows(dist2(queries, pos))[:, :min(k, len(pos))]


def ball_query(pos, centres, radius, k):
    d = dist2(centres, pos)
    order = sorted_rows(d)[:, :k]
    inside = torch.gather(d, 1, order) < radius * radius
    nearest = order[:, :1].expand_as(order)
    return torch.where(inside, order, nearest)


def three_nn(known, queries):
    k = min(3, len(known))
    idx = knn(known, queries, k)
    recip = 1.0 / (torch.gather(dist2(queries, known), 1, idx) + 1e-8)
    w = (recip / recip.sum(1, keepdim=True)).float().to(DTYPE)
    if k < 3:
        idx = torch.cat([idx, idx[:, :1].expand(-1, 3 - k)], 1)
        w = torch.cat([w, torch.zeros(len(w), 3 - k, dtype=DTYPE)], 1)
    return idx, w


# ---- layers, by hangar's variable names ----

class Weights:
    """The variables, by name; `make` creates one (bench) or takes it from a checkpoint."""

    def __init__(self, loaded=None, seed=1):
        self.loaded, self.vars, self.gen = loaded, {}, torch.Generator().manual_seed(seed)

    def make(self, name, shape, kind):
        if self.loaded is not None:
            t = self.loaded[name].to(DTYPE).clone()
            assert list(t.shape) == list(shape), f"{name}: {list(t.shape)} vs {shape}"
        elif kind == "glorot":
            bound = (6.0 / (shape[0] + shape[1])) ** 0.5
            t = (torch.rand(shape, generator=self.gen) * 2 - 1) * bound
        else:
            t = torch.full(shape, float(kind))
        self.vars[name] = t.requires_grad_(True)
        return self.vars[name]


def linear(w, name, din, dout):
    W, b = w.make(f"{name}.w", [din, dout], "glorot"), w.make(f"{name}.b", [dout], 0.0)
    return lambda x: x @ W + b


def norm(w, name, dim):
    g, b = w.make(f"{name}.g", [dim], 1.0), w.make(f"{name}.b", [dim], 0.0)

    def f(x):
        xc = x - x.mean(0, keepdim=True)
        return xc / torch.sqrt((xc * xc).mean(0, keepdim=True) + EPS) * g + b
    return f


def dense(w, name, din, dout):
    fc, n = linear(w, f"{name}.fc", din, dout), norm(w, f"{name}.norm", dout)
    return lambda x: torch.relu(n(fc(x)))


def context_dense(w, name, din, dg, dout):
    fc, n = linear(w, f"{name}.fc", din, dout), norm(w, f"{name}.norm", dout)
    C = w.make(f"{name}.context", [dg, dout], "glorot")
    return lambda x, g: torch.relu(n(fc(x)) + g @ C)


def resp(w, name, dim, hidden):
    fc1, n1 = linear(w, f"{name}.fc1", dim, hidden), norm(w, f"{name}.n1", hidden)
    fc2, n2 = linear(w, f"{name}.fc2", hidden, dim), norm(w, f"{name}.n2", dim)
    return lambda x: torch.relu(x + n2(fc2(torch.relu(n1(fc1(x))))))


def shared_mlp(w, name, din, widths):
    layers = []
    for i, width in enumerate(widths):
        layers.append(dense(w, f"{name}.l{i}", din, width))
        din = width

    def f(x):
        for layer in layers:
            x = layer(x)
        return x
    return f


def group_max(h, k):
    return h.reshape(-1, k, h.shape[1]).max(1).values


def interpolate(h, idx, wts):
    return (h[idx.reshape(-1)] * wts.reshape(-1, 1)).reshape(-1, 3, h.shape[1]).sum(1)


def dropout(h, rate, train):
    return F.dropout(h, rate, training=train) if rate > 0 else h


# ---- the two networks ----

def pointnet2(w, cfg, features, classes):
    dims, sa = [features], []
    for i, lvl in enumerate(cfg["levels"]):
        sa.append(shared_mlp(w, f"sa{i}", 3 + dims[i], lvl["widths"]))
        dims.append(lvl["widths"][-1] if lvl["widths"] else dims[i])
    glob = shared_mlp(w, "global", 3 + dims[-1], cfg["global"])
    g_dim = cfg["global"][-1] if cfg["global"] else dims[-1]
    first = cfg["propagate"][0]
    global_in = context_dense(w, "fp0.in", dims[-1], g_dim, first[0])
    fp, coarse = [shared_mlp(w, "fp0", first[0], first[1:])], first[-1]
    for i, widths in enumerate(cfg["propagate"][1:], 1):
        skip = dims[len(dims) - 1 - i]
        fp.append(shared_mlp(w, f"fp{i}", skip + coarse, widths))
        coarse = widths[-1]
    head, out = dense(w, "head", coarse, cfg["head"]), linear(w, "out", cfg["head"], classes)

    def forward(x, pos, train=False):
        levels, feats = [pos], [x]
        for lvl, mlp in zip(cfg["levels"], sa):
            below = levels[-1]
            centres = below[farthest_points(below, lvl["centres"])]
            members = ball_query(below, centres, lvl["radius"], lvl["neighbours"]).reshape(-1)
            rel = (below[members] - centres.repeat_interleave(lvl["neighbours"], 0)).to(DTYPE)
            h = torch.cat([rel, feats[-1][members]], 1)
            feats.append(group_max(mlp(h), lvl["neighbours"]))
            levels.append(centres)
        g = glob(torch.cat([levels[-1].to(DTYPE), feats[-1]], 1)).max(0, keepdim=True).values
        h = fp[0](global_in(feats[-1], g))
        for i in range(1, len(fp)):
            fine, coarse_pos = levels[len(levels) - 1 - i], levels[len(levels) - i]
            idx, wts = three_nn(coarse_pos, fine)
            h = fp[i](torch.cat([feats[len(levels) - 1 - i], interpolate(h, idx, wts)], 1))
        return out(dropout(head(h), cfg["dropout"], train))
    return forward


def pointmlp(w, cfg, features, classes):
    embed = dense(w, "embed", features, cfg["embed"])
    hidden = lambda d: max(int(round(d * cfg["res_expansion"])), 1)  # noqa: E731
    dims, stages = [cfg["embed"]], []
    for i, s in enumerate(cfg["stages"]):
        d, p = dims[i], f"stage{i}"
        stages.append(dict(
            alpha=w.make(f"{p}.alpha", [d], 1.0), beta=w.make(f"{p}.beta", [d], 0.0),
            transfer=dense(w, f"{p}.transfer", 2 * d, s["width"]),
            pre=[resp(w, f"{p}.pre{j}", s["width"], hidden(s["width"])) for j in range(s["pre_blocks"])],
            pos=[resp(w, f"{p}.pos{j}", s["width"], hidden(s["width"])) for j in range(s["pos_blocks"])],
            glob=dense(w, f"{p}.global", s["width"], cfg["global"])))
        dims.append(s["width"])
    coarse, ups = dims[-1], []
    for i, width in enumerate(cfg["decoder"]):
        skip = dims[len(dims) - 2 - i]
        ups.append((dense(w, f"up{i}.fuse", skip + coarse, width),
                    [resp(w, f"up{i}.block{j}", width, hidden(width)) for j in range(cfg["decoder_blocks"])]))
        coarse = width
    glob = linear(w, "global", cfg["global"] * len(cfg["stages"]), cfg["global"])
    head = context_dense(w, "head", coarse, cfg["global"], cfg["head"])
    out = linear(w, "out", cfg["head"], classes)

    def forward(x, pos, train=False):
        levels, feats = [pos], [embed(x)]
        for s, layers in zip(cfg["stages"], stages):
            below, f = levels[-1], feats[-1]
            anchors = farthest_points(below, s["centres"])
            k = min(s["neighbours"], len(below))
            members = knn(below, below[anchors], k).reshape(-1)
            anchor = f[anchors.repeat_interleave(k)]
            d = f[members] - anchor
            d = d / (torch.std(d.double()).to(DTYPE) + 1e-5) * layers["alpha"] + layers["beta"]
            h = layers["transfer"](torch.cat([d, anchor], 1))
            for b in layers["pre"]:
                h = b(h)
            h = group_max(h, k)
            for b in layers["pos"]:
                h = b(h)
            feats.append(h)
            levels.append(below[anchors])
        pooled = [layers["glob"](f).max(0, keepdim=True).values for layers, f in zip(stages, feats[1:])]
        g = torch.relu(glob(torch.cat(pooled, 1)))
        h = feats[-1]
        for i, (fuse, blocks) in enumerate(ups):
            fine, coarse_i = len(levels) - 2 - i, len(levels) - 1 - i
            idx, wts = three_nn(levels[coarse_i], levels[fine])
            h = fuse(torch.cat([feats[fine], interpolate(h, idx, wts)], 1))
            for b in blocks:
                h = b(h)
        h = head(h, g)
        return out(dropout(h, cfg["dropout"], train))
    return forward


def build(mc, w):
    kind, features = mc["kind"], 9 if mc.get("features") == "xyz+normal" else 3
    if kind == "pointnet2":
        return pointnet2(w, mc["pointnet2"], features, mc["classes"])
    if kind == "pointmlp":
        return pointmlp(w, mc["pointmlp"], features, mc["classes"])
    raise SystemExit(f"point_twins.py: model kind `{kind}` has no twin here")


def check(d):
    from safetensors.torch import load_file
    global DTYPE
    if json.load(open(os.path.join(d, "input.json"))).get("dtype") == "f64":
        DTYPE = torch.float64
    mc = json.load(open(os.path.join(d, "config.json")))
    loaded = load_file(os.path.join(d, "model.safetensors"))
    w = Weights(loaded)
    net = build(mc, w)
    unused = sorted(set(loaded) - set(w.vars))
    assert not unused, f"variables hangar has and the twin does not use: {unused}"
    inp = json.load(open(os.path.join(d, "input.json")))
    with torch.no_grad():
        s = net(torch.tensor(inp["x"], dtype=DTYPE), torch.tensor(inp["pos"], dtype=torch.float32))
    json.dump({"scores": s.tolist()}, open(os.path.join(d, "twin.json"), "w"))


def bench(a):
    torch.set_num_threads(a.threads)
    torch.manual_seed(1)
    data = [tube(a.vertices, i) for i in range(a.meshes)]
    mc = json.load(open(a.config))
    w = Weights()
    net = build(mc, w)
    opt = torch.optim.Adam(list(w.vars.values()), lr=1e-4)
    secs = []
    for _ in range(a.epochs):
        t0 = time.perf_counter()
        for pos, _ei, faces, labels in data:
            sel = torch.randperm(len(faces))[: a.face_budget] if a.face_budget else torch.arange(len(faces))
            v = net(pos, pos, train=True)
            f = faces[sel]
            loss = F.cross_entropy(v[f[:, 0]] + v[f[:, 1]] + v[f[:, 2]], labels[sel])
            opt.zero_grad()
            loss.backward()
            opt.step()
        secs.append(time.perf_counter() - t0)
    print(json.dumps({"model": mc["kind"], "preset": mc["preset"], "parameters": sum(v.numel() for v in w.vars.values()),
                      "torch": torch.__version__, "seconds_per_epoch": secs,
                      "median_seconds_per_epoch": sorted(secs)[len(secs) // 2],
                      "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}))


def main():
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("check")
    c.add_argument("dir")
    b = sub.add_parser("bench")
    b.add_argument("--config", required=True, help="a ModelConfig JSON (`hangar --json bench train`'s `config`)")
    b.add_argument("--meshes", type=int, default=8); b.add_argument("--vertices", type=int, default=3000)
    b.add_argument("--epochs", type=int, default=3); b.add_argument("--face-budget", type=int, default=20000)
    b.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    if a.cmd == "check":
        check(a.dir)
    else:
        bench(a)


if __name__ == "__main__":
    main()
