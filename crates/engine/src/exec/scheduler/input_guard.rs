//! Inputs held still across a job. A job's key names its input files by the content they
//! had when the key was computed; a file edited while the job runs (or between the key and
//! the start) would put the edited content's output under the old content's key, and a
//! later run with the old content back would restore it as if it were right. So each input
//! file's content is checked against the key as the attempt starts (cheap: the stat cache
//! answers when the file is the one it hashed), its identity (size, mtime, ctime, inode,
//! device) taken then and again when the attempt ends. Any difference fails the attempt
//! before anything is published, naming the file (Bazel and ninja do the same).
//!
//! Only `Input` components are watched: files no job produces. Upstream outputs are
//! hangar's own and are named by their recorded hashes.

use super::keys::KeyComponent;
use crate::fingerprint::{Fingerprinter, Hash};
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Identity {
    size: u64,
    mtime_ns: i128,
    ctime_ns: i128,
    ino: u64,
    dev: u64,
}

impl Identity {
    fn of(p: &Path) -> Option<Identity> {
        let md = std::fs::metadata(p).ok()?;
        let ns = |s: i64, n: i64| s as i128 * 1_000_000_000 + n as i128;
        Some(Identity {
            size: md.size(),
            mtime_ns: ns(md.mtime(), md.mtime_nsec()),
            ctime_ns: ns(md.ctime(), md.ctime_nsec()),
            ino: md.ino(),
            dev: md.dev(),
        })
    }
}

/// An input that moved: the attempt fails with this.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum InputChanged {
    #[error("input `{0}` changed after the job's key was computed; the job did not run")]
    BeforeStart(String),
    #[error("input `{0}` changed while the job ran; its result is not kept (it may come from either content)")]
    WhileRunning(String),
}

impl hangar_util::hint::Hint for InputChanged {
    fn hint(&self) -> Option<String> {
        Some("run again once the file stays still".into())
    }
}

/// One job's input files, their key hashes and their identities at the attempt's start.
pub struct InputGuard {
    files: Vec<(String, PathBuf, Option<Identity>)>,
}

/// The `Input` components of a key: (path as the key names it, hash in the key).
pub fn inputs_of(components: &[(KeyComponent, Hash)]) -> Vec<(String, Hash)> {
    components
        .iter()
        .filter_map(|(c, h)| match c {
            KeyComponent::Input { path } => Some((path.clone(), *h)),
            _ => None,
        })
        .collect()
}

impl InputGuard {
    /// Takes each input's identity now (the attempt is about to start), after checking that
    /// its content is still the key's: a file edited between the key and the start would
    /// run the job on content its key does not name. `part_of` gives the bytes of a file a
    /// built-in reads only part of (`Builtin::input_part`), hashed as the key hashed them.
    pub fn before(
        ws: &Path,
        inputs: Vec<(String, Hash)>,
        fp: &Fingerprinter,
        part_of: &dyn Fn(&str, &Path) -> Option<Vec<u8>>,
    ) -> Result<InputGuard, InputChanged> {
        let mut files = Vec::with_capacity(inputs.len());
        for (rel, h) in inputs {
            let abs = crate::near::path(ws, &rel).into_owned();
            let id = Identity::of(&abs);
            let now = match part_of(&rel, &abs) {
                Some(part) => Some(crate::fingerprint::hash_bytes(&part)),
                None => fp.file(&rel, &abs).ok(),
            };
            if now != Some(h) {
                return Err(InputChanged::BeforeStart(rel));
            }
            files.push((rel, abs, id));
        }
        Ok(InputGuard { files })
    }

    /// After the attempt: an error naming the first input whose identity moved while the
    /// job ran (any write changes its ctime).
    pub fn after(&self) -> Result<(), InputChanged> {
        for (rel, abs, id) in &self.files {
            if Identity::of(abs) != *id {
                return Err(InputChanged::WhileRunning(rel.clone()));
            }
        }
        Ok(())
    }
}
