//! The building blocks shared by the networks, written with candle ops that have working
//! gradients (see `../shared/docs/candle-notes.md`): message passing gathers with
//! `index_select` and scatters with `index_add` (never `scatter_add`); the normalisation is
//! written out by hand (candle's fast `layer_norm` and the `LayerNorm` module detach); the
//! stock-op edge softmax subtracts a *detached* per-destination maximum (candle has no
//! segment max; softmax is invariant to it, so the gradient stays exact); dropout masks
//! come from the seeded [`Rng`]. On the CPU the GAT layer runs through the custom ops of
//! [`super::fused`] instead.

use super::data::Graph;
use super::features::Features;
use super::fused::{self, Csr};
use super::params::Params;
use super::rng::Rng;
use super::{Result, SegError};
use candle_core::{DType, Device, Tensor};
use std::sync::Arc;

/// Forward-pass mode: training enables dropout, drawn from `rng`.
pub struct Mode {
    pub train: bool,
    pub rng: Rng,
}

impl Mode {
    pub fn eval() -> Mode {
        Mode { train: false, rng: Rng::new(0) }
    }
}

/// A graph's edges on the device, in destination order, and their CSR/CSC layout for the
/// fused GAT ops (built once per graph, shared by every layer and step).
pub struct GraphT {
    pub n: usize,
    pub src: Tensor,
    pub dst: Tensor,
    pub dst_host: Vec<u32>,
    /// GCN edge weights `1 / sqrt(deg(src) deg(dst))` (self loops counted), `[E, 1]`.
    pub gcn_w: Tensor,
    pub csr: Arc<Csr>,
}

impl GraphT {
    pub fn new(g: &Graph, dtype: DType, device: &Device) -> Result<GraphT> {
        let n = g.nodes();
        let e = g.src.len();
        // `Graph` keeps its edges sorted by destination; a stable sort covers any other input.
        let (src, dst) = if g.dst.windows(2).all(|w| w[0] <= w[1]) {
            (g.src.clone(), g.dst.clone())
        } else {
            let mut order: Vec<usize> = (0..e).collect();
            order.sort_by_key(|&k| g.dst[k]);
            (order.iter().map(|&k| g.src[k]).collect(), order.iter().map(|&k| g.dst[k]).collect())
        };
        let csr = Csr::new(n, &src, &dst).map_err(|m| SegError(format!("{}: {m}", g.path)))?;
        let mut deg = vec![0f64; n];
        for &d in &dst {
            deg[d as usize] += 1.0;
        }
        let w: Vec<f64> =
            src.iter().zip(&dst).map(|(&s, &d)| 1.0 / (deg[s as usize] * deg[d as usize]).sqrt()).collect();
        Ok(GraphT {
            n,
            src: Tensor::from_slice(&src, e, device)?,
            dst: Tensor::from_slice(&dst, e, device)?,
            dst_host: dst,
            gcn_w: Tensor::from_vec(w, (e, 1), device)?.to_dtype(dtype)?,
            csr: Arc::new(csr),
        })
    }
}

/// The faces a forward pass classifies: vertex index columns (and their labels).
pub struct FacesT {
    pub v: [Tensor; 3],
    pub count: usize,
    /// The same faces on the host, for the fused pooling.
    pub index: Arc<super::fused_pool::FaceIndex>,
}

impl FacesT {
    /// The faces `which` of `g` (all faces when `None`).
    pub fn new(g: &Graph, which: Option<&[usize]>, device: &Device) -> Result<FacesT> {
        let idx: Vec<usize> = match which {
            Some(w) => w.to_vec(),
            None => (0..g.faces.len()).collect(),
        };
        let col = |k: usize| -> Result<Tensor> {
            let c: Vec<u32> = idx.iter().map(|&f| g.faces[f][k]).collect();
            Ok(Tensor::from_vec(c, idx.len(), device)?)
        };
        let index = super::fused_pool::FaceIndex::new(g.pos.len(), idx.iter().map(|&f| g.faces[f]).collect())
            .map_err(SegError)?;
        Ok(FacesT { v: [col(0)?, col(1)?, col(2)?], count: idx.len(), index: Arc::new(index) })
    }
}

/// Node positions as an `[N, 3]` tensor.
pub fn positions(pos: &[[f32; 3]], dtype: DType, device: &Device) -> Result<Tensor> {
    let flat: Vec<f32> = pos.iter().flatten().copied().collect();
    Ok(Tensor::from_vec(flat, (pos.len(), 3), device)?.to_dtype(dtype)?)
}

/// A mesh's node features ([`Features`]) as an `[N, dim]` tensor.
pub fn node_features(
    f: Features,
    pos: &[[f32; 3]],
    faces: &[[u32; 3]],
    dtype: DType,
    device: &Device,
) -> Result<Tensor> {
    Ok(Tensor::from_vec(f.compute(pos, faces), (pos.len(), f.dim()), device)?.to_dtype(dtype)?)
}

/// `y = x W + b`, Glorot-uniform `W`, zero `b`.
pub struct Linear {
    w: Tensor,
    b: Tensor,
}

impl Linear {
    pub fn new(p: &mut Params, name: &str, din: usize, dout: usize) -> Result<Linear> {
        Self::scaled(p, name, din, dout, 1.0)
    }

    /// Glorot bound times `scale` (small for layers that should start near zero).
    pub fn scaled(p: &mut Params, name: &str, din: usize, dout: usize, scale: f64) -> Result<Linear> {
        let bound = scale * (6.0 / (din + dout) as f64).sqrt();
        p.scoped(name, |p| Ok(Linear { w: p.uniform("w", &[din, dout], bound)?, b: p.constant("b", &[dout], 0.0)? }))
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let y = x.matmul(&self.w)?;
        if super::fused::supported(&y) && y.rank() == 2 {
            return Ok(super::fused_norm::add_bias(&y, &self.b)?);
        }
        Ok(y.broadcast_add(&self.b)?)
    }
}

/// Normalisation of each feature over all nodes (or faces) of the mesh, with a learned gain
/// and bias: batch normalisation with one mesh as the batch (PointMLP's ResP uses batch
/// norm), using the mesh's own statistics in training and inference alike. Written out so
/// it has a gradient. (A per-node layer norm was tried first: it makes nodes of a mesh in
/// the unit box look alike, since their features share a large common offset, and training
/// stalled.)
pub struct Norm {
    g: Tensor,
    b: Tensor,
}

impl Norm {
    pub fn new(p: &mut Params, name: &str, dim: usize) -> Result<Norm> {
        p.scoped(name, |p| Ok(Norm { g: p.constant("g", &[dim], 1.0)?, b: p.constant("b", &[dim], 0.0)? }))
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        if super::fused::supported(x) && x.rank() == 2 {
            return Ok(super::fused_norm::norm(x, &self.g, &self.b, false)?);
        }
        self.forward_stock(x)
    }

    /// `relu(forward(x))`, in one fused pass on the CPU.
    pub fn forward_relu(&self, x: &Tensor) -> Result<Tensor> {
        if super::fused::supported(x) && x.rank() == 2 {
            return Ok(super::fused_norm::norm(x, &self.g, &self.b, true)?);
        }
        Ok(self.forward_stock(x)?.relu()?)
    }

    /// The same with stock ops (other devices; the reference of the fused op's tests).
    pub fn forward_stock(&self, x: &Tensor) -> Result<Tensor> {
        let mean = x.mean_keepdim(0)?;
        let xc = x.broadcast_sub(&mean)?;
        let var = xc.sqr()?.mean_keepdim(0)?;
        let y = xc.broadcast_div(&(var + super::fused_norm::EPS)?.sqrt()?)?;
        Ok(y.broadcast_mul(&self.g)?.broadcast_add(&self.b)?)
    }
}

/// Linear, normalisation, ReLU.
pub struct Dense {
    fc: Linear,
    norm: Norm,
}

impl Dense {
    pub fn new(p: &mut Params, name: &str, din: usize, dout: usize) -> Result<Dense> {
        p.scoped(name, |p| Self::pre_activation(p, din, dout))
    }

    /// The layer's variables `fc` and `norm` in `p`'s current scope.
    pub fn pre_activation(p: &mut Params, din: usize, dout: usize) -> Result<Dense> {
        Ok(Dense { fc: Linear::new(p, "fc", din, dout)?, norm: Norm::new(p, "norm", dout)? })
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.norm.forward_relu(&self.fc.forward(x)?)
    }

    /// `norm(fc(x))`, the ReLU left to the caller.
    pub fn forward_without_relu(&self, x: &Tensor) -> Result<Tensor> {
        self.norm.forward(&self.fc.forward(x)?)
    }
}

/// PointMLP's residual point block: `relu(x + norm2(fc2(relu(norm1(fc1(x))))))`.
pub struct ResP {
    fc1: Linear,
    n1: Norm,
    fc2: Linear,
    n2: Norm,
}

impl ResP {
    pub fn new(p: &mut Params, name: &str, dim: usize) -> Result<ResP> {
        Self::with_hidden(p, name, dim, dim)
    }

    /// The block with `hidden` features between its two layers (PointMLP's residual
    /// expansion: `hidden = dim * res_expansion`).
    pub fn with_hidden(p: &mut Params, name: &str, dim: usize, hidden: usize) -> Result<ResP> {
        p.scoped(name, |p| {
            Ok(ResP {
                fc1: Linear::new(p, "fc1", dim, hidden)?,
                n1: Norm::new(p, "n1", hidden)?,
                fc2: Linear::new(p, "fc2", hidden, dim)?,
                n2: Norm::new(p, "n2", dim)?,
            })
        })
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let h = self.n1.forward_relu(&self.fc1.forward(x)?)?;
        let h = self.n2.forward(&self.fc2.forward(&h)?)?;
        if fused::supported(x) {
            return Ok(super::fused_norm::add_relu(x, &h)?);
        }
        Ok((x + h)?.relu()?)
    }
}

/// PointNet's transformation network: point-wise layers `k -> w -> 2w`, a max-pool over all
/// nodes, dense layers `2w -> w -> k*k`, the result added to the identity: `A` (k x k); the
/// features are transformed as `x A`. The last layer starts small, so `A` starts near `I`.
pub struct TNet {
    k: usize,
    p1: Dense,
    p2: Dense,
    d1: Linear,
    d2: Linear,
}

impl TNet {
    pub fn new(p: &mut Params, name: &str, k: usize, w: usize) -> Result<TNet> {
        p.scoped(name, |p| {
            Ok(TNet {
                k,
                p1: Dense::new(p, "p1", k, w)?,
                p2: Dense::new(p, "p2", w, 2 * w)?,
                d1: Linear::new(p, "d1", 2 * w, w)?,
                d2: Linear::scaled(p, "d2", w, k * k, 0.05)?,
            })
        })
    }

    /// `(x A, A)`.
    pub fn forward(&self, x: &Tensor) -> Result<(Tensor, Tensor)> {
        let h = self.p2.forward(&self.p1.forward(x)?)?;
        let g = h.max_keepdim(0)?;
        let g = self.d2.forward(&self.d1.forward(&g)?.relu()?)?;
        let eye = Tensor::eye(self.k, x.dtype(), x.device())?;
        let a = (g.reshape((self.k, self.k))? + eye)?;
        Ok((x.matmul(&a)?, a))
    }
}

/// `max(x, 0)`: the fused op on the CPU ([`super::fused_norm::relu`]), else candle's.
pub fn relu(x: &Tensor) -> Result<Tensor> {
    if fused::supported(x) {
        return Ok(super::fused_norm::relu(x)?);
    }
    Ok(x.relu()?)
}

/// `||I - A A^T||_F^2`.
pub fn tnet_regulariser(a: &Tensor) -> Result<Tensor> {
    let k = a.dim(0)?;
    let eye = Tensor::eye(k, a.dtype(), a.device())?;
    Ok((eye - a.matmul(&a.t()?)?)?.sqr()?.sum_all()?)
}

/// The per-destination maximum of `e` (`[E, H]`), detached: `[N, H]`.
fn segment_max_detached(e: &Tensor, dst: &[u32], n: usize) -> Result<Tensor> {
    let h = e.dim(1)?;
    let v: Vec<f64> = e.detach().to_dtype(DType::F64)?.flatten_all()?.to_vec1()?;
    let mut m = vec![f64::NEG_INFINITY; n * h];
    for (i, &d) in dst.iter().enumerate() {
        let row = &mut m[d as usize * h..(d as usize + 1) * h];
        for k in 0..h {
            row[k] = row[k].max(v[i * h + k]);
        }
    }
    for x in m.iter_mut() {
        if !x.is_finite() {
            *x = 0.0;
        }
    }
    Ok(Tensor::from_vec(m, (n, h), e.device())?.to_dtype(e.dtype())?)
}

/// An inverted-dropout mask of `shape` (keep probability `1 - rate`, kept entries scaled by
/// `1 / (1 - rate)`), drawn from the seeded RNG.
pub fn dropout_mask(rng: &mut Rng, shape: (usize, usize), rate: f64, dtype: DType, device: &Device) -> Result<Tensor> {
    let keep = 1.0 - rate;
    let v: Vec<f32> =
        (0..shape.0 * shape.1).map(|_| if rng.uniform() < keep { (1.0 / keep) as f32 } else { 0.0 }).collect();
    Ok(Tensor::from_vec(v, shape, device)?.to_dtype(dtype)?)
}

/// A graph attention layer (Velickovic et al.): `heads` heads of `f` features,
/// concatenated, ELU. Scores `e_ij = LeakyReLU_0.2(a_src . W x_j + a_dst . W x_i)` for each
/// edge `j -> i`, softmax over each node's incoming edges (self loop included), dropout on
/// the attention coefficients in training, `out_i = ELU(sum_j alpha_ij W x_j + b)`. The
/// attention vectors are folded into the projection (`x (W a)`), which is the same math.
pub struct Gat {
    heads: usize,
    f: usize,
    w: Tensor,
    att_src: Tensor,
    att_dst: Tensor,
    bias: Tensor,
    dropout: f64,
}

impl Gat {
    pub fn new(p: &mut Params, name: &str, din: usize, heads: usize, f: usize, dropout: f64) -> Result<Gat> {
        p.scoped(name, |p| {
            let ab = (6.0 / (f + 1) as f64).sqrt();
            Ok(Gat {
                heads,
                f,
                w: p.uniform("w", &[din, heads * f], (6.0 / (din + heads * f) as f64).sqrt())?,
                att_src: p.uniform("att_src", &[heads, f], ab)?,
                att_dst: p.uniform("att_dst", &[heads, f], ab)?,
                bias: p.constant("bias", &[heads * f], 0.0)?,
                dropout,
            })
        })
    }

    pub fn out_dim(&self) -> usize {
        self.heads * self.f
    }

    /// The attention vectors folded into the projection: `[W a_src | W a_dst]`, `[din, 2H]`.
    fn att_weights(&self) -> Result<Tensor> {
        let din = self.w.dim(0)?;
        let w3 = self.w.reshape((din, self.heads, self.f))?;
        let ws = w3.broadcast_mul(&self.att_src.unsqueeze(0)?)?.sum(2)?;
        let wd = w3.broadcast_mul(&self.att_dst.unsqueeze(0)?)?.sum(2)?;
        Ok(Tensor::cat(&[ws, wd], 1)?)
    }

    /// The attention coefficients `[E, H]` (before dropout).
    pub fn attention(&self, x: &Tensor, g: &GraphT) -> Result<Tensor> {
        if !fused::supported(x) {
            return self.attention_stock(x, g);
        }
        let a = x.matmul(&self.att_weights()?)?;
        Ok(fused::seg_softmax(&a, &g.csr, self.heads)?)
    }

    /// [`Gat::attention`] from stock candle ops (any device).
    pub fn attention_stock(&self, x: &Tensor, g: &GraphT) -> Result<Tensor> {
        let a = x.matmul(&self.att_weights()?)?;
        let a_s = a.narrow(1, 0, self.heads)?.contiguous()?;
        let a_d = a.narrow(1, self.heads, self.heads)?.contiguous()?;
        let e = (a_s.index_select(&g.src, 0)? + a_d.index_select(&g.dst, 0)?)?;
        let e = e.maximum(&(&e * 0.2)?)?;
        let m = segment_max_detached(&e, &g.dst_host, g.n)?;
        let p = (e - m.index_select(&g.dst, 0)?)?.exp()?;
        let den = Tensor::zeros((g.n, self.heads), p.dtype(), p.device())?.index_add(&g.dst, &p, 0)?;
        Ok(p.div(&den.index_select(&g.dst, 0)?)?)
    }

    fn dropout(&self, alpha: Tensor, mode: &mut Mode) -> Result<Tensor> {
        if !(mode.train && self.dropout > 0.0) {
            return Ok(alpha);
        }
        let mask = dropout_mask(&mut mode.rng, alpha.dims2()?, self.dropout, alpha.dtype(), alpha.device())?;
        Ok((alpha * mask)?)
    }

    /// The layer through the fused ops ([`fused`]) where they run (CPU, f32/f64), else
    /// [`Gat::forward_stock`]. Both draw the same dropout masks.
    pub fn forward(&self, x: &Tensor, g: &GraphT, mode: &mut Mode) -> Result<Tensor> {
        if !fused::supported(x) {
            return self.forward_stock(x, g, mode);
        }
        let hx = x.matmul(&self.w)?;
        let alpha = self.dropout(self.attention(x, g)?, mode)?;
        let out = fused::aggregate(&alpha, &hx, &g.csr, self.heads)?;
        Ok(fused::bias_elu(&out, &self.bias)?)
    }

    /// The same layer from stock candle ops: on devices the fused ops do not cover, and as
    /// the reference the tests hold the fused path to. Stores `[E, H*F]` messages.
    pub fn forward_stock(&self, x: &Tensor, g: &GraphT, mode: &mut Mode) -> Result<Tensor> {
        let hx = x.matmul(&self.w)?;
        let alpha = self.dropout(self.attention_stock(x, g)?, mode)?;
        let e = alpha.dim(0)?;
        let msg = hx.index_select(&g.src, 0)?.reshape((e, self.heads, self.f))?.broadcast_mul(&alpha.unsqueeze(2)?)?;
        let msg = msg.reshape((e, self.heads * self.f))?;
        let out = Tensor::zeros((g.n, self.heads * self.f), msg.dtype(), msg.device())?.index_add(&g.dst, &msg, 0)?;
        Ok(out.broadcast_add(&self.bias)?.elu(1.0)?)
    }
}

/// Per face, the features of its three vertices pooled by min, mean and max, concatenated
/// in that order: `[F, 3 d]`.
pub fn face_pool(h: &Tensor, faces: &FacesT) -> Result<Tensor> {
    if fused::supported(h) {
        return Ok(super::fused_pool::face_pool(h, &faces.index)?);
    }
    face_pool_stock(h, faces)
}

/// [`face_pool`] from stock candle ops (any device).
pub fn face_pool_stock(h: &Tensor, faces: &FacesT) -> Result<Tensor> {
    let v0 = h.index_select(&faces.v[0], 0)?;
    let v1 = h.index_select(&faces.v[1], 0)?;
    let v2 = h.index_select(&faces.v[2], 0)?;
    let min = v0.minimum(&v1)?.minimum(&v2)?;
    let max = v0.maximum(&v1)?.maximum(&v2)?;
    let mean = ((v0 + v1)? + v2)?.affine(1.0 / 3.0, 0.0)?;
    Ok(Tensor::cat(&[min, mean, max], 1)?)
}

/// An MLP: `Dense` hidden layers, then a linear layer to `out` scores.
pub struct Mlp {
    hidden: SharedMlp,
    last: Linear,
}

impl Mlp {
    pub fn new(p: &mut Params, name: &str, din: usize, hidden: &[usize], out: usize) -> Result<Mlp> {
        p.scoped(name, |p| {
            let hidden = SharedMlp::layers(p, "h", din, hidden)?;
            Ok(Mlp { last: Linear::new(p, "out", hidden.out_dim(din), out)?, hidden })
        })
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.last.forward(&self.hidden.forward(x)?)
    }
}

/// [`Dense`] layers of the given widths (Linear, norm over the rows, ReLU): an [`Mlp`]'s
/// hidden layers, and the point networks' shared MLPs.
pub struct SharedMlp {
    layers: Vec<Dense>,
    out: Option<usize>,
}

impl SharedMlp {
    /// The layers `name.l0`, `name.l1`, ...
    pub fn new(p: &mut Params, name: &str, din: usize, widths: &[usize]) -> Result<SharedMlp> {
        p.scoped(name, |p| Self::layers(p, "l", din, widths))
    }

    /// The layers `{prefix}0`, `{prefix}1`, ... in `p`'s current scope.
    pub fn layers(p: &mut Params, prefix: &str, din: usize, widths: &[usize]) -> Result<SharedMlp> {
        let mut d = din;
        let mut layers = Vec::new();
        for (i, &w) in widths.iter().enumerate() {
            layers.push(Dense::new(p, &format!("{prefix}{i}"), d, w)?);
            d = w;
        }
        Ok(SharedMlp { layers, out: widths.last().copied() })
    }

    /// The width of what [`SharedMlp::forward`] returns for `din`-wide input.
    pub fn out_dim(&self, din: usize) -> usize {
        self.out.unwrap_or(din)
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut h = x.clone();
        for l in &self.layers {
            h = l.forward(&h)?;
        }
        Ok(h)
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use candle_core::Var;
    use hangar_geometry::mesh::TriMesh;

    /// A small closed mesh: an octahedron (6 nodes, 8 faces, 12 edges).
    pub(crate) fn octa() -> Graph {
        let m = TriMesh {
            positions: vec![
                [1.0, 0.0, 0.0],
                [-1.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                [0.0, -1.0, 0.0],
                [0.0, 0.0, 1.0],
                [0.0, 0.0, -1.0],
            ],
            triangles: vec![[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]],
            face_group: vec![0, 1, 2, 3, 0, 1, 2, 3],
            groups: vec!["fuselage".into(), "stabilizer".into(), "engine".into(), "wing".into()],
        };
        Graph::from_mesh(&m, "octa-v000.obj")
    }

    pub(crate) fn rand_tensor(rng: &mut Rng, shape: (usize, usize)) -> Tensor {
        let v: Vec<f64> = (0..shape.0 * shape.1).map(|_| rng.range(-1.0, 1.0)).collect();
        Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
    }

    /// Central differences of `loss` against every entry of every var, compared with the
    /// backward pass.
    pub(crate) fn check_grads(vars: &[(String, Var)], loss: &dyn Fn() -> Tensor) {
        let l = loss();
        let grads = l.backward().unwrap();
        let eps = 1e-6;
        for (name, v) in vars {
            let g = grads.get(v).unwrap_or_else(|| panic!("{name}: no gradient"));
            let ga: Vec<f64> = g.flatten_all().unwrap().to_vec1().unwrap();
            let base: Vec<f64> = v.as_tensor().flatten_all().unwrap().to_vec1().unwrap();
            let scale = ga.iter().fold(0f64, |a, b| a.max(b.abs())).max(1e-3);
            for i in 0..base.len() {
                let at = |d: f64| {
                    let mut b = base.clone();
                    b[i] += d;
                    v.set(&Tensor::from_vec(b, v.shape(), &Device::Cpu).unwrap()).unwrap();
                    loss().to_scalar::<f64>().unwrap()
                };
                let num = (at(eps) - at(-eps)) / (2.0 * eps);
                v.set(&Tensor::from_vec(base.clone(), v.shape(), &Device::Cpu).unwrap()).unwrap();
                assert!((num - ga[i]).abs() <= 1e-5 * scale + 1e-7, "{name}[{i}]: numeric {num}, backward {}", ga[i]);
            }
        }
    }

    /// The stock-op reference path (the fused path has its own check in `fused`).
    #[test]
    fn gat_layer_matches_finite_differences() {
        let g = octa();
        let gt = GraphT::new(&g, DType::F64, &Device::Cpu).unwrap();
        let mut p = Params::new(5, DType::F64, Device::Cpu);
        let l1 = Gat::new(&mut p, "g1", 3, 3, 2, 0.0).unwrap();
        let l2 = Gat::new(&mut p, "g2", 6, 2, 2, 0.0).unwrap();
        // Sharpen the attention so the softmax is far from uniform.
        for (k, v) in &p.vars {
            if k.contains("att") {
                v.set(&(v.as_tensor() * 3.0).unwrap()).unwrap();
            }
        }
        let mut rng = Rng::new(9);
        let x = Var::from_tensor(&rand_tensor(&mut rng, (6, 3))).unwrap();
        let r = rand_tensor(&mut rng, (6, 4));
        let mut vars: Vec<(String, Var)> = p.vars.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
        vars.push(("x".into(), x.clone()));
        let loss = || {
            let mut mode = Mode::eval();
            let h = l1.forward_stock(x.as_tensor(), &gt, &mut mode).unwrap();
            let h = l2.forward_stock(&h, &gt, &mut mode).unwrap();
            (h * &r).unwrap().sum_all().unwrap()
        };
        let t = std::time::Instant::now();
        check_grads(&vars, &loss);
        assert!(t.elapsed().as_secs_f64() < 1.0, "gradient check took {:?}", t.elapsed());
        // The attention of each node sums to one over its incoming edges.
        let a = l1.attention_stock(x.as_tensor(), &gt).unwrap();
        let s = Tensor::zeros((6, 3), DType::F64, &Device::Cpu).unwrap().index_add(&gt.dst, &a, 0).unwrap();
        for v in s.flatten_all().unwrap().to_vec1::<f64>().unwrap() {
            assert!((v - 1.0).abs() < 1e-12);
        }
    }

    #[test]
    fn tnet_regulariser_and_pooling_match_finite_differences() {
        let g = octa();
        let mut p = Params::new(6, DType::F64, Device::Cpu);
        let tnet = TNet::new(&mut p, "t", 3, 4).unwrap();
        let resp = ResP::new(&mut p, "r", 3).unwrap();
        let faces = FacesT::new(&g, None, &Device::Cpu).unwrap();
        let mut rng = Rng::new(3);
        let x = Var::from_tensor(&rand_tensor(&mut rng, (6, 3))).unwrap();
        let r = rand_tensor(&mut rng, (8, 9));
        let mut vars: Vec<(String, Var)> = p.vars.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
        vars.push(("x".into(), x.clone()));
        let loss = || {
            let (h, a) = tnet.forward(x.as_tensor()).unwrap();
            let h = resp.forward(&h).unwrap();
            let pooled = face_pool(&h, &faces).unwrap();
            ((pooled * &r).unwrap().sum_all().unwrap() + tnet_regulariser(&a).unwrap()).unwrap()
        };
        check_grads(&vars, &loss);
        // Pooling is invariant to the order of a face's vertices.
        let h = x.as_tensor();
        let mut g2 = g.clone();
        for f in g2.faces.iter_mut() {
            f.rotate_left(1);
            f.swap(0, 1);
        }
        let f2 = FacesT::new(&g2, None, &Device::Cpu).unwrap();
        let d = (face_pool(h, &faces).unwrap() - face_pool(h, &f2).unwrap()).unwrap().abs().unwrap();
        assert!(d.max_all().unwrap().to_scalar::<f64>().unwrap() < 1e-12);
        // The regulariser is zero for an orthogonal matrix.
        let q = Tensor::from_vec(vec![0.0, 1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 1.0], (3, 3), &Device::Cpu).unwrap();
        assert!(tnet_regulariser(&q).unwrap().to_scalar::<f64>().unwrap().abs() < 1e-12);
    }
}
