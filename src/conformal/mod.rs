//! Conformal prediction (stub: being written).
