//! Trainable variables, initialised from the seeded [`Rng`] (not candle's unseedable one),
//! kept in name order so saving, loading and optimising are deterministic.

use super::rng::Rng;
use super::{Result, SegError};
use candle_core::{DType, Device, Tensor, Var};
use std::collections::BTreeMap;
use std::path::Path;

pub struct Params {
    pub vars: BTreeMap<String, Var>,
    pub rng: Rng,
    pub dtype: DType,
    pub device: Device,
    prefix: Vec<String>,
}

impl Params {
    pub fn new(seed: u64, dtype: DType, device: Device) -> Params {
        Params { vars: BTreeMap::new(), rng: Rng::stream(seed, 1), dtype, device, prefix: vec![] }
    }

    /// Runs `f` with `name.` prepended to every variable it creates.
    pub fn scoped<T>(&mut self, name: &str, f: impl FnOnce(&mut Params) -> Result<T>) -> Result<T> {
        self.prefix.push(name.to_string());
        let r = f(self);
        self.prefix.pop();
        r
    }

    fn full_name(&self, name: &str) -> String {
        let mut s = self.prefix.join(".");
        if !s.is_empty() {
            s.push('.');
        }
        s.push_str(name);
        s
    }

    /// A variable with values uniform in [-bound, bound].
    pub fn uniform(&mut self, name: &str, shape: &[usize], bound: f64) -> Result<Tensor> {
        let n: usize = shape.iter().product();
        let v: Vec<f64> = (0..n).map(|_| self.rng.range(-bound, bound)).collect();
        self.var_from_vec(name, shape, v)
    }

    /// A constant-filled variable.
    pub fn constant(&mut self, name: &str, shape: &[usize], c: f64) -> Result<Tensor> {
        let n: usize = shape.iter().product();
        self.var_from_vec(name, shape, vec![c; n])
    }

    fn var_from_vec(&mut self, name: &str, shape: &[usize], v: Vec<f64>) -> Result<Tensor> {
        let full = self.full_name(name);
        if self.vars.contains_key(&full) {
            return Err(SegError(format!("variable `{full}` defined twice")));
        }
        let t = Tensor::from_vec(v, shape, &self.device)?.to_dtype(self.dtype)?;
        let var = Var::from_tensor(&t)?;
        let out = var.as_tensor().clone();
        self.vars.insert(full, var);
        Ok(out)
    }

    pub fn all_vars(&self) -> Vec<Var> {
        self.vars.values().cloned().collect()
    }

    pub fn count(&self) -> usize {
        self.vars.values().map(|v| v.elem_count()).sum()
    }

    /// The current values, by name (a copy).
    pub fn snapshot(&self) -> Result<BTreeMap<String, Tensor>> {
        self.vars.iter().map(|(k, v)| Ok((k.clone(), v.as_tensor().copy()?))).collect()
    }

    pub fn restore(&self, snap: &BTreeMap<String, Tensor>) -> Result<()> {
        for (k, v) in &self.vars {
            let t = snap.get(k).ok_or_else(|| SegError(format!("snapshot lacks `{k}`")))?;
            v.set(t)?;
        }
        Ok(())
    }

    pub fn save(&self, path: &Path) -> Result<()> {
        let m: std::collections::HashMap<String, Tensor> =
            self.vars.iter().map(|(k, v)| (k.clone(), v.as_tensor().clone())).collect();
        candle_core::safetensors::save(&m, path)?;
        Ok(())
    }

    /// Loads every variable of this store from a safetensors file (it must hold them all,
    /// with the same shapes).
    pub fn load(&self, path: &Path) -> Result<()> {
        let m = candle_core::safetensors::load(path, &self.device)?;
        for (k, v) in &self.vars {
            let t = m.get(k).ok_or_else(|| SegError(format!("{}: no tensor `{k}`", path.display())))?;
            if t.dims() != v.dims() {
                return Err(SegError(format!(
                    "{}: `{k}` is {:?}, the model wants {:?}",
                    path.display(),
                    t.dims(),
                    v.dims()
                )));
            }
            v.set(&t.to_dtype(self.dtype)?)?;
        }
        Ok(())
    }
}
