//! The compute device by name: `cpu` always; `cuda` (GPU 0) in a build with the `cuda`
//! feature (`scripts/cuda.sh build`). One parser for the stages' `with.device`,
//! `hangar predict --device` and `hangar bench train --device`.
//!
//! The fused custom ops ([`super::fused`], [`super::fused_norm`]) are CPU kernels; on any
//! other device the layers take candle's stock ops, the reference the fused ops are tested
//! against.

use candle_core::Device;

use super::{Result, SegError};

/// The names this build accepts.
pub const NAMES: &[&str] = if cfg!(feature = "cuda") { &["cpu", "cuda"] } else { &["cpu"] };

/// The device called `name`.
pub fn by_name(name: &str) -> Result<Device> {
    match name {
        "cpu" => Ok(Device::Cpu),
        #[cfg(feature = "cuda")]
        "cuda" => Device::new_cuda(0).map_err(|e| {
            // The driver's own words, without the backtrace candle attaches under RUST_BACKTRACE.
            let e = match e {
                candle_core::Error::WithBacktrace { inner, .. } => *inner,
                e => e,
            };
            SegError(format!("cannot open CUDA device 0: {e} (is there a GPU and an NVIDIA driver on this machine?)"))
        }),
        #[cfg(not(feature = "cuda"))]
        "cuda" => Err(SegError(
            "this build has no `cuda` feature: build one with `scripts/cuda.sh build`, or use `cpu`".into(),
        )),
        other => Err(SegError(format!("unknown device `{other}`: use {}", NAMES.join(" or ")))),
    }
}

/// The name [`by_name`] takes for `device` (`other` for a device this crate never opens).
pub fn name(device: &Device) -> &'static str {
    match device {
        Device::Cpu => "cpu",
        Device::Cuda(_) => "cuda",
        _ => "other",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_is_always_there_and_unknown_names_are_refused() {
        assert_eq!(name(&by_name("cpu").unwrap()), "cpu");
        let e = by_name("tpu").unwrap_err().0;
        assert!(e.contains("unknown device `tpu`") && e.contains("cpu"), "{e}");
    }

    #[cfg(not(feature = "cuda"))]
    #[test]
    fn cuda_without_the_feature_says_how_to_get_it() {
        let e = by_name("cuda").unwrap_err().0;
        assert!(e.contains("scripts/cuda.sh build"), "{e}");
    }
}
