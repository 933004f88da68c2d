//! Large objects in parts: pushed as a multipart upload, pulled as ranged reads several at
//! once and written in order, hashed on the way either side. A 64 MiB object is never whole
//! in memory, and one request's round trip no longer bounds how fast it moves (a single
//! stream from the CI's Garage came at 147 MB/s, from a `file://` remote at 84-95 MB/s).

use super::{RemoteError, Shared};
use futures::StreamExt;
use object_store::path::Path as ObjPath;
use object_store::{ObjectStoreExt, WriteMultipart};
use std::fs::File;
use std::io::{Read, Write};
use std::path::Path;

/// Objects from this size move in parts.
pub(super) const FROM: u64 = 16 << 20;
/// A part (S3 wants at least 5 MiB for every part but the last).
const PART: u64 = 8 << 20;
/// Parts in flight for one object.
const AT_ONCE: usize = 4;

/// Uploads the local object `local` to `path` in parts, checking on the way that its bytes
/// hash to `hash` (a corrupt local object is aborted, never completed); its size.
pub(super) async fn put(shared: &Shared, path: &ObjPath, local: &Path, hash: &str) -> Result<u64, RemoteError> {
    let net = |e: object_store::Error| shared.classify(&e);
    let unreadable = |e: std::io::Error| super::transfer::unreadable_local(shared, hash, e);
    let mut file = File::open(local).map_err(unreadable)?;
    let upload = shared.store.put_multipart(path).await.map_err(net)?;
    let mut parts = WriteMultipart::new_with_chunk_size(upload, PART as usize);
    let mut h = blake3::Hasher::new();
    let mut buf = vec![0u8; PART as usize];
    loop {
        let n = match read_full(&mut file, &mut buf) {
            Ok(n) => n,
            Err(e) => {
                let _ = parts.abort().await;
                return Err(unreadable(e));
            }
        };
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
        if let Err(e) = parts.wait_for_capacity(AT_ONCE).await {
            let _ = parts.abort().await;
            return Err(net(e));
        }
        parts.write(&buf[..n]);
    }
    if h.finalize().to_hex().as_str() != hash {
        let _ = parts.abort().await;
        return Err(super::transfer::corrupt_local(shared, hash));
    }
    parts.finish().await.map_err(net)?;
    Ok(h.count())
}

/// Reads `size` bytes of `path` as ranged reads, [`AT_ONCE`] in flight, into `dest` and `h`
/// in order; `Ok(Some(e))` when writing `dest` failed.
pub(super) async fn read_into(
    shared: &Shared,
    path: &ObjPath,
    size: u64,
    dest: &mut File,
    h: &mut blake3::Hasher,
) -> Result<Option<std::io::Error>, object_store::Error> {
    let ranges = (0..size.div_ceil(PART)).map(|i| i * PART..((i + 1) * PART).min(size));
    let mut chunks = futures::stream::iter(ranges).map(|r| shared.store.get_range(path, r)).buffered(AT_ONCE);
    while let Some(chunk) = chunks.next().await {
        let chunk = chunk?;
        h.update(&chunk);
        if let Err(e) = dest.write_all(&chunk) {
            return Ok(Some(e));
        }
    }
    Ok(None)
}

/// Fills `buf` from `f` as far as the file goes; how many bytes.
fn read_full(f: &mut File, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match f.read(&mut buf[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(n)
}
