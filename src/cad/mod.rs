//! CAD-surface assignment and voting (stub: being written).
