//! Moving one job between the local cache and the remote: looking its record up, pulling
//! its objects (each checked against its blake3 and size before it enters the local
//! store), and pushing it (objects first, the record last and create-only).

use super::{lock, parts, Remote, RemoteError, Shared};
use crate::cache::objects::ObjectStore as LocalObjects;
use crate::cache::JobRecord;
use futures::StreamExt;
use object_store::path::Path as ObjPath;
use object_store::{ObjectStoreExt, PutMode, PutOptions, PutPayload};
use serde::{Deserialize, Serialize};
use std::collections::HashSet;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::sync::Arc;

/// The remote's entry for one key.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RemoteRecord {
    pub format: u32,
    pub key: String,
    pub record: JobRecord,
    /// The key's components (name, hash), as the local `components` tree keeps them.
    pub components: Vec<(String, String)>,
}

const FORMAT: u32 = 1;

/// What looking a key up found.
#[derive(Debug)]
pub enum Pull {
    /// The remote has no entry (or the remote is off for this run).
    Miss,
    /// The remote could not be asked; the failure is counted and warned about.
    Failed,
    /// The entry or one of its objects is damaged: skipped, the job runs here.
    Damaged(String),
    /// Found (and, for a pull, every object is now in the local store).
    Found(Box<RemoteRecord>),
}

impl RemoteRecord {
    pub fn new(key: &str, record: JobRecord, components: Vec<(String, String)>) -> RemoteRecord {
        RemoteRecord { format: FORMAT, key: key.to_string(), record, components }
    }

    /// Whether this entry can be trusted for `key` and a job with declared `outs`: it names
    /// the key, the outs, and only files inside them given by well-formed hashes.
    fn check(&self, key: &str, outs: Option<&[String]>) -> Result<(), String> {
        if self.format != FORMAT || self.key != key {
            return Err(format!("its record names key `{}` (format {})", self.key, self.format));
        }
        if let Some(outs) = outs {
            if self.record.outs != outs {
                return Err("its record declares other outs than this job".into());
            }
        }
        self.record.check_outputs()
    }
}

/// One object's download, checked.
pub(crate) enum Fetched {
    Ok,
    Damaged(String),
    /// Writing it here failed (not the remote's fault: no breaker).
    Local(std::io::Error),
}

/// Names downloads apart: two jobs may pull the same object at once.
static PART: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

/// The largest record read: a record lists one job's outputs (10^5 files is ~15 MB).
pub(crate) const MAX_RECORD_BYTES: u64 = 64 << 20;

/// What reading one remote entry gave.
pub(crate) enum Got {
    Missing,
    Bytes(bytes::Bytes),
    /// Present but not taken (not a regular file, too large): why.
    Refused(String),
}

/// On a `file://` remote, why `path` must not be read, if it must not: anything but a
/// regular file (a FIFO blocks its reader for ever; a link or a device reads elsewhere).
pub(crate) fn refuse_local(shared: &Shared, path: &object_store::path::Path) -> Option<String> {
    let root = shared.local_root.as_ref()?;
    match std::fs::symlink_metadata(root.join(path.as_ref())) {
        Ok(md) if md.file_type().is_file() => None,
        Ok(_) => Some(format!("`{path}` on the remote is not a regular file")),
        Err(_) => None,
    }
}

/// The record of `key` through the object store (a `file://` remote's is read by
/// [`super::local::record`] instead).
async fn get_record(shared: &Shared, key: &str) -> Result<Got, object_store::Error> {
    let path = shared.layout.record(key);
    match shared.store.get(&path).await {
        Ok(r) if r.meta.size > MAX_RECORD_BYTES => {
            Ok(Got::Refused(format!("its record is {} bytes (at most {MAX_RECORD_BYTES})", r.meta.size)))
        }
        Ok(r) => Ok(Got::Bytes(r.bytes().await?)),
        Err(object_store::Error::NotFound { .. }) => Ok(Got::Missing),
        Err(e) => Err(e),
    }
}

/// Streams object `hash` into the new file `dest`, hashing on the way: whole, or, from
/// [`parts::FROM`] bytes, in ranged parts several at once.
async fn download(shared: &Shared, hash: &str, size: u64, dest: &Path) -> Result<Fetched, object_store::Error> {
    let path = shared.layout.object(hash);
    let missing = || Ok(Fetched::Damaged(format!("object {hash} is missing")));
    let wrong_size = |n: u64| Ok(Fetched::Damaged(format!("object {hash} is {n} bytes, expected {size}")));
    let mut h = blake3::Hasher::new();
    // Bounded by what the record says: a larger object is not read at all.
    let written = if size >= parts::FROM {
        match shared.store.head(&path).await {
            Ok(meta) if meta.size != size => return wrong_size(meta.size),
            Ok(_) => {}
            Err(object_store::Error::NotFound { .. }) => return missing(),
            Err(e) => return Err(e),
        }
        let mut f = match new_file(dest) {
            Ok(f) => f,
            Err(e) => return Ok(Fetched::Local(e)),
        };
        parts::read_into(shared, &path, size, &mut f, &mut h).await?
    } else {
        let r = match shared.store.get(&path).await {
            Ok(r) if r.meta.size != size => return wrong_size(r.meta.size),
            Ok(r) => r,
            Err(object_store::Error::NotFound { .. }) => return missing(),
            Err(e) => return Err(e),
        };
        let mut f = match new_file(dest) {
            Ok(f) => f,
            Err(e) => return Ok(Fetched::Local(e)),
        };
        stream_into(r.into_stream(), &mut f, &mut h).await?
    };
    if let Some(e) = written {
        return Ok(Fetched::Local(e));
    }
    Ok(checked(hash, size, &h))
}

/// Whether the bytes `h` took in are object `hash` of `size` bytes.
pub(crate) fn checked(hash: &str, size: u64, h: &blake3::Hasher) -> Fetched {
    let got = h.finalize().to_hex().to_string();
    if h.count() != size || got != hash {
        return Fetched::Damaged(format!(
            "object {hash} is damaged ({} bytes hashing to {}…, expected {size} bytes)",
            h.count(),
            &got[..12]
        ));
    }
    Fetched::Ok
}

/// An I/O failure reading a `file://` remote, as the object store would have said it (the
/// remote's fault: it counts towards the breaker).
fn local_failure(e: std::io::Error) -> object_store::Error {
    object_store::Error::Generic { store: "LocalFileSystem", source: Box::new(e) }
}

/// The download's file: new, never one that is there.
fn new_file(dest: &Path) -> std::io::Result<std::fs::File> {
    std::fs::OpenOptions::new().write(true).create_new(true).open(dest)
}

/// `stream` written into `f` and `h`; `Ok(Some(e))` when writing `f` failed.
async fn stream_into(
    mut stream: futures::stream::BoxStream<'static, object_store::Result<bytes::Bytes>>,
    f: &mut std::fs::File,
    h: &mut blake3::Hasher,
) -> Result<Option<std::io::Error>, object_store::Error> {
    while let Some(chunk) = stream.next().await {
        let chunk = chunk?;
        h.update(&chunk);
        if let Err(e) = f.write_all(&chunk) {
            return Ok(Some(e));
        }
    }
    Ok(None)
}

impl Remote {
    /// The entry under `key`, checked against the job's declared `outs`; no objects move.
    pub fn lookup(&self, key: &str, outs: Option<&[String]>) -> Pull {
        let shared = &self.shared;
        let c = &shared.counters;
        if !self.reads() {
            return Pull::Miss;
        }
        if !shared.available() {
            c.lookups_failed.fetch_add(1, Ordering::Relaxed);
            return Pull::Failed;
        }
        c.lookups.fetch_add(1, Ordering::Relaxed);
        let got = match &shared.local_root {
            Some(root) => super::local::record(root, shared.layout.record(key).as_ref())
                .map_err(|e| shared.classify(&local_failure(e))),
            None => {
                let (s, k) = (shared.clone(), key.to_string());
                self.block(async move { get_record(&s, &k).await }).and_then(|r| r.map_err(|e| shared.classify(&e)))
            }
        };
        let bytes = match got {
            Ok(Got::Bytes(b)) => b,
            Ok(Got::Missing) => {
                shared.succeeded();
                return Pull::Miss;
            }
            Ok(Got::Refused(why)) => {
                shared.succeeded();
                return self.damaged(key, why);
            }
            Err(e) => {
                shared.failed(&e);
                c.lookups_failed.fetch_add(1, Ordering::Relaxed);
                return Pull::Failed;
            }
        };
        shared.succeeded();
        let checked = serde_json::from_slice::<RemoteRecord>(&bytes)
            .map_err(|e| format!("its record does not parse ({e})"))
            .and_then(|r| r.check(key, outs).map(|()| r));
        match checked {
            Ok(r) => {
                c.hits.fetch_add(1, Ordering::Relaxed);
                Pull::Found(Box::new(r))
            }
            Err(why) => self.damaged(key, why),
        }
    }

    /// Counts and warns about a damaged entry; a later push of `key` replaces its record.
    fn damaged(&self, key: &str, why: String) -> Pull {
        self.shared.counters.corrupt.fetch_add(1, Ordering::Relaxed);
        self.shared.mark_bad_object(&format!("record:{key}"));
        let why = format!("the remote entry of key {}… is damaged: {why}", &key[..key.len().min(12)]);
        self.shared.warn(format!("hangar: {why}; skipped, the job runs here"));
        Pull::Damaged(why)
    }

    /// Looks `key` up and downloads every object its record names that `objects` lacks,
    /// through `tmp` (a folder on the store's file system): on `Found`, the local store
    /// holds all of them, checked.
    pub fn pull(&self, objects: &LocalObjects, tmp: &Path, key: &str, outs: Option<&[String]>) -> Pull {
        match self.lookup(key, outs) {
            Pull::Found(e) => self.fetch(objects, tmp, e),
            other => other,
        }
    }

    /// Downloads every object the looked-up `entry` names that `objects` lacks, through
    /// `tmp`: on `Found`, the local store holds all of them, checked.
    pub fn fetch(&self, objects: &LocalObjects, tmp: &Path, entry: Box<RemoteRecord>) -> Pull {
        // The breaker opened since the lookup (a batch looks up first, fetches after):
        // no more requests to a remote that stopped answering.
        if !self.shared.available() {
            self.shared.counters.lookups_failed.fetch_add(1, Ordering::Relaxed);
            return Pull::Failed;
        }
        let key = entry.key.as_str();
        let mut seen = HashSet::new();
        let wanted: Vec<_> = entry
            .record
            .outputs
            .iter()
            .filter(|o| seen.insert(o.hash.clone()) && !objects.contains(&o.hash()))
            .cloned()
            .collect();
        if wanted.is_empty() {
            self.shared.counters.pulled_jobs.fetch_add(1, Ordering::Relaxed);
            return Pull::Found(entry);
        }
        if let Err(e) = crate::cache::objects::ensure_dir(tmp) {
            self.shared.warn(format!("hangar: cannot pull into {}: {e}", tmp.display()));
            return Pull::Failed;
        }
        let shared = self.shared.clone();
        let tmp = tmp.to_path_buf();
        let jobs: Vec<(String, u64, PathBuf)> = wanted
            .iter()
            .map(|o| {
                let n = PART.fetch_add(1, Ordering::Relaxed);
                (o.hash.clone(), o.size, tmp.join(format!("{}.{}-{n}.part", o.hash, std::process::id())))
            })
            .collect();
        let parts: Vec<PathBuf> = jobs.iter().map(|j| j.2.clone()).collect();
        let fetched = if let Some(root) = &shared.local_root {
            // One after another on this thread: no hand-offs (see `super::local`).
            Ok(jobs
                .iter()
                .map(|(hash, size, dest)| {
                    super::local::download(root, shared.layout.object(hash).as_ref(), hash, *size, dest)
                        .map_err(local_failure)
                })
                .collect())
        } else {
            self.block(async move {
                // A few objects at once: a job's outputs are often several small files.
                let results = futures::stream::iter(jobs)
                    .map(|(hash, size, dest)| {
                        let s = shared.clone();
                        async move { download(&s, &hash, size, &dest).await }
                    })
                    .buffered(4)
                    .collect::<Vec<_>>()
                    .await;
                results
            })
        };
        let cleanup = || {
            for p in &parts {
                let _ = std::fs::remove_file(p);
            }
        };
        if let Some(failed) = self.fetch_failure(key, &wanted, fetched, &tmp) {
            cleanup();
            return failed;
        }
        let c = &self.shared.counters;
        for (o, part) in wanted.iter().zip(&parts) {
            if let Err(e) = objects.insert(part, &o.hash(), o.exec) {
                cleanup();
                self.shared.warn(format!("hangar: cannot store a pulled object: {e}"));
                return Pull::Failed;
            }
            c.pulled_objects.fetch_add(1, Ordering::Relaxed);
            c.pulled_bytes.fetch_add(o.size, Ordering::Relaxed);
        }
        c.pulled_jobs.fetch_add(1, Ordering::Relaxed);
        Pull::Found(entry)
    }

    /// What a pull of `key` ends with when fetching its `wanted` objects did not go well
    /// (`None`: every object arrived whole).
    fn fetch_failure(
        &self,
        key: &str,
        wanted: &[crate::cache::OutputFile],
        fetched: Result<Vec<Result<Fetched, object_store::Error>>, RemoteError>,
        tmp: &Path,
    ) -> Option<Pull> {
        let results = match fetched {
            Ok(r) => r,
            Err(e) => {
                self.shared.failed(&e);
                return Some(Pull::Failed);
            }
        };
        for (o, r) in wanted.iter().zip(results) {
            match r {
                Ok(Fetched::Ok) => {}
                Ok(Fetched::Damaged(why)) => {
                    self.shared.mark_bad_object(&o.hash);
                    return Some(self.damaged(key, why));
                }
                Ok(Fetched::Local(e)) => {
                    self.shared.warn(format!("hangar: cannot write a pulled object into {}: {e}", tmp.display()));
                    return Some(Pull::Failed);
                }
                Err(e) => {
                    self.shared.failed(&self.shared.classify(&e));
                    self.shared.counters.lookups_failed.fetch_add(1, Ordering::Relaxed);
                    return Some(Pull::Failed);
                }
            }
        }
        None
    }

    /// Uploads one job now: its objects the remote lacks, then its record. Objects are
    /// hashed as they leave: a local object that rotted is never published.
    pub fn push(&self, objects: &LocalObjects, entry: RemoteRecord) -> Result<(), RemoteError> {
        if !self.shared.available() {
            self.shared.counters.push_failed.fetch_add(1, Ordering::Relaxed);
            return Err(RemoteError::Unreachable {
                url: self.shared.url.clone(),
                message: format!("not asked again after {} failures in a row", super::BREAKER),
            });
        }
        let key = entry.key.clone();
        let r = match &self.shared.local_root {
            // On this thread: the caller's threads are the pool (see `super::local`).
            Some(root) => push_local(&self.shared, root, objects, &entry),
            None => {
                let (shared, objects) = (self.shared.clone(), objects.clone());
                self.block(async move { push_job(&shared, &objects, entry).await })?
            }
        };
        note_push(&self.shared, r)?;
        lock(&self.shared.pushed).push(key);
        Ok(())
    }

    /// [`Remote::push`] in the background (the run goes on; [`Remote::wait_pushes`] waits).
    pub fn push_later(&self, objects: &LocalObjects, entry: RemoteRecord) {
        if !self.writes() {
            return;
        }
        let (shared, objects) = (self.shared.clone(), objects.clone());
        self.spawn(async move {
            if !shared.available() {
                shared.counters.push_failed.fetch_add(1, Ordering::Relaxed);
                return;
            }
            let key = entry.key.clone();
            let r = match shared.local_root.clone() {
                Some(root) => {
                    let s = shared.clone();
                    tokio::task::spawn_blocking(move || push_local(&s, &root, &objects, &entry)).await.unwrap_or_else(
                        |_| Err(RemoteError::Other { url: shared.url.clone(), message: "a push panicked".into() }),
                    )
                }
                None => push_job(&shared, &objects, entry).await,
            };
            if note_push(&shared, r).is_ok() {
                lock(&shared.pushed).push(key);
            }
        });
    }
}

fn note_push(shared: &Shared, r: Result<(), RemoteError>) -> Result<(), RemoteError> {
    match &r {
        Ok(()) => {
            shared.succeeded();
            shared.counters.pushed_jobs.fetch_add(1, Ordering::Relaxed);
        }
        Err(e) => {
            shared.counters.push_failed.fetch_add(1, Ordering::Relaxed);
            if e.is_network() {
                shared.failed(e);
            } else {
                shared.warn(format!("hangar: not pushed: {e}"));
            }
        }
    }
    r
}

/// Uploads the local object `local` to `path` in one request, checked against `hash`
/// first; its size.
async fn put_whole(shared: &Shared, path: &ObjPath, local: &Path, hash: &str) -> Result<u64, RemoteError> {
    let bytes = std::fs::read(local).map_err(|e| unreadable_local(shared, hash, e))?;
    if blake3::hash(&bytes).to_hex().as_str() != hash {
        return Err(corrupt_local(shared, hash));
    }
    let n = bytes.len() as u64;
    shared
        .store
        .put_opts(path, PutPayload::from(bytes), PutOptions::default())
        .await
        .map_err(|e| shared.classify(&e))?;
    Ok(n)
}

/// The error for a local object that does not hash to its name.
pub(super) fn corrupt_local(shared: &Shared, hash: &str) -> RemoteError {
    RemoteError::Other {
        url: shared.url.clone(),
        message: format!("local object {hash} is corrupt (run `hangar verify --repair`)"),
    }
}

/// The error for a local object that cannot be read (this machine's, not the remote's).
pub(super) fn unreadable_local(shared: &Shared, hash: &str, e: std::io::Error) -> RemoteError {
    RemoteError::Other { url: shared.url.clone(), message: format!("cannot read local object {hash}: {e}") }
}

/// The record of `entry` as it is uploaded, and whether it may replace the one there:
/// create-only, unless the entry there was found damaged this run.
fn record_upload(shared: &Shared, entry: &RemoteRecord) -> Result<(Vec<u8>, bool), RemoteError> {
    let body = serde_json::to_vec(entry)
        .map_err(|e| RemoteError::Other { url: shared.url.clone(), message: e.to_string() })?;
    Ok((body, shared.is_bad_object(&format!("record:{}", entry.key))))
}

/// [`push_job`] on a `file://` remote at `root`, with plain file calls: each object the
/// remote lacks copied and hashed in one pass, then the record.
fn push_local(shared: &Shared, root: &Path, objects: &LocalObjects, entry: &RemoteRecord) -> Result<(), RemoteError> {
    let remote_failure = |e: std::io::Error| shared.classify(&local_failure(e));
    let mut seen = HashSet::new();
    for o in entry.record.outputs.iter().filter(|o| seen.insert(o.hash.clone())) {
        let rel = shared.layout.object(&o.hash);
        if !shared.is_bad_object(&o.hash) && super::local::holds(root, rel.as_ref(), o.size) {
            continue;
        }
        let local = objects.path_of(&o.hash());
        match super::local::upload(root, rel.as_ref(), &local, &o.hash, o.size).map_err(remote_failure)? {
            super::local::Pushed::Ok => {}
            super::local::Pushed::Corrupt => return Err(corrupt_local(shared, &o.hash)),
            super::local::Pushed::Unreadable(e) => return Err(unreadable_local(shared, &o.hash, e)),
        }
        shared.counters.pushed_objects.fetch_add(1, Ordering::Relaxed);
        shared.counters.pushed_bytes.fetch_add(o.size, Ordering::Relaxed);
    }
    let (body, overwrite) = record_upload(shared, entry)?;
    super::local::put_record(root, shared.layout.record(&entry.key).as_ref(), &body, overwrite).map_err(remote_failure)
}

async fn push_job(shared: &Arc<Shared>, objects: &LocalObjects, entry: RemoteRecord) -> Result<(), RemoteError> {
    let net = |e: object_store::Error| shared.classify(&e);
    let mut seen = HashSet::new();
    for o in entry.record.outputs.iter().filter(|o| seen.insert(o.hash.clone())) {
        let path = shared.layout.object(&o.hash);
        let forced = shared.is_bad_object(&o.hash);
        match shared.store.head(&path).await {
            Ok(meta) if meta.size == o.size && !forced => continue,
            Ok(_) | Err(object_store::Error::NotFound { .. }) => {}
            Err(e) => return Err(net(e)),
        }
        let local = objects.path_of(&o.hash());
        let n = if o.size >= parts::FROM {
            parts::put(shared, &path, &local, &o.hash).await?
        } else {
            put_whole(shared, &path, &local, &o.hash).await?
        };
        shared.counters.pushed_objects.fetch_add(1, Ordering::Relaxed);
        shared.counters.pushed_bytes.fetch_add(n, Ordering::Relaxed);
    }
    let (body, overwrite) = record_upload(shared, &entry)?;
    let path = shared.layout.record(&entry.key);
    let mode = if overwrite { PutMode::Overwrite } else { PutMode::Create };
    let create = PutOptions { mode, ..Default::default() };
    match shared.store.put_opts(&path, PutPayload::from(body.clone()), create).await {
        // Another writer was first: its entry is as valid as ours (its objects went first).
        Ok(_) | Err(object_store::Error::AlreadyExists { .. }) => Ok(()),
        Err(object_store::Error::NotImplemented { .. }) | Err(object_store::Error::NotSupported { .. }) => {
            shared.store.put_opts(&path, PutPayload::from(body), PutOptions::default()).await.map_err(net)?;
            Ok(())
        }
        Err(e) => Err(net(e)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cache::OutputFile;

    fn entry(path: &str) -> RemoteRecord {
        let record = JobRecord {
            stage: "s".into(),
            job: "s[x]".into(),
            outs: vec!["out/".into()],
            outputs: vec![OutputFile { path: path.into(), hash: "ab".repeat(32), size: 1, exec: false }],
            run: Default::default(),
        };
        RemoteRecord::new("k", record, vec![])
    }

    #[test]
    fn a_remote_record_must_name_its_key_its_outs_and_paths_inside_them() {
        let outs = ["out/".to_string()];
        assert_eq!(entry("out/a.txt").check("k", Some(&outs)), Ok(()));
        assert!(entry("out/a.txt").check("other", Some(&outs)).unwrap_err().contains("names key `k`"));
        assert!(entry("out/a.txt").check("k", Some(&["elsewhere/".to_string()])).unwrap_err().contains("other outs"));
        for hostile in ["out/../../etc/passwd", "/etc/passwd", "elsewhere/a.txt", "out"] {
            let e = entry(hostile).check("k", Some(&outs)).unwrap_err();
            assert!(e.contains("bad output"), "{hostile}: {e}");
        }
        // An out declared without `/` may be one file or a folder, not both at once.
        let mut file_out = entry("out");
        file_out.record.outs = vec!["out".into()];
        assert_eq!(file_out.check("k", None), Ok(()));
        file_out.record.outputs[0].path = "out/a.txt".into();
        assert_eq!(file_out.check("k", None), Ok(()));
        let mut both = file_out.clone();
        both.record.outputs.push(OutputFile { path: "out".into(), ..both.record.outputs[0].clone() });
        assert!(both.check("k", None).unwrap_err().contains("bad output"));
        let mut bad_hash = entry("out/a.txt");
        bad_hash.record.outputs[0].hash = "../x".into();
        assert!(bad_hash.check("k", None).is_err());
    }
}
