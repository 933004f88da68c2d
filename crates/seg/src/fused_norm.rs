//! Fused CPU kernels of the per-feature layers as candle custom ops with hand-written
//! backward passes: the mesh-batch normalisation ([`norm`]: `(x - mean) / sqrt(var + eps) *
//! g + b`, statistics per column over the rows) and the bias add of a linear layer
//! ([`add_bias`]). Why: with stock ops each is several broadcast ops whose backward sums
//! over rows (`sum_keepdim(0)`), a strided single-threaded reduction in candle 0.11 that
//! took most of a `small`-preset training step. Column sums here run row-major over fixed
//! blocks of [`ROWS`] rows, combined in block order, so results do not depend on threads.
//! The ReLU ([`relu`], and [`add_relu`] ending a residual block) is here too: candle's
//! backward of it is five passes.

use super::fused::{cpu_slice, dims2, tensor_slice, Real};
use candle_core::backend::BackendStorage;
use candle_core::{bail, CpuStorage, CustomOp2, CustomOp3, DType, Layout, Shape, Tensor, WithDType};
use rayon::prelude::*;

type CResult<T> = candle_core::Result<T>;

/// Rows per parallel task (a constant, so the work split never depends on the threads).
pub const ROWS: usize = 256;

/// Added to the variance (as the stock-op layer did).
pub const EPS: f64 = 1e-5;

/// Column sums of `f(row)` per block of rows, then the blocks in order.
fn column_sums<T: Real>(rows: usize, d: usize, f: impl Fn(usize, &mut [T]) + Sync) -> Vec<T> {
    let blocks = rows.div_ceil(ROWS);
    let partial: Vec<Vec<T>> = (0..blocks)
        .into_par_iter()
        .map(|b| {
            let mut s = vec![T::from_f64(0.0); d];
            for r in b * ROWS..((b + 1) * ROWS).min(rows) {
                f(r, &mut s);
            }
            s
        })
        .collect();
    let mut total = vec![T::from_f64(0.0); d];
    for p in &partial {
        for (a, &b) in total.iter_mut().zip(p) {
            *a += b;
        }
    }
    total
}

/// Per column: mean and `1 / sqrt(var + EPS)` (biased variance, over the rows).
fn stats<T: Real>(x: &[T], n: usize, d: usize) -> (Vec<T>, Vec<T>) {
    let inv_n = T::from_f64(1.0 / n.max(1) as f64);
    let mean: Vec<T> = column_sums::<T>(n, d, |r, s| {
        for (a, &v) in s.iter_mut().zip(&x[r * d..(r + 1) * d]) {
            *a += v;
        }
    })
    .into_iter()
    .map(|v| v * inv_n)
    .collect();
    let inv_std = column_sums::<T>(n, d, |r, s| {
        for ((a, &v), &m) in s.iter_mut().zip(&x[r * d..(r + 1) * d]).zip(&mean) {
            *a += (v - m) * (v - m);
        }
    })
    .into_iter()
    .map(|v| T::from_f64(1.0 / (WithDType::to_f64(v) * WithDType::to_f64(inv_n) + EPS).sqrt()))
    .collect();
    (mean, inv_std)
}

fn vec_tensor<T: Real>(v: Vec<T>, shape: impl Into<Shape>) -> CResult<Tensor> {
    Tensor::from_vec(v, shape, &candle_core::Device::Cpu)
}

// ---------------------------------------------------------------------------------------
// Normalisation

/// `(x - mean) / sqrt(var + EPS) * g + b` with mean and (biased) variance of each column of
/// `x` `[N, D]` over its rows; `g`, `b` `[D]`. With `relu`, the ReLU of that (one pass, and
/// no mask tensor in the backward).
pub fn norm(x: &Tensor, g: &Tensor, b: &Tensor, relu: bool) -> CResult<Tensor> {
    x.contiguous()?.apply_op3(&g.contiguous()?, &b.contiguous()?, Norm { relu })
}

struct Norm {
    relu: bool,
}

impl Norm {
    fn fwd<T: Real>(&self, x: &[T], g: &[T], b: &[T]) -> Vec<T> {
        let d = g.len();
        let n = x.len() / d.max(1);
        let (mean, inv) = stats(x, n, d);
        let mut y = vec![T::from_f64(0.0); x.len()];
        y.par_chunks_mut(ROWS * d).zip(x.par_chunks(ROWS * d)).for_each(|(yb, xb)| {
            for (yr, xr) in yb.chunks_exact_mut(d).zip(xb.chunks_exact(d)) {
                for k in 0..d {
                    let v = (xr[k] - mean[k]) * inv[k] * g[k] + b[k];
                    yr[k] = if self.relu && v <= T::from_f64(0.0) { T::from_f64(0.0) } else { v };
                }
            }
        });
        y
    }

    /// `(dx, dg, db)`: with `xh = (x - mean) inv` and `h = dy g`,
    /// `dx = inv (h - mean(h) - xh mean(h xh))`, `dg = sum(dy xh)`, `db = sum(dy)`.
    /// `y`: the output, when the ReLU is fused (no gradient where it clamped to zero).
    fn bwd_t<T: Real>(x: &[T], g: &[T], dy: &[T], y: Option<&[T]>) -> (Vec<T>, Vec<T>, Vec<T>) {
        let masked: Vec<T>;
        let dy = match y {
            None => dy,
            Some(y) => {
                masked = relu_masked(dy, y);
                &masked
            }
        };
        let d = g.len();
        let n = x.len() / d.max(1);
        let (mean, inv) = stats(x, n, d);
        let db = column_sums::<T>(n, d, |r, s| {
            for (a, &v) in s.iter_mut().zip(&dy[r * d..(r + 1) * d]) {
                *a += v;
            }
        });
        let dg = column_sums::<T>(n, d, |r, s| {
            for k in 0..d {
                s[k] += dy[r * d + k] * (x[r * d + k] - mean[k]) * inv[k];
            }
        });
        // mean(h) = g db / n and mean(h xh) = g dg / n.
        let inv_n = T::from_f64(1.0 / n.max(1) as f64);
        let mh: Vec<T> = (0..d).map(|k| g[k] * db[k] * inv_n).collect();
        let mhx: Vec<T> = (0..d).map(|k| g[k] * dg[k] * inv_n).collect();
        let mut dx = vec![T::from_f64(0.0); x.len()];
        dx.par_chunks_mut(ROWS * d).zip(x.par_chunks(ROWS * d).zip(dy.par_chunks(ROWS * d))).for_each(
            |(ob, (xb, gb))| {
                for ((or, xr), gr) in ob.chunks_exact_mut(d).zip(xb.chunks_exact(d)).zip(gb.chunks_exact(d)) {
                    for k in 0..d {
                        let xh = (xr[k] - mean[k]) * inv[k];
                        or[k] = inv[k] * (gr[k] * g[k] - mh[k] - xh * mhx[k]);
                    }
                }
            },
        );
        (dx, dg, db)
    }

    fn check(lx: &Layout, lg: &Layout, lb: &Layout) -> CResult<usize> {
        let (_, d) = dims2(lx, "norm")?;
        if lg.dims() != [d] || lb.dims() != [d] {
            bail!("norm: input of width {d}, gain {:?}, bias {:?}", lg.dims(), lb.dims());
        }
        Ok(d)
    }
}

impl CustomOp3 for Norm {
    fn name(&self) -> &'static str {
        "mesh-norm"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> CResult<(CpuStorage, Shape)> {
        Self::check(l1, l2, l3)?;
        let out = match (s1, s2, s3) {
            (CpuStorage::F32(_), CpuStorage::F32(_), CpuStorage::F32(_)) => {
                f32::to_cpu_storage_owned(self.fwd(cpu_slice::<f32>(s1, l1)?, cpu_slice(s2, l2)?, cpu_slice(s3, l3)?))
            }
            (CpuStorage::F64(_), CpuStorage::F64(_), CpuStorage::F64(_)) => {
                f64::to_cpu_storage_owned(self.fwd(cpu_slice::<f64>(s1, l1)?, cpu_slice(s2, l2)?, cpu_slice(s3, l3)?))
            }
            _ => bail!("norm: f32 or f64 only, all alike, got {:?}", s1.dtype()),
        };
        Ok((out, l1.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        g: &Tensor,
        _b: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> CResult<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let grad = grad.contiguous()?;
        let (n, d) = x.dims2()?;
        let (sy, ly) = res.storage_and_layout();
        let (sx, lx) = x.storage_and_layout();
        let (sg, lg) = g.storage_and_layout();
        let (sd, ld) = grad.storage_and_layout();
        macro_rules! run {
            ($t:ty) => {{
                let y = if self.relu { Some(tensor_slice::<$t>(&sy, ly)?) } else { None };
                let (dx, dg, db) =
                    Self::bwd_t::<$t>(tensor_slice(&sx, lx)?, tensor_slice(&sg, lg)?, tensor_slice(&sd, ld)?, y);
                (vec_tensor(dx, (n, d))?, vec_tensor(dg, d)?, vec_tensor(db, d)?)
            }};
        }
        let (dx, dg, db) = match x.dtype() {
            DType::F32 => run!(f32),
            DType::F64 => run!(f64),
            t => bail!("norm: f32 or f64 only, got {t:?}"),
        };
        Ok((Some(dx), Some(dg), Some(db)))
    }
}

// ---------------------------------------------------------------------------------------
// Bias

/// `x + b` for `x` `[N, D]` and `b` `[D]`.
pub fn add_bias(x: &Tensor, b: &Tensor) -> CResult<Tensor> {
    x.contiguous()?.apply_op2(&b.contiguous()?, AddBias)
}

struct AddBias;

impl AddBias {
    fn fwd<T: Real>(x: &[T], b: &[T]) -> Vec<T> {
        let d = b.len();
        let mut y = x.to_vec();
        y.par_chunks_mut(ROWS * d).for_each(|rows| {
            for row in rows.chunks_exact_mut(d) {
                for (v, &c) in row.iter_mut().zip(b) {
                    *v += c;
                }
            }
        });
        y
    }
}

impl CustomOp2 for AddBias {
    fn name(&self) -> &'static str {
        "add-bias"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> CResult<(CpuStorage, Shape)> {
        let (_, d) = dims2(l1, "add_bias")?;
        if l2.dims() != [d] {
            bail!("add_bias: input of width {d}, bias of shape {:?}", l2.dims());
        }
        let out = match (s1, s2) {
            (CpuStorage::F32(_), CpuStorage::F32(_)) => {
                f32::to_cpu_storage_owned(Self::fwd(cpu_slice::<f32>(s1, l1)?, cpu_slice(s2, l2)?))
            }
            (CpuStorage::F64(_), CpuStorage::F64(_)) => {
                f64::to_cpu_storage_owned(Self::fwd(cpu_slice::<f64>(s1, l1)?, cpu_slice(s2, l2)?))
            }
            _ => bail!("add_bias: f32 or f64 only, both alike, got {:?} and {:?}", s1.dtype(), s2.dtype()),
        };
        Ok((out, l1.shape().clone()))
    }

    fn bwd(&self, x: &Tensor, _b: &Tensor, _res: &Tensor, grad: &Tensor) -> CResult<(Option<Tensor>, Option<Tensor>)> {
        let grad = grad.contiguous()?;
        let (n, d) = x.dims2()?;
        let (sd, ld) = grad.storage_and_layout();
        macro_rules! run {
            ($t:ty) => {{
                let dy = tensor_slice::<$t>(&sd, ld)?;
                let db = column_sums::<$t>(n, d, |r, s| {
                    for (a, &v) in s.iter_mut().zip(&dy[r * d..(r + 1) * d]) {
                        *a += v;
                    }
                });
                vec_tensor(db, d)?
            }};
        }
        let db = match x.dtype() {
            DType::F32 => run!(f32),
            DType::F64 => run!(f64),
            t => bail!("add_bias: f32 or f64 only, got {t:?}"),
        };
        Ok((Some(grad.clone()), Some(db)))
    }
}

// ---------------------------------------------------------------------------------------
// ReLU

/// `max(x, 0)`, any shape: one pass forward, one backward (`g` where the output is
/// positive). Candle's ReLU backward is five passes and four tensors (zeros, a
/// comparison, its cast, the product, the sum): at 20,000 vertices 6-9 % of a `small`
/// training step.
pub fn relu(x: &Tensor) -> CResult<Tensor> {
    x.contiguous()?.apply_op1(Relu)
}

/// `relu(x + h)` for `x` and `h` of one shape: a residual block's end, in one pass.
pub fn add_relu(x: &Tensor, h: &Tensor) -> CResult<Tensor> {
    x.contiguous()?.apply_op2(&h.contiguous()?, AddRelu)
}

struct Relu;
struct AddRelu;

/// `g` where `y > 0`, else 0: the gradient through a ReLU from its output `y` (the fused
/// norm's and the ReLUs' below).
fn relu_masked<T: Real>(g: &[T], y: &[T]) -> Vec<T> {
    let zero = T::from_f64(0.0);
    g.par_iter().zip(y.par_iter()).map(|(&d, &v)| if v > zero { d } else { zero }).collect()
}

/// [`relu_masked`] of tensors.
fn relu_grad(y: &Tensor, grad: &Tensor, what: &str) -> CResult<Tensor> {
    let grad = grad.contiguous()?;
    let (sy, ly) = y.storage_and_layout();
    let (sg, lg) = grad.storage_and_layout();
    macro_rules! run {
        ($t:ty) => {
            vec_tensor(relu_masked(tensor_slice::<$t>(&sg, lg)?, tensor_slice::<$t>(&sy, ly)?), grad.shape().clone())
        };
    }
    match y.dtype() {
        DType::F32 => run!(f32),
        DType::F64 => run!(f64),
        t => bail!("{what}: f32 or f64 only, got {t:?}"),
    }
}

impl candle_core::CustomOp1 for Relu {
    fn name(&self) -> &'static str {
        "relu"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> CResult<(CpuStorage, Shape)> {
        fn fwd<T: Real>(x: &[T]) -> Vec<T> {
            let mut y = x.to_vec();
            y.par_chunks_mut(ROWS * 64).for_each(|c| c.iter_mut().for_each(|v| *v = v.relu()));
            y
        }
        let out = match s {
            CpuStorage::F32(_) => f32::to_cpu_storage_owned(fwd(cpu_slice::<f32>(s, l)?)),
            CpuStorage::F64(_) => f64::to_cpu_storage_owned(fwd(cpu_slice::<f64>(s, l)?)),
            _ => bail!("relu: f32 or f64 only, got {:?}", s.dtype()),
        };
        Ok((out, l.shape().clone()))
    }

    fn bwd(&self, _x: &Tensor, res: &Tensor, grad: &Tensor) -> CResult<Option<Tensor>> {
        Ok(Some(relu_grad(res, grad, "relu")?))
    }
}

impl CustomOp2 for AddRelu {
    fn name(&self) -> &'static str {
        "add-relu"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> CResult<(CpuStorage, Shape)> {
        fn fwd<T: Real>(x: &[T], h: &[T]) -> Vec<T> {
            let mut y = x.to_vec();
            y.par_chunks_mut(ROWS * 64).zip(h.par_chunks(ROWS * 64)).for_each(|(y, h)| {
                for (v, &b) in y.iter_mut().zip(h) {
                    *v = (*v + b).relu();
                }
            });
            y
        }
        if l1.dims() != l2.dims() {
            bail!("add_relu: shapes {:?} and {:?} differ", l1.dims(), l2.dims());
        }
        let out = match (s1, s2) {
            (CpuStorage::F32(_), CpuStorage::F32(_)) => {
                f32::to_cpu_storage_owned(fwd(cpu_slice::<f32>(s1, l1)?, cpu_slice(s2, l2)?))
            }
            (CpuStorage::F64(_), CpuStorage::F64(_)) => {
                f64::to_cpu_storage_owned(fwd(cpu_slice::<f64>(s1, l1)?, cpu_slice(s2, l2)?))
            }
            _ => bail!("add_relu: f32 or f64 only, both alike, got {:?} and {:?}", s1.dtype(), s2.dtype()),
        };
        Ok((out, l1.shape().clone()))
    }

    fn bwd(&self, _x: &Tensor, _h: &Tensor, res: &Tensor, grad: &Tensor) -> CResult<(Option<Tensor>, Option<Tensor>)> {
        let d = relu_grad(res, grad, "add_relu")?;
        Ok((Some(d.clone()), Some(d)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layers::tests::{check_grads, rand_tensor};
    use crate::rng::Rng;
    use candle_core::{Device, Var};

    fn stock_norm(x: &Tensor, g: &Tensor, b: &Tensor) -> Tensor {
        let mean = x.mean_keepdim(0).unwrap();
        let xc = x.broadcast_sub(&mean).unwrap();
        let var = xc.sqr().unwrap().mean_keepdim(0).unwrap();
        let y = xc.broadcast_div(&(var + EPS).unwrap().sqrt().unwrap()).unwrap();
        y.broadcast_mul(g).unwrap().broadcast_add(b).unwrap()
    }

    fn max_rel(a: &Tensor, b: &Tensor) -> f64 {
        let a: Vec<f64> = a.flatten_all().unwrap().to_vec1().unwrap();
        let b: Vec<f64> = b.flatten_all().unwrap().to_vec1().unwrap();
        let scale = b.iter().fold(1e-12f64, |m, v| m.max(v.abs()));
        a.iter().zip(&b).fold(0f64, |m, (x, y)| m.max((x - y).abs() / scale))
    }

    #[test]
    fn norm_and_bias_match_the_stock_ops_forward_and_backward() {
        // 700 rows: several blocks, the last one partial.
        let mut rng = Rng::new(3);
        let x = Var::from_tensor(&(rand_tensor(&mut rng, (700, 5)) * 3.0).unwrap()).unwrap();
        let g = Var::from_tensor(&rand_tensor(&mut rng, (1, 5)).flatten_all().unwrap()).unwrap();
        let b = Var::from_tensor(&rand_tensor(&mut rng, (1, 5)).flatten_all().unwrap()).unwrap();
        let r = rand_tensor(&mut rng, (700, 5));
        let fused = add_bias(&norm(&x, &g, &b, false).unwrap(), &b).unwrap();
        let stock = stock_norm(&x, &g, &b).broadcast_add(&b).unwrap();
        assert!(max_rel(&fused, &stock) < 1e-12);
        let gf = (fused * &r).unwrap().sum_all().unwrap().backward().unwrap();
        let gs = (stock * &r).unwrap().sum_all().unwrap().backward().unwrap();
        for (name, v) in [("x", &x), ("g", &g), ("b", &b)] {
            let e = max_rel(gf.get(v).unwrap(), gs.get(v).unwrap());
            assert!(e < 1e-10, "{name}: relative error {e}");
        }
        let fused = norm(&x, &g, &b, true).unwrap();
        let stock = stock_norm(&x, &g, &b).relu().unwrap();
        assert!(max_rel(&fused, &stock) < 1e-12);
        let gf = (fused * &r).unwrap().sum_all().unwrap().backward().unwrap();
        let gs = (stock * &r).unwrap().sum_all().unwrap().backward().unwrap();
        for (name, v) in [("x", &x), ("g", &g), ("b", &b)] {
            let e = max_rel(gf.get(v).unwrap(), gs.get(v).unwrap());
            assert!(e < 1e-10, "{name} (relu): relative error {e}");
        }
    }

    #[test]
    fn norm_and_bias_match_finite_differences() {
        let mut rng = Rng::new(4);
        let vars: Vec<(String, Var)> = [("x", (9, 3)), ("g", (1, 3)), ("b", (1, 3))]
            .into_iter()
            .map(|(n, s)| {
                let t = rand_tensor(&mut rng, s);
                let t = if n == "x" { t } else { t.flatten_all().unwrap() };
                (n.to_string(), Var::from_tensor(&t).unwrap())
            })
            .collect();
        let r = rand_tensor(&mut rng, (9, 3));
        let loss = || {
            let y = norm(&vars[0].1, &vars[1].1, &vars[2].1, false).unwrap();
            let y = (y + norm(&vars[0].1, &vars[1].1, &vars[2].1, true).unwrap()).unwrap();
            let y = add_bias(&y.tanh().unwrap(), &vars[2].1).unwrap();
            (y * &r).unwrap().sum_all().unwrap()
        };
        check_grads(&vars, &loss);
    }

    /// The fused ReLUs are the stock ones, forward and backward (no input exactly zero),
    /// on ranks 2 and 3 and over more than one block, and match finite differences.
    #[test]
    fn relus_match_the_stock_ops_and_finite_differences() {
        let mut rng = Rng::new(5);
        let x = Var::from_tensor(&rand_tensor(&mut rng, (700, 50)).reshape((70, 10, 50)).unwrap()).unwrap();
        let h = Var::from_tensor(&rand_tensor(&mut rng, (700, 50)).reshape((70, 10, 50)).unwrap()).unwrap();
        let r = rand_tensor(&mut rng, (700, 50)).reshape((70, 10, 50)).unwrap();
        let pairs = [
            (relu(&x).unwrap(), x.relu().unwrap()),
            (add_relu(&x, &h).unwrap(), (x.as_tensor() + h.as_tensor()).unwrap().relu().unwrap()),
        ];
        for (i, (fused, stock)) in pairs.into_iter().enumerate() {
            assert_eq!(fused.dims(), stock.dims());
            assert!(max_rel(&fused, &stock) == 0.0, "op {i}: forward");
            let gf = (fused * &r).unwrap().sum_all().unwrap().backward().unwrap();
            let gs = (stock * &r).unwrap().sum_all().unwrap().backward().unwrap();
            for (name, v) in [("x", &x), ("h", &h)] {
                match (gf.get(v), gs.get(v)) {
                    (Some(a), Some(b)) => assert!(max_rel(a, b) == 0.0, "op {i}: d{name}"),
                    (a, b) => assert_eq!(a.is_some(), b.is_some(), "op {i}: d{name}"),
                }
            }
        }
        let vars: Vec<(String, Var)> = ["x", "h"]
            .into_iter()
            .map(|n| (n.to_string(), Var::from_tensor(&rand_tensor(&mut rng, (9, 3))).unwrap()))
            .collect();
        let r = rand_tensor(&mut rng, (9, 3));
        let loss = || {
            let y = add_relu(&vars[0].1, &vars[1].1).unwrap();
            let y = (y + relu(&vars[1].1).unwrap()).unwrap();
            (y * &r).unwrap().sum_all().unwrap()
        };
        check_grads(&vars, &loss);
    }

    #[test]
    fn wrong_shapes_are_errors() {
        let x = Tensor::zeros((4, 3), DType::F32, &Device::Cpu).unwrap();
        let g = Tensor::zeros(2, DType::F32, &Device::Cpu).unwrap();
        assert!(norm(&x, &g, &g, true).is_err());
        assert!(add_bias(&x, &g).is_err());
        assert!(add_relu(&x, &x.reshape((3, 4)).unwrap()).is_err());
    }
}
