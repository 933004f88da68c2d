//! The content-addressed object store: `objects/ab/cdef...`, read-only files named by
//! their blake3 hash, and the atomic placing of objects into the workspace.

use crate::fingerprint::{hash_file_contents, Hash};
use std::io;
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

static TMP_SEQ: AtomicU64 = AtomicU64::new(0);

/// A unique sibling path of `p` for building something before renaming it into place.
pub fn tmp_sibling(p: &Path, tag: &str) -> PathBuf {
    let n = TMP_SEQ.fetch_add(1, Ordering::Relaxed);
    let name = p.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    p.with_file_name(format!(".{name}.hangar-{tag}-{}-{n}", std::process::id()))
}

#[derive(Debug, Clone)]
pub struct ObjectStore {
    pub root: PathBuf,
}

impl ObjectStore {
    pub fn path_of(&self, h: &Hash) -> PathBuf {
        let hex = h.to_hex();
        self.root.join(&hex[..2]).join(&hex[2..])
    }

    pub fn contains(&self, h: &Hash) -> bool {
        self.path_of(h).is_file()
    }

    /// Moves the finished file `staged` into the store under `h` (its content hash);
    /// returns whether the object is new. An existing object is kept and `staged` dropped.
    pub fn insert(&self, staged: &Path, h: &Hash, exec: bool) -> io::Result<bool> {
        let dest = self.path_of(h);
        if dest.is_file() {
            std::fs::remove_file(staged)?;
            return Ok(false);
        }
        std::fs::create_dir_all(dest.parent().expect("object path has a parent"))?;
        let mode = if exec { 0o555 } else { 0o444 };
        std::fs::set_permissions(staged, std::fs::Permissions::from_mode(mode))?;
        std::fs::rename(staged, &dest)?;
        Ok(true)
    }

    /// Puts object `h` at `dest` atomically: a hard link (or a copy across file systems)
    /// made beside `dest`, then renamed over it.
    pub fn place(&self, h: &Hash, dest: &Path) -> io::Result<()> {
        let src = self.path_of(h);
        if let Some(parent) = dest.parent() {
            std::fs::create_dir_all(parent)?;
        }
        let tmp = tmp_sibling(dest, "new");
        if std::fs::hard_link(&src, &tmp).is_err() {
            std::fs::copy(&src, &tmp)?;
        }
        if dest.is_dir() {
            std::fs::remove_dir_all(dest)?;
        }
        std::fs::rename(&tmp, dest)
    }

    /// Every object: (hash named by its path, path, size).
    pub fn list(&self) -> io::Result<Vec<(String, PathBuf, u64)>> {
        let mut out = Vec::new();
        let Ok(dirs) = std::fs::read_dir(&self.root) else { return Ok(out) };
        for d in dirs {
            let d = d?;
            if !d.file_type()?.is_dir() {
                continue;
            }
            let prefix = d.file_name().to_string_lossy().into_owned();
            for f in std::fs::read_dir(d.path())? {
                let f = f?;
                let name = format!("{prefix}{}", f.file_name().to_string_lossy());
                out.push((name, f.path(), f.metadata()?.len()));
            }
        }
        out.sort();
        Ok(out)
    }

    /// Re-hashes one object; `Ok(false)` when its bytes no longer match its name.
    pub fn check(&self, name: &str, path: &Path) -> io::Result<bool> {
        Ok(hash_file_contents(path)?.to_hex().as_str() == name)
    }
}

/// Calls `syncfs` on the file system holding `dir`, so that everything written there so far
/// is durable before the index refers to it (one call per commit batch, not one per file).
pub fn sync_filesystem(dir: &Path) -> io::Result<()> {
    let f = std::fs::File::open(dir)?;
    use std::os::fd::AsRawFd;
    // SAFETY: `f` is an open descriptor for the duration of the call.
    let rc = unsafe { libc::syncfs(f.as_raw_fd()) };
    if rc == 0 {
        Ok(())
    } else {
        Err(io::Error::last_os_error())
    }
}
