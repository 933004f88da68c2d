//! Content hashing (blake3) of files and trees, with a stat cache so unchanged files are
//! not read again.
//!
//! A file's hash is trusted from the cache only while its size, mtime and inode match the
//! entry *and* the entry was taken at least [`RACY_NS`] after the file's mtime: a file
//! modified in the same clock tick as it was hashed could change without its stat changing
//! (git's "racy clean" problem), so such an entry is re-hashed once more.
//!
//! A run may hand a job's entries from its scope's run memo (`cache::memo`) to
//! [`Fingerprinter::file_knowing`]: they are facts of the same kind (this stat had this
//! hash), read from one file instead of one index lookup each. Every entry this process
//! takes from the tree, or writes, is noted, so the run's next memo can carry it.

use std::io;
use std::os::unix::fs::MetadataExt;
use std::path::Path;
use std::time::{SystemTime, UNIX_EPOCH};

pub type Hash = blake3::Hash;

const RACY_NS: i64 = 1_000_000_000;

/// Where the stat cache's tree comes from, asked at each lookup a memo did not answer:
/// `f(true)` opens the index if it is not yet, `f(false)` gives the tree only when it is
/// open (`None`: no stat cache).
pub(crate) type StatTree = std::sync::Arc<dyn Fn(bool) -> Option<sled::Tree> + Send + Sync>;

/// Hashes workspace files through a persistent stat cache (a sled tree keyed by path).
#[derive(Clone)]
pub struct Fingerprinter {
    stat: StatTree,
    /// Every entry this process took from the tree or wrote, in order (for the next memo).
    taken: std::sync::Arc<std::sync::Mutex<Vec<(String, StatEntry)>>>,
}

/// A stat-cache entry as stored: size, mtime, inode, when it was taken, the hash.
pub(crate) type StatEntry = [u8; 64];

/// The stat entries a run took or wrote, one per path (the last), sorted by path.
#[derive(Debug, Default)]
pub struct TakenStats(Vec<(String, StatEntry)>);

impl TakenStats {
    pub fn get(&self, path: &str) -> Option<&StatEntry> {
        self.0.binary_search_by(|(p, _)| p.as_str().cmp(path)).ok().map(|i| &self.0[i].1)
    }

    pub fn contains_key(&self, path: &str) -> bool {
        self.get(path).is_some()
    }

    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct StatKey {
    size: u64,
    mtime_ns: i64,
    ino: u64,
}

impl StatKey {
    fn of(md: &std::fs::Metadata) -> StatKey {
        StatKey { size: md.size(), mtime_ns: md.mtime() * 1_000_000_000 + md.mtime_nsec(), ino: md.ino() }
    }
}

fn now_ns() -> i64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_nanos() as i64).unwrap_or(0)
}

fn encode(k: StatKey, recorded_ns: i64, h: &Hash) -> StatEntry {
    let mut b = [0u8; 64];
    b[0..8].copy_from_slice(&k.size.to_le_bytes());
    b[8..16].copy_from_slice(&k.mtime_ns.to_le_bytes());
    b[16..24].copy_from_slice(&k.ino.to_le_bytes());
    b[24..32].copy_from_slice(&recorded_ns.to_le_bytes());
    b[32..64].copy_from_slice(h.as_bytes());
    b
}

fn decode(b: &[u8]) -> Option<(StatKey, i64, Hash)> {
    if b.len() != 64 {
        return None;
    }
    let u = |r: std::ops::Range<usize>| u64::from_le_bytes(b[r].try_into().unwrap());
    let k = StatKey { size: u(0..8), mtime_ns: u(8..16) as i64, ino: u(16..24) };
    let h: [u8; 32] = b[32..64].try_into().unwrap();
    Some((k, u(24..32) as i64, Hash::from(h)))
}

/// Hashes the bytes of a file.
pub(crate) fn hash_file_contents(path: &Path) -> io::Result<Hash> {
    hash_read(std::fs::File::open(path)?)
}

/// Hashes what an open file reads to its end.
fn hash_read(mut f: std::fs::File) -> io::Result<Hash> {
    let mut h = blake3::Hasher::new();
    h.update_reader(&mut f)?;
    Ok(h.finalize())
}

/// Hashes a short byte string (commands, params, environment definitions).
pub fn hash_bytes(b: &[u8]) -> Hash {
    blake3::hash(b)
}

impl Fingerprinter {
    pub fn new(stat: StatTree) -> Fingerprinter {
        Fingerprinter { stat, taken: Default::default() }
    }

    /// A fingerprinter over `tree`, open already.
    pub fn over(tree: sled::Tree) -> Fingerprinter {
        Fingerprinter::new(std::sync::Arc::new(move |_| Some(tree.clone())))
    }

    /// Every entry this process took from the tree or wrote, the last one per path; what
    /// is taken is no longer noted here (a run asks once, at its end). Sorted in place
    /// rather than copied into a map: at 10^5 jobs that map and its cloned paths were
    /// ~60 MB at the run's peak.
    pub fn take_taken(&self) -> TakenStats {
        let mut v = std::mem::take(&mut *self.taken.lock().unwrap_or_else(|e| e.into_inner()));
        // Latest first, then a stable sort: each path's first entry is its last noted.
        v.reverse();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        v.dedup_by(|later, first| later.0 == first.0);
        TakenStats(v)
    }

    /// Whether this process took any entry from the tree, or wrote one.
    pub fn took_any(&self) -> bool {
        !self.taken.lock().unwrap_or_else(|e| e.into_inner()).is_empty()
    }

    fn note(&self, key: &str, e: StatEntry) {
        self.taken.lock().unwrap_or_else(|e| e.into_inner()).push((key.to_string(), e));
    }

    /// The content hash of `abs`, cached under `key` (its workspace-relative path).
    pub fn file(&self, key: &str, abs: &Path) -> io::Result<Hash> {
        self.file_knowing(&[], key, abs)
    }

    /// [`Fingerprinter::file`], asking `known` (a run memo's entries) before the tree.
    pub fn file_knowing(&self, known: &[(String, StatEntry)], key: &str, abs: &Path) -> io::Result<Hash> {
        let md = std::fs::metadata(abs)?;
        if !md.is_file() {
            return Err(io::Error::other(format!("{key} is not a regular file")));
        }
        let sk = StatKey::of(&md);
        let usable = |v: &[u8]| usable(v, sk);
        let memo_entry = known.iter().find(|(k, _)| k == key);
        if let Some((_, _, h)) = memo_entry.and_then(|(_, v)| usable(v)) {
            return Ok(h);
        }
        // A file the memo knows but cannot vouch for (changed, or hashed within the racy
        // window) is hashed again rather than worth opening the index for: the tree's entry
        // was written with the memo's, unless a run that left no memo wrote it since.
        if let Some(Ok(Some(v))) = (self.stat)(memo_entry.is_none()).map(|t| t.get(key.as_bytes())) {
            if let Some((_, _, h)) = usable(&v) {
                if let Ok(e) = v.as_ref().try_into() {
                    self.note(key, e);
                }
                return Ok(h);
            }
        }
        let h = hash_file_contents(abs)?;
        self.put(key, encode(sk, now_ns(), &h));
        Ok(h)
    }

    /// Records that the file at `key` with metadata `md` has hash `h`, a hash taken from
    /// the bytes hangar itself wrote (a published output, a hard link to a read-only
    /// object): no racy window applies, since nothing else wrote the file.
    pub fn remember(&self, key: &str, md: &std::fs::Metadata, h: &Hash) {
        self.put(key, remembered(md, h));
    }

    fn put(&self, key: &str, e: StatEntry) {
        // Into the tree when the index is open; the next memo carries it either way.
        if let Some(t) = (self.stat)(false) {
            let _ = t.insert(key.as_bytes(), &e[..]);
        }
        self.note(key, e);
    }
}

/// `v` decoded, when it describes a file whose stat is `sk` now and was taken outside the
/// racy window after that file's mtime.
fn usable(v: &[u8], sk: StatKey) -> Option<(StatKey, i64, Hash)> {
    decode(v).filter(|(k, recorded, _)| *k == sk && recorded.saturating_sub(sk.mtime_ns) >= RACY_NS)
}

/// Files up to this size whose memo entry was taken within the racy window are read to be
/// vouched for (see [`vouch_stat`]); a larger one is not vouched for.
const RACY_READ_MAX: u64 = 16 << 20;

/// The hash `entry` (a run memo's) vouches for a file whose stat is `sk` now: the entry's
/// when it records that stat and was taken outside the racy window (the rule
/// [`Fingerprinter::file_knowing`] applies); when it records that stat but was taken
/// within the window (an input edited just before the run that hashed it), the stat
/// cannot tell, so the file's bytes are hashed (`read`, small files only) and must be the
/// entry's. Nothing is looked up or noted.
fn vouch_stat(entry: &StatEntry, sk: StatKey, read: impl FnOnce() -> io::Result<Hash>) -> Option<Hash> {
    if let Some((_, _, h)) = usable(entry, sk) {
        return Some(h);
    }
    let (k, _, h) = decode(entry)?;
    (k == sk && sk.size <= RACY_READ_MAX && read().ok()? == h).then_some(h)
}

/// [`vouch_stat`] of the regular file at `abs`.
fn vouched(entry: &StatEntry, abs: &Path) -> Option<Hash> {
    let md = std::fs::metadata(abs).ok().filter(std::fs::Metadata::is_file)?;
    vouch_stat(entry, StatKey::of(&md), || hash_file_contents(abs))
}

/// The hash a stat entry records.
pub(crate) fn entry_hash(e: &StatEntry) -> Hash {
    let h: [u8; 32] = e[32..64].try_into().expect("a 64-byte entry");
    Hash::from(h)
}

/// [`vouched`] for many files of a few folders under one root: each folder opened once
/// (`O_PATH`) and each file `fstatat`ed by its name in it, which spares the kernel the walk
/// of the folders in every path (at 10^5 jobs the two `stat`s a job are most of a no-op).
/// A path it cannot take that way is `stat`ed whole, as [`vouched`] does.
pub(crate) struct Vouching<'r> {
    root: &'r Path,
    /// Folder (as written in the paths, `""` for the root) -> its descriptor.
    folders: rustc_hash::FxHashMap<String, Option<std::os::fd::OwnedFd>>,
}

impl<'r> Vouching<'r> {
    pub(crate) fn new(root: &'r Path) -> Vouching<'r> {
        Vouching { root, folders: Default::default() }
    }

    /// What `entry` vouches for of the file at `rel` (relative to the root).
    pub(crate) fn vouched(&mut self, rel: &str, entry: &StatEntry) -> Option<Hash> {
        let (folder, name) = rel.rsplit_once('/').unwrap_or(("", rel));
        const MAX: usize = 255;
        if name.is_empty() || name.len() > MAX || name.as_bytes().contains(&0) || rel.starts_with('/') {
            return vouched(entry, &self.root.join(rel));
        }
        let fd = match self.folders.get(folder) {
            Some(fd) => fd.as_ref(),
            None => {
                let fd = open_folder(&self.root.join(folder));
                self.folders.entry(folder.to_string()).or_insert(fd).as_ref()
            }
        };
        let Some(fd) = fd else { return vouched(entry, &self.root.join(rel)) };
        let mut buf = [0u8; MAX + 1];
        buf[..name.len()].copy_from_slice(name.as_bytes());
        let mut st = std::mem::MaybeUninit::<libc::stat>::uninit();
        use std::os::fd::AsRawFd;
        // SAFETY: `buf` holds `name` and a NUL; `st` is written by the call before it is read.
        let st = unsafe {
            if libc::fstatat(fd.as_raw_fd(), buf.as_ptr().cast(), st.as_mut_ptr(), 0) != 0 {
                return None;
            }
            st.assume_init()
        };
        if st.st_mode & libc::S_IFMT != libc::S_IFREG {
            return None;
        }
        let sk = StatKey {
            size: st.st_size as u64,
            mtime_ns: st.st_mtime * 1_000_000_000 + st.st_mtime_nsec,
            ino: st.st_ino,
        };
        vouch_stat(entry, sk, || {
            // SAFETY: `buf` holds `name` and a NUL; a descriptor it returns is owned here.
            let fd = unsafe { libc::openat(fd.as_raw_fd(), buf.as_ptr().cast(), libc::O_RDONLY | libc::O_CLOEXEC) };
            if fd < 0 {
                return Err(io::Error::last_os_error());
            }
            use std::os::fd::FromRawFd;
            hash_read(unsafe { std::fs::File::from_raw_fd(fd) })
        })
    }
}

fn open_folder(path: &Path) -> Option<std::os::fd::OwnedFd> {
    use std::os::unix::fs::OpenOptionsExt;
    let f = std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_PATH | libc::O_DIRECTORY | libc::O_CLOEXEC)
        .open(path)
        .ok()?;
    Some(f.into())
}

/// The entry [`Fingerprinter::remember`] stores: for a caller that keeps it itself.
pub(crate) fn remembered(md: &std::fs::Metadata, h: &Hash) -> StatEntry {
    encode(StatKey::of(md), i64::MAX, h)
}

/// Every regular file under `dir` (following no symlinked directories), as paths relative
/// to `dir`, sorted.
pub fn walk_files(dir: &Path) -> io::Result<Vec<String>> {
    let mut out = Vec::new();
    let mut stack = vec![(dir.to_path_buf(), String::new())];
    while let Some((abs, rel)) = stack.pop() {
        for entry in std::fs::read_dir(&abs)? {
            let entry = entry?;
            let name = entry.file_name().to_string_lossy().into_owned();
            let child_rel = if rel.is_empty() { name } else { format!("{rel}/{name}") };
            let ft = entry.file_type()?;
            if ft.is_dir() {
                stack.push((entry.path(), child_rel));
            } else if ft.is_file() || (ft.is_symlink() && entry.path().is_file()) {
                out.push(child_rel);
            }
        }
    }
    out.sort();
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vouching_by_folder_says_what_a_whole_stat_says() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path();
        std::fs::create_dir_all(root.join("sub/deeper")).unwrap();
        for f in ["top.txt", "sub/a.txt", "sub/deeper/b.txt"] {
            std::fs::write(root.join(f), f).unwrap();
        }
        std::os::unix::fs::symlink("a.txt", root.join("sub/link.txt")).unwrap();
        let old = |f: &str| {
            let md = std::fs::metadata(root.join(f)).unwrap();
            // Taken well after the file's mtime: outside the racy window.
            encode(StatKey::of(&md), StatKey::of(&md).mtime_ns + 2 * RACY_NS, &blake3::hash(f.as_bytes()))
        };
        // Taken within the racy window, recording `bytes` as the file's content.
        let racy_of = |f: &str, bytes: &str| {
            let md = std::fs::metadata(root.join(f)).unwrap();
            encode(StatKey::of(&md), StatKey::of(&md).mtime_ns, &blake3::hash(bytes.as_bytes()))
        };
        let racy = |f: &str| racy_of(f, f);
        let mut v = Vouching::new(root);
        let cases: Vec<(&str, StatEntry)> = vec![
            ("top.txt", old("top.txt")),
            ("sub/a.txt", old("sub/a.txt")),
            ("sub/deeper/b.txt", old("sub/deeper/b.txt")),
            ("sub/deeper/b.txt", racy("sub/deeper/b.txt")),
            ("sub/deeper/b.txt", racy_of("sub/deeper/b.txt", "other bytes, same stat")),
            ("sub/a.txt", old("top.txt")),
            ("sub/link.txt", old("sub/a.txt")),
            ("sub/missing.txt", old("top.txt")),
            ("missing/x.txt", old("top.txt")),
            ("sub/deeper", old("top.txt")),
            ("sub/./a.txt", old("sub/a.txt")),
        ];
        for (rel, e) in &cases {
            assert_eq!(v.vouched(rel, e), vouched(e, &root.join(rel)), "{rel}");
        }
        assert_eq!(v.vouched("sub/a.txt", &old("sub/a.txt")), Some(blake3::hash(b"sub/a.txt")));
        // Within the racy window the stat cannot tell: the bytes are read, and vouch only
        // when they are the entry's.
        assert_eq!(v.vouched("sub/deeper/b.txt", &racy("sub/deeper/b.txt")), Some(blake3::hash(b"sub/deeper/b.txt")));
        let other = racy_of("sub/deeper/b.txt", "other bytes, same stat");
        assert_eq!(v.vouched("sub/deeper/b.txt", &other), None, "racy, other bytes");
        assert_eq!(v.vouched("sub/link.txt", &old("sub/a.txt")), Some(blake3::hash(b"sub/a.txt")), "followed");
        // Edited after the entry: another size, and nothing vouched for.
        let before = old("sub/a.txt");
        std::fs::write(root.join("sub/a.txt"), "edited").unwrap();
        assert_eq!(v.vouched("sub/a.txt", &before), None);
    }

    #[test]
    fn stat_cache_survives_touch_and_sees_edits() {
        let dir = tempfile::tempdir().unwrap();
        let db = sled::Config::new().temporary(true).open().unwrap();
        let fp = Fingerprinter::over(db.open_tree("stat").unwrap());
        let f = dir.path().join("a.txt");
        std::fs::write(&f, "one").unwrap();
        let h1 = fp.file("a.txt", &f).unwrap();
        assert_eq!(h1, blake3::hash(b"one"));
        // Same size, new content, written right away: the racy rule forces a re-hash.
        std::fs::write(&f, "two").unwrap();
        assert_eq!(fp.file("a.txt", &f).unwrap(), blake3::hash(b"two"));
        assert_eq!(walk_files(dir.path()).unwrap(), vec!["a.txt".to_string()]);
    }

    #[test]
    fn the_taken_entries_are_the_last_one_per_path_and_taken_once() {
        let db = sled::Config::new().temporary(true).open().unwrap();
        let fp = Fingerprinter::over(db.open_tree("stat").unwrap());
        for (path, byte) in [("b", 1u8), ("a", 2), ("b", 3), ("c", 4), ("a", 5)] {
            fp.note(path, [byte; 64]);
        }
        let taken = fp.take_taken();
        assert_eq!(taken.get("a"), Some(&[5u8; 64]));
        assert_eq!(taken.get("b"), Some(&[3u8; 64]));
        assert_eq!(taken.get("c"), Some(&[4u8; 64]));
        assert!(!taken.contains_key("d") && !taken.is_empty());
        assert!(fp.take_taken().is_empty(), "what was taken is not noted twice");
    }
}
