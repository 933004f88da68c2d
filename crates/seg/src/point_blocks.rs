//! Tensor pieces the two point networks share: gathering a grouping's members,
//! max-pooling each group, 3-NN interpolation onto a finer level, and a face's score as
//! the sum of its vertices' (the paper's rule for point segmenters).
//! Index lists come from [`super::point_ops`]; every op here has candle's own backward.

use super::layers::{Dense, FacesT};
use super::params::Params;
use super::Result;
use candle_core::{DType, Device, Tensor};

/// `relu(norm(x W + b) + g C)`: a [`Dense`] layer that also takes one context vector `g`
/// `[1, dg]` for the whole mesh (the global feature). Concatenating `g` to every row, as
/// the authors do, would put a column constant over the mesh into the norm, which (one
/// mesh a batch) removes it exactly and amplifies rounding; added after the norm it stays
/// a per-mesh shift.
pub struct ContextDense {
    dense: Dense,
    context: Tensor,
}

impl ContextDense {
    pub fn new(p: &mut Params, name: &str, din: usize, dg: usize, dout: usize) -> Result<ContextDense> {
        p.scoped(name, |p| {
            let bound = (6.0 / (dg + dout) as f64).sqrt();
            Ok(ContextDense {
                dense: Dense::pre_activation(p, din, dout)?,
                context: p.uniform("context", &[dg, dout], bound)?,
            })
        })
    }

    pub fn forward(&self, x: &Tensor, g: &Tensor) -> Result<Tensor> {
        let h = self.dense.forward_without_relu(x)?;
        crate::layers::relu(&h.broadcast_add(&g.matmul(&self.context)?)?)
    }
}

/// An index list as a tensor.
pub fn index_tensor(idx: &[u32], device: &Device) -> Result<Tensor> {
    Ok(Tensor::from_slice(idx, idx.len(), device)?)
}

/// Rows `idx` of `h` (`[len(idx), C]`).
pub fn gather(h: &Tensor, idx: &[u32]) -> Result<Tensor> {
    Ok(h.index_select(&index_tensor(idx, h.device())?, 0)?)
}

/// The maximum over each run of `k` consecutive rows: `[M * k, C] -> [M, C]`.
pub fn group_max(h: &Tensor, k: usize) -> Result<Tensor> {
    let (rows, c) = h.dims2()?;
    Ok(h.reshape((rows / k, k, c))?.max(1)?)
}

/// Row `i` of the result is `sum_j w[3i + j] * h[idx[3i + j]]`: `[M, C] -> [len(idx) / 3, C]`.
pub fn interpolate(h: &Tensor, idx: &[u32], w: &[f32]) -> Result<Tensor> {
    let n = idx.len() / 3;
    let c = h.dim(1)?;
    let w = Tensor::from_slice(w, (n * 3, 1), h.device())?.to_dtype(h.dtype())?;
    let rows = gather(h, idx)?.broadcast_mul(&w)?;
    Ok(rows.reshape((n, 3, c))?.sum(1)?)
}

/// Positions relative to their group's centre, row-major `[M * k, 3]`: member `j` of group
/// `g` is `pos[members[g k + j]] - centres[g]`.
pub fn relative(
    pos: &[[f32; 3]],
    centres: &[[f32; 3]],
    members: &[u32],
    k: usize,
    dtype: DType,
    device: &Device,
) -> Result<Tensor> {
    let mut v = Vec::with_capacity(members.len() * 3);
    for (g, row) in members.chunks(k).enumerate() {
        for &m in row {
            let p = pos[m as usize];
            v.extend((0..3).map(|a| p[a] - centres[g][a]));
        }
    }
    Ok(Tensor::from_vec(v, (members.len(), 3), device)?.to_dtype(dtype)?)
}

/// Positions as an `[N, 3]` tensor.
pub fn position_tensor(pos: &[[f32; 3]], dtype: DType, device: &Device) -> Result<Tensor> {
    let flat: Vec<f32> = pos.iter().flatten().copied().collect();
    Ok(Tensor::from_vec(flat, (pos.len(), 3), device)?.to_dtype(dtype)?)
}

/// Face scores from vertex scores: the sum over each face's three vertices.
pub fn faces_from_vertices(v: &Tensor, faces: &FacesT) -> Result<Tensor> {
    let a = v.index_select(&faces.v[0], 0)?;
    let b = v.index_select(&faces.v[1], 0)?;
    let c = v.index_select(&faces.v[2], 0)?;
    Ok(((a + b)? + c)?)
}
