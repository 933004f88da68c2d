//! Sampling and grouping for the point networks ([`super::pointnet2`], [`super::pointmlp`]):
//! farthest-point sampling, ball query, k nearest neighbours and the 3-NN interpolation
//! weights. They make indices and weights, not gradients (positions are inputs), so they are
//! host code over the step's positions; the network gathers with `index_select`, whose
//! backward candle has.
//!
//! Every result is a pure function of the positions, with ties broken by the lower index,
//! so the PyTorch twin (`benches/point_twins.py`) and any thread count make the same picks:
//! distances are squared Euclidean in f64, summed over x, y, z in that order. None depends
//! on the order of the points but through exact ties, so a mesh's vertex order (arbitrary
//! in an OBJ file) does not change what the networks see:
//! - FPS starts at the point farthest from the points' mean and takes, each time, the point
//!   farthest from those taken (the authors start at point 0 or at random).
//! - Ball query: per centre the `k` nearest points closer than `radius`, by (distance,
//!   index), the list padded with the nearest (the centre itself, when it is a point); the
//!   authors take the first `k` in index order.
//! - k-NN: the `k` nearest, by (distance, index).
//!
//! The queries run over a uniform grid of cells (a bucket per cell), so a ball query visits
//! 27 cells rather than every point; the tests hold each to a brute-force reference.

/// Squared distance in f64, summed in axis order (the twin does the same).
pub fn dist2(a: &[f32; 3], b: &[f32; 3]) -> f64 {
    let d = |k: usize| a[k] as f64 - b[k] as f64;
    d(0) * d(0) + d(1) * d(1) + d(2) * d(2)
}

/// `m` indices of `pos` by farthest-point sampling from the point farthest from their mean
/// (every point when `m >= pos.len()`).
pub fn farthest_points(pos: &[[f32; 3]], m: usize) -> Vec<u32> {
    let n = pos.len();
    let m = m.min(n);
    let mut taken = Vec::with_capacity(m);
    if m == 0 {
        return taken;
    }
    let mut mean = [0f64; 3];
    for p in pos {
        for k in 0..3 {
            mean[k] += p[k] as f64 / n as f64;
        }
    }
    let mean = mean.map(|v| v as f32);
    let mut last = 0usize;
    for (i, p) in pos.iter().enumerate() {
        if dist2(p, &mean) > dist2(&pos[last], &mean) {
            last = i;
        }
    }
    let mut near = vec![f64::INFINITY; n];
    taken.push(last as u32);
    while taken.len() < m {
        let (mut best, mut best_d) = (0usize, -1.0f64);
        for (i, p) in pos.iter().enumerate() {
            let d = dist2(p, &pos[last]);
            if d < near[i] {
                near[i] = d;
            }
            if near[i] > best_d {
                best_d = near[i];
                best = i;
            }
        }
        last = best;
        taken.push(best as u32);
    }
    taken
}

/// A uniform grid over a point set: each point in the cell of its `floor(x / cell)`.
struct Grid {
    cell: f64,
    lo: [i64; 3],
    dims: [i64; 3],
    /// Bucket `c` is `order[start[c]..start[c + 1]]`, point indices ascending.
    start: Vec<usize>,
    order: Vec<u32>,
}

impl Grid {
    fn new(pos: &[[f32; 3]], cell: f64) -> Grid {
        let cell = if cell.is_finite() && cell > 0.0 { cell } else { 1.0 };
        let key = |p: &[f32; 3], k: usize| (p[k] as f64 / cell).floor() as i64;
        let mut lo = [i64::MAX; 3];
        let mut hi = [i64::MIN; 3];
        for p in pos {
            for k in 0..3 {
                lo[k] = lo[k].min(key(p, k));
                hi[k] = hi[k].max(key(p, k));
            }
        }
        if pos.is_empty() {
            (lo, hi) = ([0; 3], [0; 3]);
        }
        // A degenerate spread (one huge coordinate) must not make a huge table.
        let dims = [0, 1, 2].map(|k| (hi[k] - lo[k] + 1).clamp(1, 256));
        let mut g = Grid { cell, lo, dims, start: vec![], order: vec![] };
        let cells = (dims[0] * dims[1] * dims[2]) as usize;
        let mut count = vec![0usize; cells + 1];
        let ids: Vec<usize> = pos.iter().map(|p| g.cell_of(p)).collect();
        for &c in &ids {
            count[c + 1] += 1;
        }
        for c in 0..cells {
            count[c + 1] += count[c];
        }
        let mut fill = count.clone();
        let mut order = vec![0u32; pos.len()];
        for (i, &c) in ids.iter().enumerate() {
            order[fill[c]] = i as u32;
            fill[c] += 1;
        }
        g.start = count;
        g.order = order;
        g
    }

    fn coord(&self, p: &[f32; 3], k: usize) -> i64 {
        ((p[k] as f64 / self.cell).floor() as i64 - self.lo[k]).clamp(0, self.dims[k] - 1)
    }

    fn cell_of(&self, p: &[f32; 3]) -> usize {
        let c = [0, 1, 2].map(|k| self.coord(p, k));
        ((c[0] * self.dims[1] + c[1]) * self.dims[2] + c[2]) as usize
    }

    /// Every point in the cells within `ring` cells of `q`'s (a cube), in no set order.
    fn visit(&self, q: &[f32; 3], ring: i64, f: &mut impl FnMut(u32)) {
        let c = [0, 1, 2].map(|k| self.coord(q, k));
        let range = |k: usize| (c[k] - ring).max(0)..=(c[k] + ring).min(self.dims[k] - 1);
        for x in range(0) {
            for y in range(1) {
                for z in range(2) {
                    let id = ((x * self.dims[1] + y) * self.dims[2] + z) as usize;
                    for &i in &self.order[self.start[id]..self.start[id + 1]] {
                        f(i);
                    }
                }
            }
        }
    }

    /// How many rings reach every cell from any other.
    fn rings(&self) -> i64 {
        self.dims.iter().copied().max().unwrap_or(1)
    }
}

/// For each of `centres`, `k` indices into `pos`: the `k` nearest closer than `radius`, by
/// (distance, index), padded with the nearest; `[centres * k]`. A centre with no point that
/// close (not one of `pos`) gets its nearest point.
pub fn ball_query(pos: &[[f32; 3]], centres: &[[f32; 3]], radius: f64, k: usize) -> Vec<u32> {
    let grid = Grid::new(pos, radius);
    let r2 = radius * radius;
    let mut out = Vec::with_capacity(centres.len() * k);
    let mut found: Vec<(f64, u32)> = Vec::new();
    for c in centres {
        found.clear();
        grid.visit(c, 1, &mut |i| {
            let d = dist2(&pos[i as usize], c);
            if d < r2 {
                found.push((d, i));
            }
        });
        found.sort_unstable_by(by_distance);
        found.truncate(k);
        if found.is_empty() {
            found.extend(knn(pos, std::slice::from_ref(c), 1).into_iter().map(|i| (0.0, i)));
        }
        let nearest = found.first().map_or(0, |f| f.1);
        out.extend(found.iter().map(|f| f.1));
        out.extend(std::iter::repeat_n(nearest, k - found.len()));
    }
    out
}

/// (distance, index) ascending.
fn by_distance(a: &(f64, u32), b: &(f64, u32)) -> std::cmp::Ordering {
    a.0.total_cmp(&b.0).then(a.1.cmp(&b.1))
}

/// For each query, the `k` points of `pos` nearest it, by (distance, index);
/// `[queries * k]`. `k` must not exceed `pos.len()`.
pub fn knn(pos: &[[f32; 3]], queries: &[[f32; 3]], k: usize) -> Vec<u32> {
    let k = k.min(pos.len());
    // About two points a cell.
    let (lo, hi) = bounds(pos);
    let extent = (0..3).map(|a| hi[a] - lo[a]).fold(0.0, f64::max).max(1e-9);
    let cell = extent * (2.0 / pos.len().max(1) as f64).cbrt();
    let grid = Grid::new(pos, cell);
    let mut out = Vec::with_capacity(queries.len() * k);
    let mut cand: Vec<(f64, u32)> = Vec::new();
    for q in queries {
        // Ring r holds every point within r cells' distance of q's cell; those k nearest
        // among the points seen are final once the k-th is within (r) cells of q.
        let mut ring = 1;
        loop {
            cand.clear();
            grid.visit(q, ring, &mut |i| cand.push((dist2(&pos[i as usize], q), i)));
            cand.sort_unstable_by(by_distance);
            let reach = ring as f64 * grid.cell;
            if ring >= grid.rings() || (cand.len() >= k && cand[k - 1].0 < reach * reach) {
                break;
            }
            ring *= 2;
        }
        out.extend(cand[..k].iter().map(|c| c.1));
    }
    out
}

fn bounds(pos: &[[f32; 3]]) -> ([f64; 3], [f64; 3]) {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in pos {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k] as f64);
            hi[k] = hi[k].max(p[k] as f64);
        }
    }
    (lo, hi)
}

/// 3-NN interpolation from `known` onto `queries`: per query its (up to) 3 nearest known
/// points and weights `w_i = (1 / (d_i² + 1e-8)) / sum_j (1 / (d_j² + 1e-8))` (PointNet++'s
/// inverse squared distance). Index and weight lists are `[queries * 3]`; with fewer than 3
/// known points the missing ones repeat the nearest with weight 0.
pub fn three_nn(known: &[[f32; 3]], queries: &[[f32; 3]]) -> (Vec<u32>, Vec<f32>) {
    let k = known.len().min(3);
    let near = knn(known, queries, k);
    let mut idx = Vec::with_capacity(queries.len() * 3);
    let mut w = Vec::with_capacity(queries.len() * 3);
    for (q, nn) in queries.iter().zip(near.chunks(k.max(1))) {
        let recip: Vec<f64> = nn.iter().map(|&i| 1.0 / (dist2(&known[i as usize], q) + 1e-8)).collect();
        let total: f64 = recip.iter().sum();
        for j in 0..3 {
            match nn.get(j) {
                Some(&i) => {
                    idx.push(i);
                    w.push((recip[j] / total) as f32);
                }
                None => {
                    idx.push(nn.first().copied().unwrap_or(0));
                    w.push(0.0);
                }
            }
        }
    }
    (idx, w)
}

/// The positions of `idx` in `pos`.
pub fn pick(pos: &[[f32; 3]], idx: &[u32]) -> Vec<[f32; 3]> {
    idx.iter().map(|&i| pos[i as usize]).collect()
}

#[cfg(test)]
#[path = "point_ops_tests.rs"]
mod tests;
