//! Fused CPU kernels of the GAT layer as candle custom ops with hand-written backward passes:
//! the edge softmax ([`seg_softmax`]), the attention-weighted aggregation ([`aggregate`]) and
//! bias + ELU ([`bias_elu`]), over a graph's dst-sorted CSR and by-src CSC ([`Csr`], built
//! once per graph). Why: the stock-op layer stores several `[E, H*F]` tensors forward and
//! backward and is slow; these never store one. They run with rayon over fixed blocks of
//! [`BLOCK`] nodes, each writing only its own rows, so every sum has one fixed order and the
//! results are the same bits whatever the thread count or scheduling. f32 and f64 (for the
//! gradient checks); on other devices the layer uses its stock-op path.

use candle_core::backend::BackendStorage;
use candle_core::{bail, CpuStorage, CustomOp1, CustomOp2, DType, Layout, Shape, Storage, Tensor, WithDType};
use rayon::prelude::*;
use std::sync::Arc;

type CResult<T> = candle_core::Result<T>;

/// Nodes per parallel task (a constant, so the work split never depends on the threads).
pub const BLOCK: usize = 128;

/// LeakyReLU slope of the attention scores.
const SLOPE: f64 = 0.2;

/// A graph's directed edges in destination order (CSR) and their permutation by source (CSC).
#[derive(Debug, Clone, PartialEq)]
pub struct Csr {
    pub n: usize,
    /// Edges `rowptr[i]..rowptr[i + 1]` end at node `i`.
    pub rowptr: Vec<usize>,
    pub src: Vec<u32>,
    pub dst: Vec<u32>,
    /// `by_src[colptr[j]..colptr[j + 1]]`: the edges leaving node `j`, in edge order.
    pub colptr: Vec<usize>,
    pub by_src: Vec<u32>,
}

impl Csr {
    /// From edges sorted by destination; an error if they are not, or name a node >= `n`.
    pub fn new(n: usize, src: &[u32], dst: &[u32]) -> Result<Csr, String> {
        if src.len() != dst.len() {
            return Err(format!("{} sources but {} destinations", src.len(), dst.len()));
        }
        if u32::try_from(src.len()).is_err() {
            return Err(format!("{} edges: at most 2^32 - 1", src.len()));
        }
        if let Some(&bad) = src.iter().chain(dst).find(|&&v| v as usize >= n) {
            return Err(format!("edge to or from node {bad}, but the graph has {n} nodes"));
        }
        if !dst.windows(2).all(|w| w[0] <= w[1]) {
            return Err("edges are not sorted by destination".into());
        }
        let mut rowptr = vec![0usize; n + 1];
        let mut colptr = vec![0usize; n + 1];
        for (&s, &d) in src.iter().zip(dst) {
            rowptr[d as usize + 1] += 1;
            colptr[s as usize + 1] += 1;
        }
        for i in 0..n {
            rowptr[i + 1] += rowptr[i];
            colptr[i + 1] += colptr[i];
        }
        let mut next = colptr[..n].to_vec();
        let mut by_src = vec![0u32; src.len()];
        for (e, &s) in src.iter().enumerate() {
            by_src[next[s as usize]] = e as u32;
            next[s as usize] += 1;
        }
        Ok(Csr { n, rowptr, src: src.to_vec(), dst: dst.to_vec(), colptr, by_src })
    }

    pub fn edges(&self) -> usize {
        self.src.len()
    }

    fn blocks(&self) -> usize {
        self.n.div_ceil(BLOCK)
    }

    /// The nodes of block `b`.
    fn nodes(&self, b: usize) -> std::ops::Range<usize> {
        b * BLOCK..((b + 1) * BLOCK).min(self.n)
    }

    /// `data` (`width` values per edge) cut at the edge ranges of the node blocks.
    fn split_edges<'a, T>(&self, mut data: &'a mut [T], width: usize) -> Vec<&'a mut [T]> {
        (0..self.blocks())
            .map(|b| {
                let r = self.nodes(b);
                let len = (self.rowptr[r.end] - self.rowptr[r.start]) * width;
                let (head, tail) = std::mem::take(&mut data).split_at_mut(len);
                data = tail;
                head
            })
            .collect()
    }
}

/// The float types the kernels run in.
pub trait Real: WithDType {
    fn exp(self) -> Self;
    /// `max(self, 0)` as candle's ReLU computes it (NaN and the sign of zero included).
    fn relu(self) -> Self;
}

impl Real for f32 {
    fn exp(self) -> f32 {
        f32::exp(self)
    }

    fn relu(self) -> f32 {
        self.max(0.0)
    }
}

impl Real for f64 {
    fn exp(self) -> f64 {
        f64::exp(self)
    }

    fn relu(self) -> f64 {
        self.max(0.0)
    }
}

fn zero<T: Real>() -> T {
    T::from_f64(0.0)
}

/// `max(z, SLOPE z)`, as the stock path computes it.
fn leaky<T: Real>(z: T) -> T {
    let s = z * T::from_f64(SLOPE);
    if s > z {
        s
    } else {
        z
    }
}

pub(crate) fn cpu_slice<'a, T: Real>(s: &'a CpuStorage, l: &Layout) -> CResult<&'a [T]> {
    let Some((a, b)) = l.contiguous_offsets() else { bail!("fused GAT op on a non-contiguous tensor") };
    Ok(&s.as_slice::<T>()?[a..b])
}

pub(crate) fn tensor_slice<'a, T: Real>(s: &'a Storage, l: &Layout) -> CResult<&'a [T]> {
    match s {
        Storage::Cpu(c) => cpu_slice(c, l),
        _ => bail!("the fused GAT ops run on the CPU only"),
    }
}

pub(crate) fn dims2(l: &Layout, what: &str) -> CResult<(usize, usize)> {
    match l.dims() {
        &[a, b] => Ok((a, b)),
        d => bail!("{what}: expected a 2-D tensor, got shape {d:?}"),
    }
}

pub(crate) fn cpu_tensor<T: Real>(v: Vec<T>, shape: (usize, usize)) -> CResult<Tensor> {
    Tensor::from_vec(v, shape, &candle_core::Device::Cpu)
}

// ---------------------------------------------------------------------------------------
// Edge softmax

/// The attention coefficients `[E, H]` of node scores `a = [a_src | a_dst]` (`[N, 2H]`):
/// `alpha_e = softmax over the edges into dst(e) of LeakyReLU_0.2(a_src[src(e)] + a_dst[dst(e)])`.
pub fn seg_softmax(a: &Tensor, csr: &Arc<Csr>, heads: usize) -> CResult<Tensor> {
    a.contiguous()?.apply_op1(SegSoftmax { csr: csr.clone(), heads })
}

struct SegSoftmax {
    csr: Arc<Csr>,
    heads: usize,
}

impl SegSoftmax {
    fn fwd<T: Real>(&self, a: &[T]) -> Vec<T> {
        let (c, h) = (&*self.csr, self.heads);
        let mut alpha = vec![zero::<T>(); c.edges() * h];
        c.split_edges(&mut alpha, h).into_par_iter().enumerate().for_each(|(b, out)| {
            let nodes = c.nodes(b);
            let e0 = c.rowptr[nodes.start];
            let (mut m, mut s) = (vec![zero::<T>(); h], vec![zero::<T>(); h]);
            for i in nodes {
                let ad = &a[(2 * i + 1) * h..(2 * i + 2) * h];
                let seg = c.rowptr[i]..c.rowptr[i + 1];
                for (n, e) in seg.clone().enumerate() {
                    let s_row = &a[2 * c.src[e] as usize * h..][..h];
                    let o = &mut out[(e - e0) * h..][..h];
                    for k in 0..h {
                        o[k] = leaky(s_row[k] + ad[k]);
                        if n == 0 || o[k] > m[k] {
                            m[k] = o[k];
                        }
                    }
                }
                s.fill(zero());
                for e in seg.clone() {
                    let o = &mut out[(e - e0) * h..][..h];
                    for k in 0..h {
                        o[k] = (o[k] - m[k]).exp();
                        s[k] += o[k];
                    }
                }
                for e in seg {
                    let o = &mut out[(e - e0) * h..][..h];
                    for k in 0..h {
                        o[k] /= s[k];
                    }
                }
            }
        });
        alpha
    }

    /// `d a` from the scores `a`, the coefficients and their gradient.
    fn bwd_t<T: Real>(&self, a: &[T], alpha: &[T], g: &[T]) -> Vec<T> {
        let (c, h) = (&*self.csr, self.heads);
        let slope = T::from_f64(SLOPE);
        // Per edge, the gradient of the score before the softmax's max-shift, through the
        // LeakyReLU; per destination, its sum (the a_dst part).
        let mut dz = vec![zero::<T>(); c.edges() * h];
        let mut dad = vec![zero::<T>(); c.n * h];
        c.split_edges(&mut dz, h).into_par_iter().zip(dad.par_chunks_mut(BLOCK * h)).enumerate().for_each(
            |(b, (dzb, dadb))| {
                let nodes = c.nodes(b);
                let (e0, i0) = (c.rowptr[nodes.start], nodes.start);
                let mut s = vec![zero::<T>(); h];
                for i in nodes {
                    let ad = &a[(2 * i + 1) * h..(2 * i + 2) * h];
                    let seg = c.rowptr[i]..c.rowptr[i + 1];
                    s.fill(zero());
                    for e in seg.clone() {
                        for k in 0..h {
                            s[k] += alpha[e * h + k] * g[e * h + k];
                        }
                    }
                    let acc = &mut dadb[(i - i0) * h..][..h];
                    for e in seg {
                        let s_row = &a[2 * c.src[e] as usize * h..][..h];
                        for k in 0..h {
                            let d = alpha[e * h + k] * (g[e * h + k] - s[k]);
                            let z = s_row[k] + ad[k];
                            let d = if z * slope > z { d * slope } else { d };
                            dzb[(e - e0) * h + k] = d;
                            acc[k] += d;
                        }
                    }
                }
            },
        );
        let mut da = vec![zero::<T>(); c.n * 2 * h];
        da.par_chunks_mut(BLOCK * 2 * h).enumerate().for_each(|(b, rows)| {
            let nodes = c.nodes(b);
            let j0 = nodes.start;
            for j in nodes {
                let row = &mut rows[(j - j0) * 2 * h..][..2 * h];
                for &e in &c.by_src[c.colptr[j]..c.colptr[j + 1]] {
                    for k in 0..h {
                        row[k] += dz[e as usize * h + k];
                    }
                }
                row[h..].copy_from_slice(&dad[j * h..(j + 1) * h]);
            }
        });
        da
    }

    fn check(&self, l: &Layout) -> CResult<()> {
        let (n, w) = dims2(l, "seg_softmax")?;
        if n != self.csr.n || w != 2 * self.heads {
            bail!("seg_softmax: scores {n} x {w}, expected {} x {}", self.csr.n, 2 * self.heads);
        }
        Ok(())
    }
}

impl CustomOp1 for SegSoftmax {
    fn name(&self) -> &'static str {
        "gat-seg-softmax"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> CResult<(CpuStorage, Shape)> {
        self.check(l)?;
        let shape = Shape::from((self.csr.edges(), self.heads));
        let out = match s {
            CpuStorage::F32(_) => f32::to_cpu_storage_owned(self.fwd(cpu_slice::<f32>(s, l)?)),
            CpuStorage::F64(_) => f64::to_cpu_storage_owned(self.fwd(cpu_slice::<f64>(s, l)?)),
            _ => bail!("seg_softmax: f32 or f64 only, got {:?}", s.dtype()),
        };
        Ok((out, shape))
    }

    fn bwd(&self, arg: &Tensor, res: &Tensor, grad: &Tensor) -> CResult<Option<Tensor>> {
        let grad = grad.contiguous()?;
        let (sa, la) = arg.storage_and_layout();
        let (sr, lr) = res.storage_and_layout();
        let (sg, lg) = grad.storage_and_layout();
        let da = match arg.dtype() {
            DType::F32 => cpu_tensor(
                self.bwd_t::<f32>(tensor_slice(&sa, la)?, tensor_slice(&sr, lr)?, tensor_slice(&sg, lg)?),
                (self.csr.n, 2 * self.heads),
            )?,
            DType::F64 => cpu_tensor(
                self.bwd_t::<f64>(tensor_slice(&sa, la)?, tensor_slice(&sr, lr)?, tensor_slice(&sg, lg)?),
                (self.csr.n, 2 * self.heads),
            )?,
            d => bail!("seg_softmax: f32 or f64 only, got {d:?}"),
        };
        Ok(Some(da))
    }
}

// ---------------------------------------------------------------------------------------
// Aggregation

/// `out[i, h, :] = sum over edges e into i of alpha[e, h] * hx[src(e), h, :]`, with `alpha`
/// `[E, H]` and `hx` `[N, H*F]`; `out` is `[N, H*F]`.
pub fn aggregate(alpha: &Tensor, hx: &Tensor, csr: &Arc<Csr>, heads: usize) -> CResult<Tensor> {
    alpha.contiguous()?.apply_op2(&hx.contiguous()?, Aggregate { csr: csr.clone(), heads })
}

struct Aggregate {
    csr: Arc<Csr>,
    heads: usize,
}

impl Aggregate {
    fn fwd<T: Real>(&self, alpha: &[T], hx: &[T], f: usize) -> Vec<T> {
        let (c, h) = (&*self.csr, self.heads);
        let hf = h * f;
        let mut out = vec![zero::<T>(); c.n * hf];
        out.par_chunks_mut(BLOCK * hf).enumerate().for_each(|(b, rows)| {
            let nodes = c.nodes(b);
            let i0 = nodes.start;
            for i in nodes {
                let row = &mut rows[(i - i0) * hf..][..hf];
                for e in c.rowptr[i]..c.rowptr[i + 1] {
                    let x = &hx[c.src[e] as usize * hf..][..hf];
                    for k in 0..h {
                        let w = alpha[e * h + k];
                        for (o, &v) in row[k * f..(k + 1) * f].iter_mut().zip(&x[k * f..(k + 1) * f]) {
                            *o += v * w;
                        }
                    }
                }
            }
        });
        out
    }

    /// `(d alpha, d hx)`.
    fn bwd_t<T: Real>(&self, alpha: &[T], hx: &[T], g: &[T], f: usize) -> (Vec<T>, Vec<T>) {
        let (c, h) = (&*self.csr, self.heads);
        let hf = h * f;
        let mut dalpha = vec![zero::<T>(); c.edges() * h];
        c.split_edges(&mut dalpha, h).into_par_iter().enumerate().for_each(|(b, out)| {
            let nodes = c.nodes(b);
            let e0 = c.rowptr[nodes.start];
            for i in nodes {
                let gi = &g[i * hf..][..hf];
                for e in c.rowptr[i]..c.rowptr[i + 1] {
                    let x = &hx[c.src[e] as usize * hf..][..hf];
                    for k in 0..h {
                        let mut d = zero::<T>();
                        for (&u, &v) in gi[k * f..(k + 1) * f].iter().zip(&x[k * f..(k + 1) * f]) {
                            d += u * v;
                        }
                        out[(e - e0) * h + k] = d;
                    }
                }
            }
        });
        let mut dhx = vec![zero::<T>(); c.n * hf];
        dhx.par_chunks_mut(BLOCK * hf).enumerate().for_each(|(b, rows)| {
            let nodes = c.nodes(b);
            let j0 = nodes.start;
            for j in nodes {
                let row = &mut rows[(j - j0) * hf..][..hf];
                for &e in &c.by_src[c.colptr[j]..c.colptr[j + 1]] {
                    let e = e as usize;
                    let gd = &g[c.dst[e] as usize * hf..][..hf];
                    for k in 0..h {
                        let w = alpha[e * h + k];
                        for (o, &v) in row[k * f..(k + 1) * f].iter_mut().zip(&gd[k * f..(k + 1) * f]) {
                            *o += v * w;
                        }
                    }
                }
            }
        });
        (dalpha, dhx)
    }

    /// The features per head.
    fn check(&self, la: &Layout, lx: &Layout) -> CResult<usize> {
        let (e, h) = dims2(la, "aggregate (alpha)")?;
        let (n, hf) = dims2(lx, "aggregate (features)")?;
        if e != self.csr.edges() || h != self.heads || n != self.csr.n || hf % self.heads != 0 {
            bail!(
                "aggregate: alpha {e} x {h} and features {n} x {hf} for {} edges, {} nodes, {} heads",
                self.csr.edges(),
                self.csr.n,
                self.heads
            );
        }
        Ok(hf / self.heads)
    }
}

impl CustomOp2 for Aggregate {
    fn name(&self) -> &'static str {
        "gat-aggregate"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> CResult<(CpuStorage, Shape)> {
        let f = self.check(l1, l2)?;
        let shape = Shape::from((self.csr.n, self.heads * f));
        let out = match (s1, s2) {
            (CpuStorage::F32(_), CpuStorage::F32(_)) => {
                f32::to_cpu_storage_owned(self.fwd(cpu_slice::<f32>(s1, l1)?, cpu_slice(s2, l2)?, f))
            }
            (CpuStorage::F64(_), CpuStorage::F64(_)) => {
                f64::to_cpu_storage_owned(self.fwd(cpu_slice::<f64>(s1, l1)?, cpu_slice(s2, l2)?, f))
            }
            _ => bail!("aggregate: f32 or f64 only, both alike, got {:?} and {:?}", s1.dtype(), s2.dtype()),
        };
        Ok((out, shape))
    }

    fn bwd(
        &self,
        alpha: &Tensor,
        hx: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> CResult<(Option<Tensor>, Option<Tensor>)> {
        let grad = grad.contiguous()?;
        let (sa, la) = alpha.storage_and_layout();
        let (sx, lx) = hx.storage_and_layout();
        let (sg, lg) = grad.storage_and_layout();
        let f = self.check(la, lx)?;
        let (e, n, h) = (self.csr.edges(), self.csr.n, self.heads);
        let (da, dx) = match alpha.dtype() {
            DType::F32 => {
                let (da, dx) =
                    self.bwd_t::<f32>(tensor_slice(&sa, la)?, tensor_slice(&sx, lx)?, tensor_slice(&sg, lg)?, f);
                (cpu_tensor(da, (e, h))?, cpu_tensor(dx, (n, h * f))?)
            }
            DType::F64 => {
                let (da, dx) =
                    self.bwd_t::<f64>(tensor_slice(&sa, la)?, tensor_slice(&sx, lx)?, tensor_slice(&sg, lg)?, f);
                (cpu_tensor(da, (e, h))?, cpu_tensor(dx, (n, h * f))?)
            }
            d => bail!("aggregate: f32 or f64 only, got {d:?}"),
        };
        Ok((Some(da), Some(dx)))
    }
}

// ---------------------------------------------------------------------------------------
// Bias + ELU

/// `ELU(x + bias)` for `x` `[N, D]` and `bias` `[D]`.
pub fn bias_elu(x: &Tensor, bias: &Tensor) -> CResult<Tensor> {
    x.contiguous()?.apply_op2(&bias.contiguous()?, BiasElu)
}

struct BiasElu;

impl BiasElu {
    fn fwd<T: Real>(x: &[T], bias: &[T]) -> Vec<T> {
        let d = bias.len();
        let one = T::from_f64(1.0);
        let mut y = x.to_vec();
        y.par_chunks_mut(BLOCK * d).for_each(|rows| {
            for row in rows.chunks_exact_mut(d) {
                for (v, &b) in row.iter_mut().zip(bias) {
                    let u = *v + b;
                    // ELU as candle computes it (the sign bit decides, so -0 takes exp).
                    *v = if u.to_f64().is_sign_positive() { u } else { u.exp() - one };
                }
            }
        });
        y
    }

    /// `(d x, d bias)` from the output `y`: `g * (y > 0 ? 1 : y + 1)` and its column sums,
    /// summed per block and the blocks in order.
    fn bwd_t<T: Real>(y: &[T], g: &[T], d: usize) -> (Vec<T>, Vec<T>) {
        let one = T::from_f64(1.0);
        let mut dx = vec![zero::<T>(); y.len()];
        let partial: Vec<Vec<T>> = dx
            .par_chunks_mut(BLOCK * d)
            .zip(y.par_chunks(BLOCK * d).zip(g.par_chunks(BLOCK * d)))
            .map(|(o, (yb, gb))| {
                let mut s = vec![zero::<T>(); d];
                for ((orow, yrow), grow) in o.chunks_exact_mut(d).zip(yb.chunks_exact(d)).zip(gb.chunks_exact(d)) {
                    for k in 0..d {
                        let v = if yrow[k] > zero() { grow[k] } else { grow[k] * (yrow[k] + one) };
                        orow[k] = v;
                        s[k] += v;
                    }
                }
                s
            })
            .collect();
        let mut db = vec![zero::<T>(); d];
        for p in &partial {
            for (a, &b) in db.iter_mut().zip(p) {
                *a += b;
            }
        }
        (dx, db)
    }

    fn check(lx: &Layout, lb: &Layout) -> CResult<usize> {
        let (_, d) = dims2(lx, "bias_elu")?;
        if lb.dims() != [d] {
            bail!("bias_elu: input of width {d}, bias of shape {:?}", lb.dims());
        }
        Ok(d)
    }
}

impl CustomOp2 for BiasElu {
    fn name(&self) -> &'static str {
        "gat-bias-elu"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> CResult<(CpuStorage, Shape)> {
        Self::check(l1, l2)?;
        let out = match (s1, s2) {
            (CpuStorage::F32(_), CpuStorage::F32(_)) => {
                f32::to_cpu_storage_owned(Self::fwd(cpu_slice::<f32>(s1, l1)?, cpu_slice(s2, l2)?))
            }
            (CpuStorage::F64(_), CpuStorage::F64(_)) => {
                f64::to_cpu_storage_owned(Self::fwd(cpu_slice::<f64>(s1, l1)?, cpu_slice(s2, l2)?))
            }
            _ => bail!("bias_elu: f32 or f64 only, both alike, got {:?} and {:?}", s1.dtype(), s2.dtype()),
        };
        Ok((out, l1.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        _bias: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> CResult<(Option<Tensor>, Option<Tensor>)> {
        let grad = grad.contiguous()?;
        let (n, d) = x.dims2()?;
        let (sy, ly) = res.storage_and_layout();
        let (sg, lg) = grad.storage_and_layout();
        let (dx, db) = match x.dtype() {
            DType::F32 => {
                let (dx, db) = Self::bwd_t::<f32>(tensor_slice(&sy, ly)?, tensor_slice(&sg, lg)?, d);
                (cpu_tensor(dx, (n, d))?, Tensor::from_vec(db, d, &candle_core::Device::Cpu)?)
            }
            DType::F64 => {
                let (dx, db) = Self::bwd_t::<f64>(tensor_slice(&sy, ly)?, tensor_slice(&sg, lg)?, d);
                (cpu_tensor(dx, (n, d))?, Tensor::from_vec(db, d, &candle_core::Device::Cpu)?)
            }
            t => bail!("bias_elu: f32 or f64 only, got {t:?}"),
        };
        Ok((Some(dx), Some(db)))
    }
}

/// Whether the fused ops can run on tensors like `x` (CPU, f32 or f64).
pub fn supported(x: &Tensor) -> bool {
    x.device().is_cpu() && matches!(x.dtype(), DType::F32 | DType::F64)
}

#[cfg(test)]
#[path = "fused_tests.rs"]
mod tests;
