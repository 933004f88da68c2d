//! Folders a command writes into (`report -o`, `variants --out`, `predict -o`, `rules
//! settings -o`): Hangar writes only into a folder that is new, empty, or one it made
//! itself, and replaces only one it made. A folder Hangar made carries [`MARKER`], a file
//! listing the entries Hangar wrote there; any other entry makes the folder the user's.
//! Without this, `hangar report -o .` replaced the whole workspace with a report.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// The file in a Hangar-made output folder naming what Hangar wrote there (one name a line).
pub const MARKER: &str = ".hangar-output";

/// Why a folder cannot be written into or replaced.
#[derive(Debug, thiserror::Error)]
pub enum OutputDirError {
    #[error("`{dir}` holds `{entry}`, which hangar did not write there; hangar writes only into a new or empty folder, or one it made")]
    NotOurs { dir: String, entry: String },
    #[error("`{dir}` would hold `{protected}` (the workspace, its cache or the pipeline); an output folder must not contain them")]
    Contains { dir: String, protected: String },
    #[error("`{dir}` is a file, not a folder")]
    NotADir { dir: String },
    #[error("cannot read `{dir}`: {source}")]
    Io { dir: String, source: std::io::Error },
}

impl crate::hint::Hint for OutputDirError {
    fn hint(&self) -> Option<String> {
        match self {
            OutputDirError::NotOurs { entry, .. } => {
                Some(format!("choose another folder (`-o report`), or move `{entry}` away"))
            }
            OutputDirError::Contains { .. } => Some("write into a folder of its own, such as `-o report`".into()),
            OutputDirError::NotADir { .. } => Some("name a folder (it is made when missing)".into()),
            OutputDirError::Io { .. } => None,
        }
    }
}

/// `p` absolute and without `.`/`..` components, resolving links in the longest existing
/// prefix (so `-o .`, `-o ..` and `-o link/..` name the folders they mean).
pub fn resolve(p: &Path) -> PathBuf {
    let abs = if p.is_absolute() {
        p.to_path_buf()
    } else {
        std::env::current_dir().map(|c| c.join(p)).unwrap_or_else(|_| p.to_path_buf())
    };
    let mut out = PathBuf::new();
    for c in abs.components() {
        match c {
            std::path::Component::ParentDir => {
                out = std::fs::canonicalize(&out).unwrap_or(out);
                out.pop();
            }
            std::path::Component::CurDir => {}
            other => out.push(other),
        }
    }
    std::fs::canonicalize(&out).unwrap_or(out)
}

/// Checks that `dir` may receive Hangar's files: missing, empty, or made by Hangar (every
/// entry listed in its [`MARKER`]), and not holding any of `protected` (the workspace, the
/// cache, the pipeline file). Returns the entries Hangar already wrote there.
pub fn check(dir: &Path, protected: &[&Path]) -> Result<BTreeSet<String>, OutputDirError> {
    let real = resolve(dir);
    let shown = || dir.display().to_string();
    for p in protected {
        let p = resolve(p);
        if p.starts_with(&real) {
            return Err(OutputDirError::Contains { dir: shown(), protected: p.display().to_string() });
        }
    }
    let io = |source| OutputDirError::Io { dir: shown(), source };
    match std::fs::symlink_metadata(&real) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(BTreeSet::new()),
        Err(e) => return Err(io(e)),
        Ok(md) if !md.is_dir() => return Err(OutputDirError::NotADir { dir: shown() }),
        Ok(_) => {}
    }
    let listed = listed(&real);
    for e in std::fs::read_dir(&real).map_err(io)? {
        let name = e.map_err(io)?.file_name().to_string_lossy().into_owned();
        if name != MARKER && !listed.contains(&name) {
            return Err(OutputDirError::NotOurs { dir: shown(), entry: name });
        }
    }
    Ok(listed)
}

/// The entries `dir`'s marker lists (none without one).
fn listed(dir: &Path) -> BTreeSet<String> {
    std::fs::read_to_string(dir.join(MARKER))
        .map(|t| t.lines().filter(|l| !l.is_empty()).map(str::to_string).collect())
        .unwrap_or_default()
}

/// Records every entry now in `dir` as Hangar's: call after writing into a folder that
/// [`check`] allowed (it was empty or Hangar's, so everything in it is Hangar's).
pub fn mark(dir: &Path) -> std::io::Result<()> {
    let mut names: BTreeSet<String> = BTreeSet::new();
    for e in std::fs::read_dir(dir)? {
        let name = e?.file_name().to_string_lossy().into_owned();
        if name != MARKER && !name.contains('\n') {
            names.insert(name);
        }
    }
    let text: String = names.iter().map(|n| format!("{n}\n")).collect();
    std::fs::write(dir.join(MARKER), text)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_new_empty_or_marked_folders_are_ours() {
        let t = tempfile::tempdir().unwrap();
        let d = t.path().join("out");
        assert!(check(&d, &[]).unwrap().is_empty());
        std::fs::create_dir(&d).unwrap();
        assert!(check(&d, &[]).is_ok());
        std::fs::write(d.join("index.html"), "x").unwrap();
        assert!(matches!(check(&d, &[]), Err(OutputDirError::NotOurs { .. })));
        mark(&d).unwrap();
        assert_eq!(check(&d, &[]).unwrap().into_iter().collect::<Vec<_>>(), ["index.html"]);
        std::fs::write(d.join("notes.txt"), "mine").unwrap();
        assert!(matches!(check(&d, &[]), Err(OutputDirError::NotOurs { entry, .. }) if entry == "notes.txt"));
    }

    #[test]
    fn a_folder_holding_the_workspace_is_refused_however_it_is_spelled() {
        let t = tempfile::tempdir().unwrap();
        let ws = t.path().join("ws");
        std::fs::create_dir_all(ws.join("sub")).unwrap();
        for spelled in [ws.clone(), ws.join("."), ws.join("sub/.."), t.path().to_path_buf()] {
            assert!(matches!(check(&spelled, &[&ws]), Err(OutputDirError::Contains { .. })), "{spelled:?}");
        }
        assert!(check(&ws.join("sub/report"), &[&ws]).is_ok());
    }
}
