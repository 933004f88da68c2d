//! Workspace paths by the shortest name the kernel resolves: relative to the current
//! directory when that is the workspace (as it is for `hangar run` in it), absolute
//! otherwise.
//!
//! A no-op run at 10^5 jobs makes two `stat`s a job, and most of each was the kernel
//! walking the workspace's own path, component by component, before the file's
//! (`/tmp/ws/data/x.txt` is four lookups, `data/x.txt` two). Sound because Hangar never
//! changes its current directory (jobs get theirs as child processes).

use std::borrow::Cow;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

static CWD: OnceLock<Option<PathBuf>> = OnceLock::new();

/// `rel` (workspace-relative, or absolute for a file outside it) as a path to open.
pub fn path<'r>(ws: &Path, rel: &'r str) -> Cow<'r, Path> {
    let cwd = CWD.get_or_init(|| std::env::current_dir().ok());
    let p = Path::new(rel);
    if !rel.is_empty() && p.is_relative() && cwd.as_deref() == Some(ws) {
        Cow::Borrowed(p)
    } else {
        Cow::Owned(ws.join(p))
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_path_is_relative_only_inside_the_current_directory() {
        let cwd = std::env::current_dir().unwrap();
        assert_eq!(super::path(&cwd, "data/a.txt").as_ref(), std::path::Path::new("data/a.txt"));
        assert_eq!(super::path(&cwd, "/etc/hosts").as_ref(), std::path::Path::new("/etc/hosts"));
        assert_eq!(super::path(&cwd, "").as_ref(), cwd.as_path());
        let other = cwd.join("elsewhere");
        assert_eq!(super::path(&other, "data/a.txt").as_ref(), other.join("data/a.txt"));
    }
}
