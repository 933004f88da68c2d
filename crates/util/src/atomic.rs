//! Files replaced whole: built beside their target under a recognisable temporary name
//! (`.NAME.hangar-TAG-PID-N`), then renamed over it, so a reader never sees half a file.
//! Shared by both wings (the cache's placing, the domain's writers, the CLI's outputs);
//! leftovers of a killed process are swept by name.

use std::io;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

static TMP_SEQ: AtomicU64 = AtomicU64::new(0);

/// The marker in the name of every temporary made beside a file it replaces.
const TMP_MARK: &str = ".hangar-";

/// A unique sibling path of `p` for building something before renaming it into place.
pub fn tmp_sibling(p: &Path, tag: &str) -> PathBuf {
    let n = TMP_SEQ.fetch_add(1, Ordering::Relaxed);
    let name = p.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    p.with_file_name(format!(".{name}{TMP_MARK}{tag}-{}-{n}", std::process::id()))
}

/// Removes the temporaries [`tmp_sibling`] made beside `p` (leftovers of a killed
/// process); returns how many. Only names of that exact shape are touched.
pub fn sweep_siblings(p: &Path) -> usize {
    let (Some(dir), Some(name)) = (p.parent(), p.file_name()) else { return 0 };
    let prefix = format!(".{}{TMP_MARK}", name.to_string_lossy());
    let Ok(entries) = std::fs::read_dir(if dir.as_os_str().is_empty() { Path::new(".") } else { dir }) else {
        return 0;
    };
    let mut n = 0;
    for e in entries.flatten() {
        if e.file_name().to_string_lossy().starts_with(&prefix) && remove_any(&e.path()).is_ok() {
            n += 1;
        }
    }
    n
}

/// Removes a file, a link or a whole directory, never following a link.
pub fn remove_any(p: &Path) -> io::Result<()> {
    match std::fs::symlink_metadata(p) {
        Ok(md) if md.is_dir() => std::fs::remove_dir_all(p),
        Ok(_) => std::fs::remove_file(p),
        Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(e),
    }
}

/// Replaces `path` with what `write` puts into a temporary beside it; on failure the
/// temporary is removed and `path` is left as it was. Leftovers of a killed writer of the
/// same path go first.
pub fn replace_with(path: &Path, tag: &str, write: impl FnOnce(&Path) -> io::Result<()>) -> io::Result<()> {
    sweep_siblings(path);
    let tmp = tmp_sibling(path, tag);
    let r = write(&tmp).and_then(|_| std::fs::rename(&tmp, path));
    if r.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    r
}

/// Replaces `path` with `bytes` (see [`replace_with`]). The file gets the ordinary
/// permissions of a new file (0666 less the umask), like any other output.
pub fn write(path: &Path, bytes: &[u8]) -> io::Result<()> {
    write_pieces(path, &[bytes])
}

/// [`write`] of `pieces`, one after another (a file made in parts is not joined first).
pub fn write_pieces(path: &Path, pieces: &[&[u8]]) -> io::Result<()> {
    replace_with(path, "new", |tmp| {
        let mut f = std::fs::File::create(tmp)?;
        pieces.iter().try_for_each(|p| io::Write::write_all(&mut f, p))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_failed_write_leaves_neither_temporary_nor_change() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.txt");
        std::fs::write(&p, "old").unwrap();
        std::fs::write(tmp_sibling(&p, "w"), "killed writer's leftover").unwrap();
        let r = replace_with(&p, "w", |t| {
            std::fs::write(t, "half")?;
            Err(io::Error::other("disk full"))
        });
        assert!(r.is_err());
        let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names, vec![std::ffi::OsString::from("a.txt")]);
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "old");
        replace_with(&p, "w", |t| std::fs::write(t, "new")).unwrap();
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "new");
    }
}
