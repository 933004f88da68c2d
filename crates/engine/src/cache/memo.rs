//! The run memo: what the last clean, complete run of a scope (`<workspace>\0<pipeline>`)
//! left, in one file, so that the next run decides its unchanged jobs by `stat`s alone
//! (ninja's `.ninja_log` idea): every job's key, its outputs, and the stat-cache entries
//! of the files it read and wrote, kept with the job so that deciding it is one lookup.
//!
//! At 10^5 jobs the index lookups a no-op made per job (its latest key, its record, two
//! stat entries) were most of the run: sled's page cache (32 MB) holds a fraction of the
//! records, so most lookups read and decoded pages from disk.
//!
//! A memo is only an accelerator, and it must never say more than the index does:
//! - It names the index *generation* it was written at ([`Cache::generation`]): a random
//!   id made with the index, and a counter every write to the `jobs` or `latest` tree
//!   bumps first (a commit, a journal replay, a prune, a migration, `gc`). Any other
//!   generation makes it void as a whole, so what it says of a job's latest key and record
//!   is what the index says.
//! - A memo is written only by a run that left the scope's `latest` entries exactly its
//!   own jobs (complete, not partial, nothing failed), after the index is flushed.
//! - Its stat entries are facts that stay true without the index (this stat had this
//!   hash), checked like the tree's, racy rule included.
//! - It is written whole (temporary and rename) and ends in a blake3 of its bytes: a torn,
//!   damaged or foreign file reads as no memo.

use super::{Cache, OutputFile};
use crate::fingerprint::StatEntry;
use rustc_hash::FxHashMap;
use std::io;
use std::path::PathBuf;
use std::sync::Arc;

const MAGIC: &[u8] = b"hangar-run-memo-v1\n";
const GENERATION_KEY: &[u8] = b"index-generation";

/// Which state of the index a memo was written against.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Generation {
    /// Made once with the index: a new index (one deleted and recreated) is another.
    pub index: [u8; 16],
    pub counter: u64,
}

/// One job as the last clean run left it.
#[derive(Debug, Clone, PartialEq)]
pub struct MemoJob {
    pub key: String,
    pub outputs: Arc<Vec<OutputFile>>,
    /// The stat-cache entries of the files it read and wrote (workspace-relative path).
    pub stats: Vec<(String, StatEntry)>,
}

/// A scope's memo, read back.
#[derive(Debug)]
pub struct RunMemo {
    /// The index generation it was written at (the current one, when read).
    pub generation: Generation,
    /// Job id -> what it was: every job the scope's `latest` entries hold.
    pub jobs: FxHashMap<String, MemoJob>,
}

impl Cache {
    /// The index's current generation (made on first use).
    pub fn generation(&self) -> Result<Generation, sled::Error> {
        if let Some(g) = self.db.get(GENERATION_KEY)?.and_then(|v| decode_generation(&v)) {
            return Ok(g);
        }
        let g = Generation { index: new_index_id(), counter: 0 };
        self.db.insert(GENERATION_KEY, &encode_generation(g)[..])?;
        Ok(g)
    }

    /// Voids every memo: called before any write to the `jobs` or `latest` tree.
    pub fn bump_generation(&self) -> Result<(), sled::Error> {
        let g = self.generation()?;
        self.db.insert(GENERATION_KEY, &encode_generation(Generation { counter: g.counter + 1, ..g })[..])?;
        Ok(())
    }

    fn memo_path(&self, scope: &str) -> PathBuf {
        let h = blake3::hash(scope.as_bytes()).to_hex();
        self.dir.join("memo").join(format!("{}.bin", &h[..32]))
    }

    /// `scope`'s memo, when there is one written at the index's current generation.
    pub fn read_memo(&self, scope: &str) -> Option<RunMemo> {
        self.load_memo(scope).filter(|m| self.is_current(m))
    }

    /// `scope`'s memo as its file says, whatever the index's generation: a run reads it
    /// while it plans, and asks [`Cache::is_current`] before trusting it.
    pub fn load_memo(&self, scope: &str) -> Option<RunMemo> {
        decode(&std::fs::read(self.memo_path(scope)).ok()?, scope)
    }

    /// Whether `memo` was written at the index's current generation.
    pub fn is_current(&self, memo: &RunMemo) -> bool {
        self.generation().is_ok_and(|g| g == memo.generation)
    }

    /// Writes `scope`'s memo, as `writer` holds it, at the index's current generation
    /// (the caller has flushed the index).
    pub fn write_memo(&self, scope: &str, writer: MemoWriter) -> io::Result<()> {
        let generation = self.generation().map_err(io::Error::other)?;
        let path = self.memo_path(scope);
        std::fs::create_dir_all(path.parent().expect("in memo/"))?;
        hangar_util::atomic::write(&path, &writer.finish(generation, scope))
    }

    /// Removes `scope`'s memo (a run that cannot vouch for one).
    pub fn forget_memo(&self, scope: &str) {
        let _ = std::fs::remove_file(self.memo_path(scope));
    }
}

fn new_index_id() -> [u8; 16] {
    let mut h = blake3::Hasher::new();
    h.update(&std::process::id().to_le_bytes());
    let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default();
    h.update(&now.as_nanos().to_le_bytes());
    h.update(super::hostname().as_bytes());
    let mut id = [0u8; 16];
    id.copy_from_slice(&h.finalize().as_bytes()[..16]);
    id
}

fn encode_generation(g: Generation) -> [u8; 24] {
    let mut b = [0u8; 24];
    b[..16].copy_from_slice(&g.index);
    b[16..].copy_from_slice(&g.counter.to_le_bytes());
    b
}

fn decode_generation(b: &[u8]) -> Option<Generation> {
    (b.len() == 24).then(|| Generation {
        index: b[..16].try_into().expect("16 bytes"),
        counter: u64::from_le_bytes(b[16..].try_into().expect("8 bytes")),
    })
}

/// A memo being written, job by job, straight into its bytes (10^5 jobs: no structure
/// built first). The file: magic, generation, scope, jobs (id, key, outputs: path, hash,
/// size, exec; stat entries: path, entry), then a blake3 of everything before it.
/// Integers are little-endian; strings a u32 length and their bytes.
#[derive(Default)]
pub struct MemoWriter {
    jobs: Vec<u8>,
    count: u64,
}

impl MemoWriter {
    pub fn with_capacity(jobs: usize) -> MemoWriter {
        MemoWriter { jobs: Vec::with_capacity(jobs * 320), count: 0 }
    }

    pub fn job<'e>(
        &mut self,
        id: &str,
        key: &str,
        outputs: &[OutputFile],
        stats: impl ExactSizeIterator<Item = (&'e str, &'e StatEntry)>,
    ) {
        let w = &mut self.jobs;
        put_str(w, id);
        put_str(w, key);
        w.extend_from_slice(&(outputs.len() as u32).to_le_bytes());
        for o in outputs {
            put_str(w, &o.path);
            put_str(w, &o.hash);
            w.extend_from_slice(&o.size.to_le_bytes());
            w.push(o.exec as u8);
        }
        w.extend_from_slice(&(stats.len() as u32).to_le_bytes());
        for (path, e) in stats {
            put_str(w, path);
            w.extend_from_slice(e);
        }
        self.count += 1;
    }

    fn finish(self, g: Generation, scope: &str) -> Vec<u8> {
        let mut w = Vec::with_capacity(self.jobs.len() + 128 + scope.len());
        w.extend_from_slice(MAGIC);
        w.extend_from_slice(&encode_generation(g));
        put_str(&mut w, scope);
        w.extend_from_slice(&self.count.to_le_bytes());
        w.extend_from_slice(&self.jobs);
        let sum = blake3::hash(&w);
        w.extend_from_slice(sum.as_bytes());
        w
    }
}

fn put_str(w: &mut Vec<u8>, s: &str) {
    w.extend_from_slice(&(s.len() as u32).to_le_bytes());
    w.extend_from_slice(s.as_bytes());
}

/// The memo in `bytes` if it is whole, of this format and of `scope`.
fn decode(bytes: &[u8], scope: &str) -> Option<RunMemo> {
    let (body, sum) = bytes.split_at_checked(bytes.len().checked_sub(32)?)?;
    if blake3::hash(body).as_bytes() != sum {
        return None;
    }
    let mut r = Reader(body.strip_prefix(MAGIC)?);
    let generation = decode_generation(r.take(24)?)?;
    if r.str()? != scope {
        return None;
    }
    let n = r.u64()? as usize;
    // Bounded by what the bytes can hold: a count is never trusted to size memory.
    let mut jobs = FxHashMap::with_capacity_and_hasher(n.min(body.len() / 8), Default::default());
    for _ in 0..n {
        let id = r.str()?.to_string();
        let key = r.str()?.to_string();
        let m = r.u32()? as usize;
        let mut outputs = Vec::with_capacity(m.min(r.0.len() / 8));
        for _ in 0..m {
            let path = r.str()?.to_string();
            let hash = r.str()?.to_string();
            let size = r.u64()?;
            let exec = r.take(1)?[0] != 0;
            outputs.push(OutputFile { path, hash, size, exec });
        }
        let m = r.u32()? as usize;
        let mut stats = Vec::with_capacity(m.min(r.0.len() / 68));
        for _ in 0..m {
            let path = r.str()?.to_string();
            let e: StatEntry = r.take(64)?.try_into().ok()?;
            stats.push((path, e));
        }
        jobs.insert(id, MemoJob { key, outputs: Arc::new(outputs), stats });
    }
    r.0.is_empty().then_some(RunMemo { generation, jobs })
}

struct Reader<'b>(&'b [u8]);

impl<'b> Reader<'b> {
    fn take(&mut self, n: usize) -> Option<&'b [u8]> {
        let (a, b) = self.0.split_at_checked(n)?;
        self.0 = b;
        Some(a)
    }
    fn u32(&mut self) -> Option<u32> {
        Some(u32::from_le_bytes(self.take(4)?.try_into().ok()?))
    }
    fn u64(&mut self) -> Option<u64> {
        Some(u64::from_le_bytes(self.take(8)?.try_into().ok()?))
    }
    fn str(&mut self) -> Option<&'b str> {
        let n = self.u32()? as usize;
        std::str::from_utf8(self.take(n)?).ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn job(key: &str) -> MemoJob {
        let o = OutputFile { path: "out/a.txt".into(), hash: "ab".repeat(32), size: 3, exec: false };
        MemoJob { key: key.into(), outputs: Arc::new(vec![o]), stats: vec![("data/a.txt".to_string(), [7u8; 64])] }
    }

    #[test]
    fn a_memo_reads_back_only_whole_of_its_scope_and_at_its_generation() {
        let dir = tempfile::tempdir().unwrap();
        let cache = Cache::open(dir.path()).unwrap();
        let a = job("k1");
        let mut w = MemoWriter::default();
        w.job("a", &a.key, &a.outputs, a.stats.iter().map(|(p, e)| (p.as_str(), e)));
        cache.write_memo("ws\0p.yaml", w).unwrap();
        let memo = cache.read_memo("ws\0p.yaml").expect("written at this generation");
        assert_eq!(memo.jobs.get("a"), Some(&a));
        assert!(cache.read_memo("ws\0other.yaml").is_none(), "another scope has no memo");

        // A torn or flipped byte is no memo.
        let path = cache.memo_path("ws\0p.yaml");
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() - 1]).unwrap();
        assert!(cache.read_memo("ws\0p.yaml").is_none());
        let mut flipped = bytes.clone();
        flipped[MAGIC.len() + 30] ^= 1;
        std::fs::write(&path, &flipped).unwrap();
        assert!(cache.read_memo("ws\0p.yaml").is_none());

        // Any write to the index voids it.
        std::fs::write(&path, &bytes).unwrap();
        assert!(cache.read_memo("ws\0p.yaml").is_some());
        let entry = super::super::LatestEntry { key: "k2".into(), components: vec![] };
        cache.commit(&[], &[(Cache::latest_key("ws\0p.yaml", "a"), entry)]).unwrap();
        assert!(cache.read_memo("ws\0p.yaml").is_none(), "a commit bumps the generation");
    }

    #[test]
    fn a_new_index_is_another_generation() {
        let dir = tempfile::tempdir().unwrap();
        let first = {
            let cache = Cache::open(dir.path()).unwrap();
            cache.write_memo("s", MemoWriter::default()).unwrap();
            cache.generation().unwrap()
        };
        std::fs::remove_dir_all(dir.path().join("index")).unwrap();
        let cache = Cache::open(dir.path()).unwrap();
        assert_ne!(cache.generation().unwrap(), first);
        assert!(cache.read_memo("s").is_none());
    }
}
