//! Why the cache cannot be opened or held, and what to do about it.

use std::io;
use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum CacheError {
    #[error("the cache at {dir} is in use by another hangar process{holder}")]
    Locked { dir: PathBuf, holder: String },
    #[error("the workspace {ws} is in use by another hangar process (with another cache)")]
    WorkspaceLocked { ws: PathBuf },
    #[error("cannot open the cache at {dir}: {source}")]
    Io { dir: PathBuf, source: io::Error },
    #[error("the cache index at {dir} cannot be opened: {message}")]
    Index { dir: PathBuf, message: String },
}

impl hangar_util::hint::Hint for CacheError {
    fn hint(&self) -> Option<String> {
        Some(match self {
            CacheError::Locked { .. } => "wait for it to finish, or point this one at another cache with --cache-dir".into(),
            CacheError::WorkspaceLocked { .. } => {
                "wait for it to finish; two runs on one workspace would write each other's outputs".into()
            }
            CacheError::Io { .. } => return None,
            CacheError::Index { .. } => "if the disk was full, free space and run the command again (what an interrupted write leaves is removed at open, every intact entry kept); `hangar verify --repair` re-checks the object store".into(),
        })
    }
}
