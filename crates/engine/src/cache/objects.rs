//! The content-addressed object store: `objects/ab/cdef...`, read-only files named by
//! their blake3 hash, and the verified, atomic placing of objects into the workspace.
//!
//! Placing re-hashes the object's bytes on the way out: a corrupt object is never put in
//! the workspace (it is dropped, and the caller treats the job as a miss). Workspace files
//! are independent copies by default (a reflink where the file system has one, else a byte
//! copy), so editing a published output can never change the cache; hard links, which
//! share the object's inode, are taken only on request ([`LinkMode::Hardlink`]).

use crate::fingerprint::Hash;
use std::io::{self, Read, Write};
use std::os::fd::AsRawFd;
use std::os::unix::fs::{MetadataExt, OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};

use hangar_util::atomic::tmp_sibling;

/// How objects are put into the workspace (DVC's `cache.type`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LinkMode {
    /// An independent file: a reflink (copy-on-write clone) where the file system has
    /// them, else a byte copy. The default: nothing done to a workspace file reaches the
    /// cache.
    #[default]
    Copy,
    /// A hard link to the object: no extra space, but the workspace file *is* the object,
    /// so an edit in place (after `chmod u+w`) corrupts it; `hangar verify` finds that and
    /// placing refuses the object afterwards.
    Hardlink,
}

impl std::str::FromStr for LinkMode {
    type Err = String;
    fn from_str(s: &str) -> Result<LinkMode, String> {
        match s {
            "copy" | "reflink" => Ok(LinkMode::Copy),
            "hardlink" => Ok(LinkMode::Hardlink),
            other => Err(format!("unknown link mode `{other}` (expected `copy` or `hardlink`)")),
        }
    }
}

/// An object whose bytes no longer match its name; carried inside an `io::Error` of kind
/// `InvalidData` so callers can tell it from other I/O failures.
#[derive(Debug, thiserror::Error)]
#[error("object {hash} is corrupt (its bytes no longer match its hash); it was dropped from the cache")]
pub(crate) struct CorruptObject {
    pub hash: String,
}

impl CorruptObject {
    /// The corrupt object's hash when `e` is one.
    pub fn of(e: &io::Error) -> Option<&CorruptObject> {
        e.get_ref().and_then(|inner| inner.downcast_ref::<CorruptObject>())
    }
}

#[derive(Debug, Clone)]
pub struct ObjectStore {
    pub root: PathBuf,
    pub mode: LinkMode,
}

impl ObjectStore {
    pub fn new(root: PathBuf) -> ObjectStore {
        ObjectStore { root, mode: LinkMode::default() }
    }

    pub fn path_of(&self, h: &Hash) -> PathBuf {
        let hex = h.to_hex();
        self.root.join(&hex[..2]).join(&hex[2..])
    }

    pub fn contains(&self, h: &Hash) -> bool {
        self.path_of(h).is_file()
    }

    /// Moves the finished file `staged` (a regular file with one link, hashed to `h` by
    /// the caller) into the store; returns whether the object is new. An existing object
    /// is replaced, not trusted: the bytes just hashed are known to be right, the old ones
    /// may have rotted.
    pub fn insert(&self, staged: &Path, h: &Hash, exec: bool) -> io::Result<bool> {
        let dest = self.path_of(h);
        let existed = dest.is_file();
        ensure_dir(dest.parent().expect("object path has a parent"))?;
        let mode = if exec { 0o555 } else { 0o444 };
        std::fs::set_permissions(staged, std::fs::Permissions::from_mode(mode))?;
        std::fs::rename(staged, &dest)?;
        Ok(!existed)
    }

    /// Puts object `h` at `dest` atomically (built beside `dest`, then renamed over it),
    /// after checking its bytes. A corrupt object is removed from the store and reported
    /// as [`CorruptObject`].
    pub fn place(&self, h: &Hash, dest: &Path) -> io::Result<()> {
        if let Some(parent) = dest.parent() {
            ensure_dir(parent)?;
        }
        let tmp = tmp_sibling(dest, "new");
        if let Err(e) = self.materialize(h, &tmp) {
            let _ = std::fs::remove_file(&tmp);
            return Err(e);
        }
        let mut renamed = std::fs::rename(&tmp, dest);
        // A folder where the file goes (an out that was a folder before): replaced.
        if renamed.is_err() && std::fs::symlink_metadata(dest).is_ok_and(|m| m.is_dir()) {
            renamed = std::fs::remove_dir_all(dest).and_then(|()| std::fs::rename(&tmp, dest));
        }
        // Renaming a hard link onto a name of the same inode succeeds and does nothing
        // (POSIX): the temporary must not stay behind. A copy is a new inode, always moved.
        if renamed.is_err() || self.mode == LinkMode::Hardlink {
            let _ = std::fs::remove_file(&tmp);
        }
        renamed
    }

    /// Writes verified object `h` at the fresh path `dest` (no temporary: for files inside
    /// a directory that is itself built beside its target).
    pub fn place_new(&self, h: &Hash, dest: &Path) -> io::Result<()> {
        if let Some(parent) = dest.parent() {
            ensure_dir(parent)?;
        }
        self.materialize(h, dest)
    }

    fn materialize(&self, h: &Hash, dest: &Path) -> io::Result<()> {
        let src = self.path_of(h);
        // An object is a regular file; anything else (a link a cache from before this
        // rule adopted) is corrupt, and is never linked or followed.
        let md = std::fs::symlink_metadata(&src)?;
        let ok = md.is_file()
            && match self.mode {
                LinkMode::Hardlink => {
                    let ok = hash_regular(&src)? == *h;
                    if ok && std::fs::hard_link(&src, dest).is_err() {
                        // Another file system: fall back to a copy.
                        copy_verified(&src, dest, h)?
                    } else {
                        ok
                    }
                }
                LinkMode::Copy => copy_verified(&src, dest, h)?,
            };
        if ok {
            return Ok(());
        }
        let _ = std::fs::remove_file(dest);
        // Only the inode that failed: a job publishing the same bytes may have renamed a
        // good object onto the name meanwhile.
        if std::fs::symlink_metadata(&src).is_ok_and(|now| now.ino() == md.ino() && now.dev() == md.dev()) {
            let _ = std::fs::remove_file(&src);
        }
        Err(io::Error::new(io::ErrorKind::InvalidData, CorruptObject { hash: h.to_hex().to_string() }))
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

    /// Re-hashes one object; `Ok(false)` when its bytes no longer match its name or it
    /// is not a regular file.
    pub fn check(&self, name: &str, path: &Path) -> io::Result<bool> {
        if !std::fs::symlink_metadata(path)?.is_file() {
            return Ok(false);
        }
        Ok(hash_regular(path)?.to_hex().as_str() == name)
    }
}

/// The hash of a regular file, opened without following a link.
fn hash_regular(path: &Path) -> io::Result<Hash> {
    let mut f = std::fs::OpenOptions::new().read(true).custom_flags(libc::O_NOFOLLOW).open(path)?;
    let mut h = blake3::Hasher::new();
    h.update_reader(&mut f)?;
    Ok(h.finalize())
}

/// `dir` as a folder, made with its parents when it is not one yet: one `stat` where it
/// exists (a store shard, an out's folder), where `create_dir_all` tries a `mkdir` first.
pub(crate) fn ensure_dir(dir: &Path) -> io::Result<()> {
    if dir.is_dir() {
        return Ok(());
    }
    std::fs::create_dir_all(dir)
}

/// Which end of [`copy_hashing`] failed.
pub(crate) enum CopySide {
    Read,
    Write,
}

/// Copies at most `limit` bytes of `src` into `dst`, each through `h` on the way, in
/// chunks of up to 1 MiB; a failure says which end it came from.
pub(crate) fn copy_hashing(
    src: &mut impl Read,
    limit: u64,
    dst: &mut impl Write,
    h: &mut blake3::Hasher,
) -> Result<(), (CopySide, io::Error)> {
    let mut buf = vec![0u8; limit.clamp(1, 1 << 20) as usize];
    let mut src = src.take(limit);
    loop {
        let n = match src.read(&mut buf) {
            Ok(0) => return Ok(()),
            Ok(n) => n,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
            Err(e) => return Err((CopySide::Read, e)),
        };
        h.update(&buf[..n]);
        dst.write_all(&buf[..n]).map_err(|e| (CopySide::Write, e))?;
    }
}

/// Copies `src` to the new file `dest` (a reflink when the file system can, else the
/// bytes), hashing what it reads; `Ok(false)` when the hash is not `h`. The copy keeps
/// the object's read-only mode.
fn copy_verified(src: &Path, dest: &Path, h: &Hash) -> io::Result<bool> {
    let mut s = std::fs::OpenOptions::new().read(true).custom_flags(libc::O_NOFOLLOW).open(src)?;
    let src_md = s.metadata()?;
    let mode = src_md.permissions().mode() & 0o777;
    let mut d = std::fs::OpenOptions::new().write(true).create_new(true).mode(0o600).open(dest)?;
    let mut hasher = blake3::Hasher::new();
    // SAFETY: both descriptors are open for the duration of the call.
    let cloned = unsafe { libc::ioctl(d.as_raw_fd(), libc::FICLONE, s.as_raw_fd()) } == 0;
    if cloned {
        hasher.update_reader(&mut s)?;
    } else {
        // The size the open file had, and no read only to find the end: bytes appended
        // since are left out, any other change fails the hash.
        copy_hashing(&mut s, src_md.len(), &mut d, &mut hasher).map_err(|(_, e)| e)?;
    }
    if hasher.finalize() != *h {
        return Ok(false);
    }
    // The object's mtime, as a hard link would show: a fresh one would make the stat
    // cache re-hash every restored file once (the racy-clean rule), and any later edit
    // still moves the mtime away from it.
    if let Ok(t) = src_md.modified() {
        let _ = d.set_modified(t);
    }
    d.set_permissions(std::fs::Permissions::from_mode(mode))?;
    Ok(true)
}

/// Up to this many objects a commit syncs each (file, directory, store root); more, and
/// one `syncfs` is cheaper than the calls.
pub(crate) const SYNC_EACH_UP_TO: usize = 8;

/// Makes objects `hashes` durable one by one: each file, each shard directory naming it
/// and the store's root (a shard may be new). A `syncfs` writes back every dirty page of
/// the file system, other programs' too: an add-one run committing two objects waited on
/// whatever the machine had written before it (`benches/snakemake.sh` alternates with a
/// tool that writes).
pub(crate) fn sync_objects(store: &ObjectStore, hashes: &[Hash]) -> io::Result<()> {
    let mut dirs = std::collections::BTreeSet::new();
    for h in hashes {
        let path = store.path_of(h);
        std::fs::File::open(&path)
            .and_then(|f| f.sync_all())
            .map_err(|e| io::Error::new(e.kind(), format!("cannot sync object {}: {e}", path.display())))?;
        if let Some(dir) = path.parent() {
            dirs.insert(dir.to_path_buf());
        }
    }
    if !dirs.is_empty() {
        dirs.insert(store.root.clone());
    }
    for dir in dirs {
        std::fs::File::open(&dir).and_then(|f| f.sync_all())?;
    }
    Ok(())
}

/// Calls `syncfs` on the file system holding `dir`, so that everything written there so far
/// is durable before the index refers to it (one call per commit batch, not one per file).
pub fn sync_filesystem(dir: &Path) -> io::Result<()> {
    let f = std::fs::File::open(dir)?;
    // SAFETY: `f` is an open descriptor for the duration of the call.
    let rc = unsafe { libc::syncfs(f.as_raw_fd()) };
    if rc == 0 {
        Ok(())
    } else {
        Err(io::Error::last_os_error())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn syncing_objects_one_by_one_names_one_that_is_missing() {
        let dir = tempfile::tempdir().unwrap();
        let store = ObjectStore::new(dir.path().join("objects"));
        let staged = dir.path().join("staged");
        std::fs::write(&staged, b"bytes").unwrap();
        let h = blake3::hash(b"bytes");
        store.insert(&staged, &h, false).unwrap();
        sync_objects(&store, &[h]).unwrap();
        sync_objects(&store, &[]).unwrap();
        let missing = blake3::hash(b"never stored");
        let e = sync_objects(&store, &[h, missing]).unwrap_err();
        assert!(e.to_string().contains(&missing.to_hex()[2..]), "{e}");
    }

    fn store(dir: &Path, mode: LinkMode) -> ObjectStore {
        ObjectStore { root: dir.join("objects"), mode }
    }

    fn put(s: &ObjectStore, dir: &Path, bytes: &[u8]) -> Hash {
        let staged = dir.join("staged");
        std::fs::write(&staged, bytes).unwrap();
        let h = blake3::hash(bytes);
        s.insert(&staged, &h, false).unwrap();
        h
    }

    fn flip_byte(p: &Path) {
        std::fs::set_permissions(p, std::fs::Permissions::from_mode(0o644)).unwrap();
        let mut b = std::fs::read(p).unwrap();
        b[0] ^= 1;
        std::fs::write(p, b).unwrap();
    }

    #[test]
    fn a_copy_is_independent_of_its_object() {
        let dir = tempfile::tempdir().unwrap();
        let s = store(dir.path(), LinkMode::Copy);
        let h = put(&s, dir.path(), b"hello");
        let out = dir.path().join("ws/a.txt");
        s.place(&h, &out).unwrap();
        flip_byte(&out);
        assert!(s.check(&h.to_hex(), &s.path_of(&h)).unwrap(), "editing the workspace copy changed the object");
        assert_eq!(std::fs::metadata(&out).unwrap().permissions().mode() & 0o777, 0o644);
    }

    #[test]
    fn a_corrupt_object_is_refused_and_dropped() {
        for mode in [LinkMode::Copy, LinkMode::Hardlink] {
            let dir = tempfile::tempdir().unwrap();
            let s = store(dir.path(), mode);
            let h = put(&s, dir.path(), b"hello");
            flip_byte(&s.path_of(&h));
            let out = dir.path().join("ws/a.txt");
            let e = s.place(&h, &out).unwrap_err();
            assert_eq!(CorruptObject::of(&e).map(|c| c.hash.clone()), Some(h.to_hex().to_string()));
            assert!(!out.exists() && !s.contains(&h), "{mode:?}: corrupt bytes placed or kept");
            let left: Vec<_> = std::fs::read_dir(dir.path().join("ws")).unwrap().collect();
            assert!(left.is_empty(), "{mode:?}: temporaries left: {left:?}");
        }
    }

    #[test]
    fn placing_a_hard_link_over_itself_leaves_no_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let s = store(dir.path(), LinkMode::Hardlink);
        let h = put(&s, dir.path(), b"same");
        let out = dir.path().join("ws/a.txt");
        s.place(&h, &out).unwrap();
        s.place(&h, &out).unwrap();
        let names: Vec<String> = std::fs::read_dir(dir.path().join("ws"))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names, vec!["a.txt".to_string()]);
    }

    #[test]
    fn an_object_that_is_a_link_is_corrupt_and_never_linked() {
        let dir = tempfile::tempdir().unwrap();
        let s = store(dir.path(), LinkMode::Hardlink);
        let h = put(&s, dir.path(), b"outside");
        let outside = dir.path().join("outside.txt");
        std::fs::write(&outside, b"outside").unwrap();
        std::fs::remove_file(s.path_of(&h)).unwrap();
        std::os::unix::fs::symlink(&outside, s.path_of(&h)).unwrap();
        assert!(!s.check(&h.to_hex(), &s.path_of(&h)).unwrap(), "verify must report it");
        let out = dir.path().join("ws/a.txt");
        assert!(CorruptObject::of(&s.place(&h, &out).unwrap_err()).is_some());
        assert!(std::fs::symlink_metadata(&out).is_err(), "nothing placed");
        assert_eq!(std::fs::read(&outside).unwrap(), b"outside");
    }

    #[test]
    fn insert_replaces_a_rotten_object() {
        let dir = tempfile::tempdir().unwrap();
        let s = store(dir.path(), LinkMode::Copy);
        let h = put(&s, dir.path(), b"bytes");
        flip_byte(&s.path_of(&h));
        put(&s, dir.path(), b"bytes");
        assert!(s.check(&h.to_hex(), &s.path_of(&h)).unwrap());
    }
}
