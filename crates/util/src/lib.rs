//! The leaf every Hangar crate may use: whole-file replacement (`atomic`), reading user
//! text and YAML with places for errors (`text`), did-you-mean (`suggest`), the one seeded
//! generator (`rng`), byte counts for people (`bytes`), freeing large values off the critical
//! path (`drop`), a stderr that never panics (`stderr`, [`errln!`]), output folders
//! Hangar may write into or replace (`output_dir`), errors that carry what to do next as
//! data (`hint`).
//!
//! This crate knows nothing about pipelines, jobs or aircraft, and depends on no other
//! Hangar crate.

pub mod atomic;
pub mod bytes;
pub mod drop;
pub mod hint;
pub mod locate;
pub mod output_dir;
pub mod part;
pub mod rng;
pub mod stderr;
pub mod suggest;
pub mod text;
pub mod yaml;
