//! A `file://` remote read and written with plain file calls on the caller's thread.
//! object_store's `LocalFileSystem` runs every call (open, each chunk read) on tokio's
//! blocking pool, and at 16 KiB an object the hand-offs between threads cost more kernel
//! time than the reads: a pull of 10,000 such jobs spent 4.9 s of system time on 5.5 s of
//! wall. The checks are the remote path's: only a regular file is read (opened without
//! following a link, then its type taken from the open file, so a FIFO or a link never
//! blocks or reads elsewhere), a record up to [`MAX_RECORD_BYTES`], an object only at its
//! recorded size, hashed as it is copied. A push writes each file as a temporary beside
//! its place and renames it there (a record with a hard link: create-only), as
//! `LocalFileSystem` does; the local object is hashed while it is copied, not read once
//! to check it and again to send it, and a copy that does not hash to its name is removed
//! instead of renamed.

use super::transfer::{Fetched, Got, MAX_RECORD_BYTES};
use crate::cache::objects::{copy_hashing, CopySide};
use std::io::{self, Read, Write};
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// Temporaries of this process's pushes, numbered.
static STAGED: AtomicU64 = AtomicU64::new(0);

/// The open regular file at `root/rel` with its size; `Ok(None)` when nothing is there,
/// `Err(why)` for anything that is not a regular file.
fn open_regular(root: &Path, rel: &str) -> io::Result<Result<Option<(std::fs::File, u64)>, String>> {
    let path = root.join(rel);
    // O_NONBLOCK: opening a FIFO for reading would wait for a writer; the type check below
    // refuses it before anything reads.
    let f = std::fs::OpenOptions::new().read(true).custom_flags(libc::O_NOFOLLOW | libc::O_NONBLOCK).open(&path);
    let f = match f {
        Ok(f) => f,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(Ok(None)),
        // O_NOFOLLOW on a link.
        Err(e) if e.raw_os_error() == Some(libc::ELOOP) => {
            return Ok(Err(format!("`{rel}` on the remote is not a regular file")))
        }
        Err(e) => return Err(e),
    };
    let md = f.metadata()?;
    if !md.is_file() {
        return Ok(Err(format!("`{rel}` on the remote is not a regular file")));
    }
    Ok(Ok(Some((f, md.len()))))
}

/// The record at `rel` under `root`.
pub(crate) fn record(root: &Path, rel: &str) -> io::Result<Got> {
    let (mut f, size) = match open_regular(root, rel)? {
        Ok(Some(found)) => found,
        Ok(None) => return Ok(Got::Missing),
        Err(why) => return Ok(Got::Refused(why)),
    };
    if size > MAX_RECORD_BYTES {
        return Ok(Got::Refused(format!("its record is {size} bytes (at most {MAX_RECORD_BYTES})")));
    }
    // The size the open file has, in one read where the kernel gives it whole: a record
    // that changes meanwhile reads as damaged, never as another job's.
    let mut bytes = vec![0u8; size as usize];
    match f.read_exact(&mut bytes) {
        Err(e) if e.kind() == io::ErrorKind::UnexpectedEof => Ok(Got::Refused("its record shrank while read".into())),
        r => r.map(|()| Got::Bytes(bytes.into())),
    }
}

/// Copies the object at `rel` under `root` into the new file `dest`, hashing it: `Ok` only
/// when it is `size` bytes hashing to `hash`.
pub(crate) fn download(root: &Path, rel: &str, hash: &str, size: u64, dest: &Path) -> io::Result<Fetched> {
    let (mut src, found) = match open_regular(root, rel)? {
        Ok(Some(found)) => found,
        Ok(None) => return Ok(Fetched::Damaged(format!("object {hash} is missing"))),
        Err(why) => return Ok(Fetched::Damaged(why)),
    };
    if found != size {
        return Ok(Fetched::Damaged(format!("object {hash} is {found} bytes, expected {size}")));
    }
    let mut out = match std::fs::OpenOptions::new().write(true).create_new(true).open(dest) {
        Ok(f) => f,
        Err(e) => return Ok(Fetched::Local(e)),
    };
    let mut h = blake3::Hasher::new();
    // Never more than the record says, whatever the file grows to meanwhile. A read
    // failure is the remote's; a write failure is this machine's (no breaker).
    match copy_hashing(&mut src, size, &mut out, &mut h) {
        Ok(()) => Ok(super::transfer::checked(hash, size, &h)),
        Err((CopySide::Read, e)) => Err(e),
        Err((CopySide::Write, e)) => Ok(Fetched::Local(e)),
    }
}

/// What publishing one file on the remote met.
#[derive(Debug)]
pub(crate) enum Pushed {
    /// The remote holds it now (or held it already).
    Ok,
    /// The local object's bytes are not the ones its name says: nothing was published.
    Corrupt,
    /// The local object could not be read (this machine's fault).
    Unreadable(io::Error),
}

/// A new temporary beside `dest` (same folder: the rename stays on one file system), the
/// folder made when missing. The name is no object's or record's, so a killed push's
/// leftover is what `gc --remote` drops once it is older than the grace period.
fn staging_beside(dest: &Path) -> io::Result<(PathBuf, std::fs::File)> {
    if let Some(dir) = dest.parent() {
        std::fs::create_dir_all(dir)?;
    }
    let name = dest.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let n = STAGED.fetch_add(1, Ordering::Relaxed);
    let tmp = dest.with_file_name(format!("{name}.{}-{n}.hangar-push", std::process::id()));
    let f = std::fs::OpenOptions::new().write(true).create_new(true).open(&tmp)?;
    Ok((tmp, f))
}

/// Whether the remote at `root` holds a regular file of `size` bytes at `rel`.
pub(crate) fn holds(root: &Path, rel: &str, size: u64) -> bool {
    matches!(std::fs::symlink_metadata(root.join(rel)), Ok(md) if md.file_type().is_file() && md.len() == size)
}

/// Copies the local object `local` (`size` bytes hashing to `hash`) to `rel` under `root`,
/// hashing it on the way; in place only when it hashes right. `Err` is the remote's
/// failure (writing it), counted towards the breaker.
pub(crate) fn upload(root: &Path, rel: &str, local: &Path, hash: &str, size: u64) -> io::Result<Pushed> {
    let mut src = match std::fs::OpenOptions::new().read(true).custom_flags(libc::O_NOFOLLOW).open(local) {
        Ok(f) => f,
        Err(e) => return Ok(Pushed::Unreadable(e)),
    };
    let dest = root.join(rel);
    let (tmp, mut out) = staging_beside(&dest)?;
    let mut h = blake3::Hasher::new();
    // One byte past the size: a local object that grew is as corrupt as one that changed.
    let copied = copy_hashing(&mut src, size.saturating_add(1), &mut out, &mut h);
    drop(out);
    let placed = match copied {
        Err((CopySide::Read, e)) => Ok(Pushed::Unreadable(e)),
        Err((CopySide::Write, e)) => Err(e),
        Ok(()) if !matches!(super::transfer::checked(hash, size, &h), Fetched::Ok) => Ok(Pushed::Corrupt),
        Ok(()) => std::fs::rename(&tmp, &dest).map(|()| Pushed::Ok),
    };
    if !matches!(placed, Ok(Pushed::Ok)) {
        let _ = std::fs::remove_file(&tmp);
    }
    placed
}

/// Writes the record `body` at `rel` under `root`: only where none is, unless `overwrite`
/// (one found damaged this run); another writer's record already there is as good.
pub(crate) fn put_record(root: &Path, rel: &str, body: &[u8], overwrite: bool) -> io::Result<()> {
    let dest = root.join(rel);
    let (tmp, mut out) = staging_beside(&dest)?;
    let written = out.write_all(body).and_then(|()| {
        drop(out);
        if overwrite {
            std::fs::rename(&tmp, &dest)
        } else {
            match std::fs::hard_link(&tmp, &dest) {
                Err(e) if e.kind() == io::ErrorKind::AlreadyExists => Ok(()),
                r => r,
            }
        }
    });
    let _ = std::fs::remove_file(&tmp);
    written
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_regular_files_are_read_and_only_at_their_recorded_size() {
        let root = tempfile::tempdir().unwrap();
        let r = root.path();
        std::fs::write(r.join("obj"), b"hello").unwrap();
        let hash = blake3::hash(b"hello").to_hex().to_string();
        let dest = r.join("dest");
        assert!(matches!(download(r, "obj", &hash, 5, &dest).unwrap(), Fetched::Ok));
        assert_eq!(std::fs::read(&dest).unwrap(), b"hello");
        let again = |size: u64, hash: &str| {
            let _ = std::fs::remove_file(&dest);
            match download(r, "obj", hash, size, &dest).unwrap() {
                Fetched::Damaged(why) => why,
                _ => String::new(),
            }
        };
        assert!(again(4, &hash).contains("is 5 bytes, expected 4"));
        assert!(again(5, &"0".repeat(64)).contains("damaged"));
        assert!(again(5, &hash).is_empty());
        // A link, a FIFO, a folder: refused, never followed or waited on.
        std::os::unix::fs::symlink(r.join("obj"), r.join("link")).unwrap();
        let fifo = std::ffi::CString::new(r.join("fifo").to_str().unwrap()).unwrap();
        assert_eq!(unsafe { libc::mkfifo(fifo.as_ptr(), 0o644) }, 0);
        std::fs::create_dir(r.join("dir")).unwrap();
        for rel in ["link", "fifo", "dir"] {
            match record(r, rel).unwrap() {
                Got::Refused(why) => assert!(why.contains("not a regular file"), "{rel}: {why}"),
                _ => panic!("{rel} was read"),
            }
        }
        assert!(matches!(record(r, "absent").unwrap(), Got::Missing));
        assert!(matches!(record(r, "obj").unwrap(), Got::Bytes(b) if &b[..] == b"hello"));
    }

    #[test]
    fn an_upload_is_in_place_only_when_its_bytes_hash_to_its_name() {
        let root = tempfile::tempdir().unwrap();
        let r = root.path().join("remote");
        let local = root.path().join("obj");
        std::fs::write(&local, b"hello").unwrap();
        let hash = blake3::hash(b"hello").to_hex().to_string();
        assert!(matches!(upload(&r, "v1/ab/cd", &local, &hash, 5).unwrap(), Pushed::Ok));
        assert_eq!(std::fs::read(r.join("v1/ab/cd")).unwrap(), b"hello");
        assert!(holds(&r, "v1/ab/cd", 5) && !holds(&r, "v1/ab/cd", 4) && !holds(&r, "v1/ab/ef", 5));
        // Rotted, grown or shrunk: nothing published, no temporary left.
        for bytes in [&b"hellO"[..], b"hello!", b"hell"] {
            std::fs::write(&local, bytes).unwrap();
            assert!(matches!(upload(&r, "v1/ab/ef", &local, &hash, 5).unwrap(), Pushed::Corrupt));
        }
        assert!(matches!(
            upload(&r, "v1/ab/ef", &root.path().join("absent"), &hash, 5).unwrap(),
            Pushed::Unreadable(_)
        ));
        let left: Vec<_> = std::fs::read_dir(r.join("v1/ab")).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(left, ["cd"]);
    }

    #[test]
    fn a_record_is_created_once_and_replaced_only_when_asked() {
        let root = tempfile::tempdir().unwrap();
        let r = root.path();
        put_record(r, "records/k", b"first", false).unwrap();
        put_record(r, "records/k", b"second", false).unwrap();
        assert_eq!(std::fs::read(r.join("records/k")).unwrap(), b"first");
        put_record(r, "records/k", b"third", true).unwrap();
        assert_eq!(std::fs::read(r.join("records/k")).unwrap(), b"third");
        assert_eq!(std::fs::read_dir(r.join("records")).unwrap().count(), 1);
    }
}
