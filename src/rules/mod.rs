//! Expert meshing rules (stub: being written).
