//! Publication: a finished job's staged outs become objects, a journal line, and
//! workspace files, in that order; and the placing of recorded outputs into the
//! workspace, shared with restoring from the cache. It sees a job only as its staging
//! directory and declared outs ([`Staged`]), so the cache needs nothing of `exec`.
//!
//! What a job leaves in its staging directory is read without following anything: an out
//! may hold regular files and directories only. A symbolic link, a FIFO, a socket or a
//! device is refused with the path named, so publishing never reads, chmods or adopts a
//! file outside the staging directory. A file with more than one hard link (the job linked
//! something in rather than writing it) is stored as a copy, so the other names keep
//! their inode and mode.

use super::journal::Journal;
use super::objects::ObjectStore;
use super::{JobRecord, LatestEntry, OutputFile};
use crate::fingerprint::Fingerprinter;
use hangar_util::atomic::{remove_any, tmp_sibling};
use std::collections::HashSet;
use std::io;
use std::os::unix::fs::{MetadataExt, OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// A finished job as publication sees it: where it staged its outs, and which.
pub struct Staged<'a> {
    /// `staging/<out path>` holds each out.
    pub staging: &'a Path,
    /// Declared outs, workspace-relative (a trailing `/` marks a directory).
    pub outs: &'a [String],
}

impl Staged<'_> {
    fn path_of(&self, out: &str) -> PathBuf {
        self.staging.join(out.trim_end_matches('/'))
    }
}

/// What a publishing task needs of the cache and the workspace.
#[derive(Clone)]
pub struct Publisher {
    pub objects: ObjectStore,
    pub fingerprints: Fingerprinter,
    pub journal: Arc<Journal>,
    /// The workspace, canonical.
    pub ws: PathBuf,
    /// A write-mode run: each journal line says its push is owed (a kill before the push
    /// leaves the next write-mode run to make it).
    pub push: bool,
    /// Whether a workspace path is an output the workspace's own record of its runs lists
    /// (`hangar.lock`, which the CLI knows): hangar made it, even when this cache does not
    /// know it (a new cache, a deleted one, a clone with committed outputs).
    pub recorded: Option<RecordedOutputs>,
}

/// See [`Publisher::recorded`]; asked only for a file at an out that nothing else vouches for.
pub type RecordedOutputs = Arc<dyn Fn(&str) -> bool + Send + Sync>;

/// Why a finished job's outs cannot be published: the job fails with this message.
#[derive(Debug, thiserror::Error)]
pub enum PublishError {
    #[error("out `{rel}` is a symbolic link{to}; an out holds regular files and directories only")]
    Link { rel: String, to: String },
    #[error(
        "out `{rel}` is not a regular file (a FIFO, socket or device); an out holds regular files and directories only"
    )]
    Special { rel: String },
    #[error("out `{rel}` is not a regular file; an out holds regular files and directories only")]
    NotAFile { rel: String },
    #[error("out `{out}` is not a regular file or directory")]
    NotAFileOrDir { out: String },
    #[error("out `{out}` is declared as a directory but the job wrote a file")]
    FileForDir { out: String },
    #[error("the job did not produce its out `{out}` (write it to the path that `${{out}}`/`${{outs}}` gives; it points into a staging directory)")]
    Missing { out: String },
    #[error(
        "the folder `{rel}` above out `{out}` was replaced by a link; outs are written into the folders hangar made"
    )]
    LinkedParent { rel: String, out: String },
    #[error("cannot read the folder above out `{out}`: {source}")]
    Parent { out: String, source: io::Error },
    /// Reading (`read`), copying (`copy`) or storing (`store`) a staged file failed.
    #[error("cannot {what} out `{rel}`: {source}")]
    Io { what: &'static str, rel: String, source: io::Error },
    #[error("cannot read out `{rel}/`: {source}")]
    ReadDir { rel: String, source: io::Error },
    /// A directory entry's type cannot be read (the bare message, as it always was).
    #[error("{0}")]
    EntryType(io::Error),
    #[error("cannot place outputs in the workspace: {0}")]
    Place(io::Error),
    #[error("publishing panicked: {0}")]
    Panicked(String),
    #[error("out `{out}` would replace `{rel}`, which hangar did not make")]
    NotOurs { out: String, rel: String },
}

impl hangar_util::hint::Hint for PublishError {
    fn hint(&self) -> Option<String> {
        match self {
            PublishError::Link { .. } => {
                Some("copy the file into the out (`cp -L`), or write its path into a file".into())
            }
            PublishError::NotOurs { rel, .. } => Some(format!(
                "move `{rel}` away (or name another out) and run again; hangar replaces only what it wrote"
            )),
            _ => None,
        }
    }
}

fn link_error(rel: &str, abs: &Path) -> PublishError {
    let to = std::fs::read_link(abs).map(|t| format!(" (-> {})", t.display())).unwrap_or_default();
    PublishError::Link { rel: rel.to_string(), to }
}

fn io_err<'a>(what: &'static str, rel: &'a str) -> impl FnOnce(io::Error) -> PublishError + 'a {
    move |source| PublishError::Io { what, rel: rel.to_string(), source }
}

/// The staged files of a directory out, relative to it, refusing anything but regular
/// files and directories. Never follows a link.
fn walk_staged(dir: &Path, base: &str) -> Result<Vec<(String, PathBuf)>, PublishError> {
    let mut out = Vec::new();
    for (rel, abs, ft) in walk_entries(dir, base)? {
        if ft.is_file() {
            out.push((rel, abs));
        } else if ft.is_symlink() {
            return Err(link_error(&rel, &abs));
        } else {
            return Err(PublishError::Special { rel });
        }
    }
    out.sort();
    Ok(out)
}

/// Every entry below `dir` that is not a folder, without following links: (path relative
/// to the workspace, with `base` in front; path; type), in traversal order. Shared by
/// publishing (what a job staged) and the ownership check (what is already at an out).
fn walk_entries(dir: &Path, base: &str) -> Result<Vec<(String, PathBuf, std::fs::FileType)>, PublishError> {
    let mut out = Vec::new();
    let mut stack = vec![(dir.to_path_buf(), base.to_string())];
    while let Some((abs, rel)) = stack.pop() {
        let read_dir = |source| PublishError::ReadDir { rel: rel.clone(), source };
        for entry in std::fs::read_dir(&abs).map_err(read_dir)? {
            let entry = entry.map_err(read_dir)?;
            let child = format!("{rel}/{}", entry.file_name().to_string_lossy());
            let ft = entry.file_type().map_err(PublishError::EntryType)?;
            if ft.is_dir() {
                stack.push((entry.path(), child));
            } else {
                out.push((child, entry.path(), ft));
            }
        }
    }
    Ok(out)
}

/// Checks that no folder from the cache's `tmp/` down to `staged` (the staging directory
/// and its run folder included: a job can reach those too) was replaced by a link.
fn check_parents(staging: &Path, staged: &Path, out: &str) -> Result<(), PublishError> {
    let tmp_root = staging.parent().and_then(Path::parent).unwrap_or(staging);
    let mut p = staged.parent();
    while let Some(dir) = p {
        if !dir.starts_with(tmp_root) {
            return Ok(());
        }
        match std::fs::symlink_metadata(dir) {
            Ok(md) if md.is_dir() => {}
            Ok(_) => {
                let rel = dir.strip_prefix(staging).unwrap_or(dir).to_string_lossy().into_owned();
                return Err(PublishError::LinkedParent { rel, out: out.to_string() });
            }
            Err(source) => return Err(PublishError::Parent { out: out.to_string(), source }),
        }
        p = dir.parent();
    }
    Ok(())
}

/// Hashes one staged file without following links; a file with other hard links is first
/// copied to a fresh inode beside it. Returns (path to store, hash, size, executable).
fn prepare_file(rel: &str, abs: &Path) -> Result<(PathBuf, blake3::Hash, u64, bool), PublishError> {
    let open = |p: &Path| std::fs::OpenOptions::new().read(true).custom_flags(libc::O_NOFOLLOW).open(p);
    let mut f = open(abs).map_err(|e| match e.raw_os_error() {
        Some(libc::ELOOP) => link_error(rel, abs),
        _ => io_err("read", rel)(e),
    })?;
    let md = f.metadata().map_err(io_err("read", rel))?;
    if !md.is_file() {
        return Err(PublishError::NotAFile { rel: rel.to_string() });
    }
    let exec = md.permissions().mode() & 0o111 != 0;
    let mut path = abs.to_path_buf();
    if md.nlink() > 1 {
        let copy = tmp_sibling(abs, "copy");
        let mut dst = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .mode(0o600)
            .open(&copy)
            .map_err(io_err("copy", rel))?;
        std::io::copy(&mut f, &mut dst).map_err(io_err("copy", rel))?;
        f = open(&copy).map_err(io_err("read", rel))?;
        path = copy;
    }
    let mut h = blake3::Hasher::new();
    h.update_reader(&mut f).map_err(io_err("read", rel))?;
    // The size is what was hashed, not what a stat said before.
    Ok((path, h.finalize(), h.count(), exec))
}

impl super::Cache {
    /// What publishes into and restores the workspace `ws` (canonical) from this cache.
    pub fn publisher(&self, ws: &Path) -> Publisher {
        Publisher {
            objects: self.objects.clone(),
            fingerprints: self.fingerprints.clone(),
            journal: self.journal.clone(),
            ws: ws.to_path_buf(),
            push: false,
            recorded: None,
        }
    }
}

impl Publisher {
    /// Moves a finished job's staged outs into the object store, journals the record that
    /// `record` builds from the manifest, then places the outs in the workspace.
    /// `previous` lists the files this job's last record placed: those may be replaced;
    /// anything else already at an out must be hangar's by its bytes ([`Publisher::check_owned`]).
    pub fn publish(
        &self,
        job: Staged,
        key: &str,
        latest: Option<&(String, LatestEntry)>,
        previous: &[String],
        record: impl FnOnce(Vec<OutputFile>) -> JobRecord,
    ) -> Result<JobRecord, PublishError> {
        let mut outputs = Vec::new();
        for out in job.outs {
            let staged = job.path_of(out);
            let base = out.trim_end_matches('/');
            check_parents(job.staging, &staged, base)?;
            let md = std::fs::symlink_metadata(&staged).map_err(|_| PublishError::Missing { out: out.to_string() })?;
            let files: Vec<(String, PathBuf)> = if md.is_dir() {
                walk_staged(&staged, base)?
            } else if md.is_file() {
                if out.ends_with('/') {
                    return Err(PublishError::FileForDir { out: out.to_string() });
                }
                vec![(base.to_string(), staged.clone())]
            } else if md.file_type().is_symlink() {
                return Err(link_error(base, &staged));
            } else {
                return Err(PublishError::NotAFileOrDir { out: out.to_string() });
            };
            for (rel, abs) in files {
                let (path, h, size, exec) = prepare_file(&rel, &abs)?;
                self.objects.insert(&path, &h, exec).map_err(io_err("store", &rel))?;
                outputs.push(OutputFile { path: rel, hash: h.to_hex().to_string(), size, exec });
            }
        }
        let rec = record(outputs);
        // Before the journal line: a refused placement must not leave a record that a later
        // restore would place.
        let known: HashSet<&str> = previous.iter().map(String::as_str).collect();
        self.check_owned(job.outs, &known)?;
        // Best effort: without the line, a kill before the next index commit only costs a
        // re-run of this job.
        let _ = self.journal.append_job(key, &rec, latest, self.push);
        self.place_unchecked(job.outs, &rec.outputs).map_err(PublishError::Place)?;
        Ok(rec)
    }

    /// Refuses to place `outs` over anything hangar did not make: each file already at an
    /// out must be one of `known` (what hangar placed there), an output the workspace's
    /// `hangar.lock` lists ([`Publisher::recorded`]), or hold bytes that are an object of
    /// the store (hangar made them, here or elsewhere: a `pull` over a clone's identical
    /// files). A link or special file at an out is never hangar's. Without this, a stage
    /// whose out named an existing folder or file (`p.yaml`, a folder of the user's)
    /// replaced it without a word.
    pub fn check_owned(&self, outs: &[String], known: &HashSet<&str>) -> Result<(), PublishError> {
        for out in outs {
            let base = out.trim_end_matches('/');
            let target = self.ws.join(base);
            let Ok(md) = std::fs::symlink_metadata(&target) else { continue };
            let files = if md.is_dir() {
                walk_entries(&target, base)?
            } else {
                vec![(base.to_string(), target.clone(), md.file_type())]
            };
            for (rel, abs, ft) in files {
                if known.contains(rel.as_str()) || (ft.is_file() && self.recorded.as_ref().is_some_and(|r| r(&rel))) {
                    continue;
                }
                let ours = ft.is_file()
                    && crate::fingerprint::hash_file_contents(&abs).is_ok_and(|h| self.objects.contains(&h));
                if !ours {
                    return Err(PublishError::NotOurs { out: base.to_string(), rel });
                }
            }
        }
        Ok(())
    }

    /// Places the recorded files of `outs` into the workspace, atomically per out: a file
    /// by rename over the old one, a directory built beside the old one and swapped in.
    /// Every object is checked on the way; a corrupt one fails the placement (see
    /// `CorruptObject`) and nothing of that out changes.
    /// A record's own files count as hangar's (it placed them before: restoring, pulling
    /// by the lock, checking a run out); anything else at an out is checked
    /// ([`Publisher::check_owned`]).
    pub fn place(&self, outs: &[String], outputs: &[OutputFile]) -> std::io::Result<()> {
        let known: HashSet<&str> = outputs.iter().map(|o| o.path.as_str()).collect();
        self.check_owned(outs, &known).map_err(std::io::Error::other)?;
        self.place_unchecked(outs, outputs)
    }

    fn place_unchecked(&self, outs: &[String], outputs: &[OutputFile]) -> std::io::Result<()> {
        let r = self.place_all(outs, outputs);
        if r.is_err() {
            self.journal.mark_unclean();
        }
        r
    }

    fn place_all(&self, outs: &[String], outputs: &[OutputFile]) -> std::io::Result<()> {
        let (ws, fp) = (&self.ws, &self.fingerprints);
        // Whoever made the record (a remote, a journal line, a checkout), it never writes
        // over version control, the workspace's hangar files or the cache.
        for out in outs {
            if let Some(why) = super::protected_out(out) {
                return Err(std::io::Error::other(format!("refusing to place out `{out}`, {why}")));
            }
        }
        for out in outs {
            let base = out.trim_end_matches('/');
            let target = ws.join(base);
            ensure_inside(ws, &target)?;
            let mine: Vec<&OutputFile> = outputs.iter().filter(|o| covers(base, &o.path)).collect();
            let is_dir = out.ends_with('/') || mine.iter().any(|o| o.path != base);
            self.journal.note_placing(&target)?;
            if !is_dir {
                if let Some(o) = mine.first() {
                    self.objects.place(&o.hash(), &target)?;
                    fp.remember(&o.path, &std::fs::metadata(&target)?, &o.hash());
                }
                continue;
            }
            if let Some(parent) = target.parent() {
                super::objects::ensure_dir(parent)?;
            }
            let tmp = tmp_sibling(&target, "dir");
            std::fs::create_dir_all(&tmp)?;
            let built =
                mine.iter().try_for_each(|o| self.objects.place_new(&o.hash(), &tmp.join(&o.path[base.len() + 1..])));
            if let Err(e) = built {
                let _ = std::fs::remove_dir_all(&tmp);
                return Err(e);
            }
            if std::fs::symlink_metadata(&target).is_ok() {
                let old = tmp_sibling(&target, "old");
                std::fs::rename(&target, &old)?;
                std::fs::rename(&tmp, &target)?;
                remove_any(&old)?;
            } else {
                std::fs::rename(&tmp, &target)?;
            }
            for o in &mine {
                if let Ok(md) = std::fs::metadata(ws.join(&o.path)) {
                    fp.remember(&o.path, &md, &o.hash());
                }
            }
        }
        Ok(())
    }
}

/// Whether recorded output path `o` belongs to out `base` (the file, or a file under it).
pub(crate) fn covers(base: &str, o: &str) -> bool {
    o == base || (o.len() > base.len() && o.starts_with(base) && o.as_bytes()[base.len()] == b'/')
}

/// Refuses a target whose existing ancestors lead outside the workspace through a link.
fn ensure_inside(ws: &Path, target: &Path) -> std::io::Result<()> {
    let mut probe = target.parent();
    while let Some(p) = probe {
        if p.exists() {
            let real = std::fs::canonicalize(p)?;
            if !real.starts_with(ws) {
                return Err(std::io::Error::other(format!(
                    "`{}` leads outside the workspace (through a symbolic link)",
                    target.display()
                )));
            }
            return Ok(());
        }
        probe = p.parent();
    }
    Ok(())
}
