//! The face pooling of the face-scoring networks (per face, the element-wise min, mean and
//! max of its three vertices' features, concatenated: `[F, 3 d]`) as one CPU custom op
//! with a hand-written backward. With stock ops it was three gathers, four pairwise
//! `minimum`/`maximum` (each backward two comparisons, their casts, two divisions), a
//! mean and a concatenation, and the gathers' backward three scatters into zeros.
//!
//! The forward computes what the stock ops compute, bit for bit (`min(min(a, b), c)`,
//! `((a + b) + c) * (1/3)`, candle's comparisons). The backward splits a tie as candle's
//! `minimum`/`maximum` do, half to each side at each of the two pairwise steps, and sums
//! each vertex's share over the faces it is in, in face order ([`FaceIndex`]): the result
//! does not depend on the thread count.

use super::fused::{cpu_slice, cpu_tensor, tensor_slice, Real};
use candle_core::backend::BackendStorage;
use candle_core::{bail, CpuStorage, CustomOp1, DType, Layout, Shape, Tensor, WithDType};
use rayon::prelude::*;
use std::sync::Arc;

type CResult<T> = candle_core::Result<T>;

/// Faces per parallel task, and vertices per task of the backward's gather.
const BLOCK: usize = 512;

/// A batch of faces over `n` vertices, and for each vertex the corners (`face * 3 + k`)
/// that name it, in face order.
#[derive(Debug)]
pub struct FaceIndex {
    n: usize,
    faces: Vec<[u32; 3]>,
    ptr: Vec<usize>,
    corners: Vec<u32>,
}

impl FaceIndex {
    /// The index of `faces` over `n` vertices; a vertex out of range is an error.
    pub fn new(n: usize, faces: Vec<[u32; 3]>) -> Result<FaceIndex, String> {
        if let Some(f) = faces.iter().find(|f| f.iter().any(|&v| v as usize >= n)) {
            return Err(format!("face {f:?} names a vertex beyond the {n} of the mesh"));
        }
        let mut ptr = vec![0usize; n + 1];
        for f in &faces {
            for &v in f {
                ptr[v as usize + 1] += 1;
            }
        }
        for i in 0..n {
            ptr[i + 1] += ptr[i];
        }
        let mut next = ptr.clone();
        let mut corners = vec![0u32; faces.len() * 3];
        for (i, f) in faces.iter().enumerate() {
            for (k, &v) in f.iter().enumerate() {
                corners[next[v as usize]] = (i * 3 + k) as u32;
                next[v as usize] += 1;
            }
        }
        Ok(FaceIndex { n, faces, ptr, corners })
    }

    pub fn len(&self) -> usize {
        self.faces.len()
    }

    pub fn is_empty(&self) -> bool {
        self.faces.is_empty()
    }
}

/// `[min | mean | max]` of each face's three rows of `h` (`[n, d]`): `[F, 3 d]`.
pub fn face_pool(h: &Tensor, index: &Arc<FaceIndex>) -> CResult<Tensor> {
    h.contiguous()?.apply_op1(FacePool(index.clone()))
}

struct FacePool(Arc<FaceIndex>);

/// Candle's `minimum` and `maximum`.
fn min<T: Real>(a: T, b: T) -> T {
    if a > b {
        b
    } else {
        a
    }
}

fn max<T: Real>(a: T, b: T) -> T {
    if a < b {
        b
    } else {
        a
    }
}

/// The shares of the gradient `g` of `m = pick(pick(a, b), c)` that go to `a`, `b`, `c`, as
/// candle's backward of the two pairwise steps gives them (`mask / (other mask + 1)`).
fn shares<T: Real>(a: T, b: T, c: T, m1: T, m: T, g: T) -> [T; 3] {
    let (one, zero) = (T::from_f64(1.0), T::from_f64(0.0));
    let mask = |x: T, y: T| if x == y { one } else { zero };
    let (to_m1, to_c) = (mask(m, m1), mask(m, c));
    let g1 = to_m1 * g / (to_c + one);
    let gc = to_c * g / (to_m1 + one);
    let (to_a, to_b) = (mask(m1, a), mask(m1, b));
    [to_a * g1 / (to_b + one), to_b * g1 / (to_a + one), gc]
}

impl FacePool {
    fn fwd<T: Real>(&self, h: &[T], d: usize) -> Vec<T> {
        let third = T::from_f64(1.0 / 3.0);
        let add = T::from_f64(0.0);
        let faces = &self.0.faces;
        let mut out = vec![T::from_f64(0.0); faces.len() * 3 * d];
        if d == 0 {
            return out;
        }
        out.par_chunks_mut(BLOCK * 3 * d).enumerate().for_each(|(b, rows)| {
            for (row, f) in rows.chunks_exact_mut(3 * d).zip(&faces[b * BLOCK..]) {
                let [r0, r1, r2] = f.map(|v| &h[v as usize * d..(v as usize + 1) * d]);
                for k in 0..d {
                    let (a, b, c) = (r0[k], r1[k], r2[k]);
                    row[k] = min(min(a, b), c);
                    // As `affine(1/3, 0)` computes it.
                    row[d + k] = ((a + b) + c) * third + add;
                    row[2 * d + k] = max(max(a, b), c);
                }
            }
        });
        out
    }

    /// `dh`: each corner's share of its face's gradient, then each vertex's corners
    /// summed in face order.
    fn bwd_t<T: Real>(&self, h: &[T], g: &[T], d: usize) -> Vec<T> {
        let third = T::from_f64(1.0 / 3.0);
        let FaceIndex { n, faces, ptr, corners } = &*self.0;
        if d == 0 {
            return vec![];
        }
        let mut share = vec![T::from_f64(0.0); faces.len() * 3 * d];
        share.par_chunks_mut(BLOCK * 3 * d).enumerate().for_each(|(b, part)| {
            for (i, (s, f)) in part.chunks_exact_mut(3 * d).zip(&faces[b * BLOCK..]).enumerate() {
                let gf = &g[(b * BLOCK + i) * 3 * d..(b * BLOCK + i + 1) * 3 * d];
                let [r0, r1, r2] = f.map(|v| &h[v as usize * d..(v as usize + 1) * d]);
                for k in 0..d {
                    let (a, bb, c) = (r0[k], r1[k], r2[k]);
                    let lo = shares(a, bb, c, min(a, bb), min(min(a, bb), c), gf[k]);
                    let hi = shares(a, bb, c, max(a, bb), max(max(a, bb), c), gf[2 * d + k]);
                    let mean = gf[d + k] * third;
                    for corner in 0..3 {
                        s[corner * d + k] = lo[corner] + mean + hi[corner];
                    }
                }
            }
        });
        let mut dh = vec![T::from_f64(0.0); n * d];
        dh.par_chunks_mut(BLOCK * d).enumerate().for_each(|(b, rows)| {
            for (i, row) in rows.chunks_exact_mut(d).enumerate() {
                let v = b * BLOCK + i;
                for &c in &corners[ptr[v]..ptr[v + 1]] {
                    let s = &share[c as usize * d..(c as usize + 1) * d];
                    for (a, &x) in row.iter_mut().zip(s) {
                        *a += x;
                    }
                }
            }
        });
        dh
    }

    fn check(&self, l: &Layout) -> CResult<usize> {
        let (rows, d) = l.shape().dims2()?;
        if rows != self.0.n {
            bail!("face_pool: {rows} rows for faces over {} vertices", self.0.n);
        }
        Ok(d)
    }
}

impl CustomOp1 for FacePool {
    fn name(&self) -> &'static str {
        "face-pool"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> CResult<(CpuStorage, Shape)> {
        let d = self.check(l)?;
        let out = match s {
            CpuStorage::F32(_) => f32::to_cpu_storage_owned(self.fwd(cpu_slice::<f32>(s, l)?, d)),
            CpuStorage::F64(_) => f64::to_cpu_storage_owned(self.fwd(cpu_slice::<f64>(s, l)?, d)),
            _ => bail!("face_pool: f32 or f64 only, got {:?}", s.dtype()),
        };
        Ok((out, Shape::from((self.0.len(), 3 * d))))
    }

    fn bwd(&self, h: &Tensor, _res: &Tensor, grad: &Tensor) -> CResult<Option<Tensor>> {
        let grad = grad.contiguous()?;
        let (n, d) = h.dims2()?;
        let (sh, lh) = h.storage_and_layout();
        let (sg, lg) = grad.storage_and_layout();
        let dh = match h.dtype() {
            DType::F32 => cpu_tensor(self.bwd_t::<f32>(tensor_slice(&sh, lh)?, tensor_slice(&sg, lg)?, d), (n, d))?,
            DType::F64 => cpu_tensor(self.bwd_t::<f64>(tensor_slice(&sh, lh)?, tensor_slice(&sg, lg)?, d), (n, d))?,
            t => bail!("face_pool: f32 or f64 only, got {t:?}"),
        };
        Ok(Some(dh))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layers::tests::{check_grads, rand_tensor};
    use crate::rng::Rng;
    use candle_core::{Device, Var};

    /// The stock-op pooling (the reference).
    fn stock(h: &Tensor, faces: &[[u32; 3]]) -> Tensor {
        let col =
            |k: usize| Tensor::from_vec(faces.iter().map(|f| f[k]).collect::<Vec<u32>>(), faces.len(), h.device());
        let [v0, v1, v2] = [0, 1, 2].map(|k| h.index_select(&col(k).unwrap(), 0).unwrap());
        let min = v0.minimum(&v1).unwrap().minimum(&v2).unwrap();
        let max = v0.maximum(&v1).unwrap().maximum(&v2).unwrap();
        let mean = ((&v0 + &v1).unwrap() + &v2).unwrap().affine(1.0 / 3.0, 0.0).unwrap();
        Tensor::cat(&[min, mean, max], 1).unwrap()
    }

    fn random_faces(rng: &mut Rng, n: usize, count: usize) -> Vec<[u32; 3]> {
        (0..count).map(|_| [0; 3].map(|_| rng.below(n) as u32)).collect()
    }

    fn flat(t: &Tensor) -> Vec<f64> {
        t.flatten_all().unwrap().to_dtype(DType::F64).unwrap().to_vec1().unwrap()
    }

    /// Forward bit for bit and backward to rounding, against the stock ops: more than one
    /// block of faces and of vertices, vertices in no face, faces naming a vertex twice,
    /// and features tied on purpose (rounded to a few values), in f64 and f32.
    #[test]
    fn pooling_is_the_stock_ops_forward_and_backward_ties_included() {
        let mut rng = Rng::new(11);
        let n = 2 * BLOCK + 37;
        let faces = random_faces(&mut rng, n - 5, 3 * BLOCK + 11);
        let index = Arc::new(FaceIndex::new(n, faces.clone()).unwrap());
        let x = rand_tensor(&mut rng, (n, 6));
        // Half the columns rounded to quarters: ties within faces are common there.
        let tied = ((&x * 4.0).unwrap().round().unwrap() / 4.0).unwrap();
        let x = Tensor::cat(&[x.narrow(1, 0, 3).unwrap(), tied.narrow(1, 3, 3).unwrap()], 1).unwrap();
        let r = rand_tensor(&mut rng, (faces.len(), 18));
        for dtype in [DType::F64, DType::F32] {
            let h = Var::from_tensor(&x.to_dtype(dtype).unwrap()).unwrap();
            let r = r.to_dtype(dtype).unwrap();
            let (fused, reference) = (face_pool(&h, &index).unwrap(), stock(&h, &faces));
            assert_eq!(flat(&fused), flat(&reference), "{dtype:?}: forward");
            let gf = (fused * &r).unwrap().sum_all().unwrap().backward().unwrap();
            let gs = (reference * &r).unwrap().sum_all().unwrap().backward().unwrap();
            let (a, b) = (flat(gf.get(&h).unwrap()), flat(gs.get(&h).unwrap()));
            let tol = if dtype == DType::F64 { 1e-12 } else { 1e-5 };
            for (i, (a, b)) in a.iter().zip(&b).enumerate() {
                assert!((a - b).abs() <= tol * (1.0 + b.abs()), "{dtype:?}: dh[{i}] {a} against {b}");
            }
        }
    }

    #[test]
    fn pooling_does_not_depend_on_the_thread_count() {
        let mut rng = Rng::new(13);
        let n = 3 * BLOCK + 5;
        let index = Arc::new(FaceIndex::new(n, random_faces(&mut rng, n, 4 * BLOCK + 9)).unwrap());
        let h = Var::from_tensor(&rand_tensor(&mut rng, (n, 8)).to_dtype(DType::F32).unwrap()).unwrap();
        let r = rand_tensor(&mut rng, (index.len(), 24)).to_dtype(DType::F32).unwrap();
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| {
                let y = face_pool(&h, &index).unwrap();
                let grads = (&y * &r).unwrap().sum_all().unwrap().backward().unwrap();
                let bits = |t: &Tensor| -> Vec<u32> {
                    t.flatten_all().unwrap().to_vec1::<f32>().unwrap().iter().map(|v| v.to_bits()).collect()
                };
                [bits(&y), bits(grads.get(&h).unwrap())]
            })
        };
        assert_eq!(run(1), run(3));
    }

    #[test]
    fn pooling_matches_finite_differences_and_checks_its_input() {
        let mut rng = Rng::new(12);
        let faces = random_faces(&mut rng, 7, 12);
        let index = Arc::new(FaceIndex::new(7, faces).unwrap());
        let vars = vec![("h".to_string(), Var::from_tensor(&rand_tensor(&mut rng, (7, 4))).unwrap())];
        let r = rand_tensor(&mut rng, (12, 12));
        check_grads(&vars, &|| (face_pool(&vars[0].1, &index).unwrap() * &r).unwrap().sum_all().unwrap());
        assert!(FaceIndex::new(3, vec![[0, 1, 3]]).is_err());
        let wrong = Tensor::zeros((6, 4), DType::F64, &Device::Cpu).unwrap();
        assert!(face_pool(&wrong, &index).is_err());
        // No features, no faces: empty results, no panic.
        let none = Var::from_tensor(&Tensor::zeros((7, 0), DType::F64, &Device::Cpu).unwrap()).unwrap();
        let pooled = face_pool(&none, &index).unwrap();
        assert_eq!(pooled.dims(), [12, 0]);
        let empty = Arc::new(FaceIndex::new(7, vec![]).unwrap());
        assert_eq!(face_pool(&vars[0].1, &empty).unwrap().dims(), [0, 12]);
    }
}
