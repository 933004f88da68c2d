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
//! - It is a whole section (written by temporary and rename) followed by the delta
//!   sections later runs appended (the jobs they changed, the ids they dropped, their
//!   generation). Each section ends in a blake3 chained from the one before it, so a torn,
//!   damaged, reordered or foreign file reads as no memo, and so does a delta appended to
//!   a file other than the one its run read. The last section's generation is the memo's.
//! - Each section ends with the digests of its run's plan (`exec::scheduler::replay`): with
//!   the same digests and every file as recorded, the next run is a no-op decided here.

use super::{Cache, OutputFile};
use crate::fingerprint::StatEntry;
use rustc_hash::FxHashMap;
use std::io::{self, Seek, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;

const MAGIC: &[u8] = b"hangar-run-memo-v3\n";
/// A memo is rewritten whole once its appended changes exceed this share of its jobs
/// (or [`MIN_COMPACT`]): reading stays one pass, and a run that changes a few jobs
/// appends a few entries instead of rewriting 10^5.
const COMPACT_SHARE: usize = 16;
const MIN_COMPACT: usize = 256;
const WHOLE: u8 = 0;
const DELTA: u8 = 1;

/// A plan's digests (`exec::scheduler::replay`): of its stages (everything its jobs' keys
/// are made of besides each job's item and its files' contents) and of the whole plan
/// (the stages and the items each one lists).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PlanDigest {
    pub stages: [u8; 32],
    pub whole: [u8; 32],
}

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
    /// The hash of the job set the run that wrote it stored ([`super::run_jobs`]).
    pub job_set: Option<String>,
    /// The digests of the plan the last section's run had (`exec::scheduler::replay`),
    /// when every section's run had them and every entry names all the files its job
    /// read: then a run of the same plan whose files all stat as recorded is a no-op.
    pub plan: Option<PlanDigest>,
    /// The file's length and last checksum: a delta is appended only to exactly this.
    file_len: u64,
    tail: [u8; 32],
    /// Job entries and drops in its delta sections.
    appended: usize,
}

impl RunMemo {
    /// Whether `changes` more appended entries would still leave it compact enough.
    pub fn can_append(&self, changes: usize) -> bool {
        self.appended + changes <= (self.jobs.len() / COMPACT_SHARE).max(MIN_COMPACT)
    }
}

impl Cache {
    /// The index's current generation (see [`super::index`]).
    pub fn generation(&self) -> io::Result<Generation> {
        self.index.generation()
    }

    /// Voids every memo: called before any write to the `jobs` or `latest` tree.
    pub fn bump_generation(&self) -> io::Result<()> {
        self.index.bump_generation()
    }

    fn memo_path(&self, scope: &str) -> PathBuf {
        memo_path(&self.dir, scope)
    }

    /// `scope`'s memo, when there is one written at the index's current generation.
    pub fn read_memo(&self, scope: &str) -> Option<RunMemo> {
        self.load_memo(scope).filter(|m| self.is_current(m))
    }

    /// `scope`'s memo as its file says, whatever the index's generation: a run reads it
    /// while it plans, and asks [`Cache::is_current`] before trusting it.
    pub fn load_memo(&self, scope: &str) -> Option<RunMemo> {
        load(&self.dir, scope)
    }

    /// Whether `memo` was written at the index's current generation.
    pub fn is_current(&self, memo: &RunMemo) -> bool {
        self.generation().is_ok_and(|g| g == memo.generation)
    }

    /// Writes `scope`'s memo whole at the index's current generation (the caller has
    /// flushed the index), its `jobs` entries put by `fill`; `job_set` and `plan` (its
    /// plan's digests) are the run's.
    pub fn write_memo(
        &self,
        scope: &str,
        job_set: Option<&str>,
        plan: Option<PlanDigest>,
        jobs: u64,
        fill: impl FnOnce(&mut MemoWriter),
    ) -> io::Result<()> {
        let generation = self.generation()?;
        let path = self.memo_path(scope);
        std::fs::create_dir_all(path.parent().expect("in memo/"))?;
        self.index.memo_written();
        let head = Head { kind: WHOLE, generation, scope: Some(scope), job_set, plan, jobs, prev: [0; 32] };
        hangar_util::atomic::replace_with(&path, "new", |tmp| {
            let mut f = std::fs::File::create(tmp)?;
            f.write_all(MAGIC)?;
            let mut w = MemoWriter::start(f, MAGIC.len() as u64, &head)?;
            fill(&mut w);
            w.finish()
        })
    }

    /// Appends to `scope`'s memo file, which must still be exactly `read` (the memo this
    /// run started from), the changes `fill` puts (`jobs` entries, and any drops), at the
    /// index's current generation. Not synced: a torn append reads as no memo.
    pub fn append_memo(
        &self,
        scope: &str,
        read: &RunMemo,
        job_set: Option<&str>,
        plan: Option<PlanDigest>,
        jobs: u64,
        fill: impl FnOnce(&mut MemoWriter),
    ) -> io::Result<()> {
        let generation = self.generation()?;
        self.index.memo_written();
        // Not in append mode: the section's length is written last, at its start.
        let mut f = std::fs::OpenOptions::new().read(true).write(true).open(self.memo_path(scope))?;
        if f.metadata()?.len() != read.file_len {
            return Err(io::Error::other("the memo changed since this run read it"));
        }
        f.seek(io::SeekFrom::Start(read.file_len))?;
        let head = Head { kind: DELTA, generation, scope: None, job_set, plan, jobs, prev: read.tail };
        let written = MemoWriter::start(f, read.file_len, &head).and_then(|mut w| {
            fill(&mut w);
            w.finish()
        });
        if written.is_err() {
            // The memo as it was rather than a section cut short (which reads as none).
            let _ =
                std::fs::OpenOptions::new().write(true).open(self.memo_path(scope)).map(|f| f.set_len(read.file_len));
        }
        written
    }

    /// Removes `scope`'s memo (a run that cannot vouch for one).
    pub fn forget_memo(&self, scope: &str) {
        let _ = std::fs::remove_file(self.memo_path(scope));
    }
}

fn memo_path(cache_dir: &Path, scope: &str) -> PathBuf {
    let h = blake3::hash(scope.as_bytes()).to_hex();
    cache_dir.join("memo").join(format!("{}.bin", &h[..32]))
}

/// The memo of `scope` in the cache at `cache_dir` as its file says (see
/// [`Cache::load_memo`]); readable before the cache is open, as a run prepares.
pub fn load(cache_dir: &Path, scope: &str) -> Option<RunMemo> {
    let file = std::fs::File::open(memo_path(cache_dir, scope)).ok()?;
    // Mapped, not read: at 10^5 jobs a read copied ~40 MB into fresh heap pages the
    // kernel had to zero first, for bytes already in the page cache.
    // SAFETY: memo files are only ever replaced by rename (a new inode) or appended to,
    // never rewritten or truncated in place, so the mapped bytes do not change while
    // they are decoded; a file changed anyway fails its checksums.
    let bytes = unsafe { memmap2::Mmap::map(&file) }.ok()?;
    decode(&bytes, scope)
}

pub(super) fn new_index_id() -> [u8; 16] {
    let mut h = blake3::Hasher::new();
    h.update(&std::process::id().to_le_bytes());
    let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default();
    h.update(&now.as_nanos().to_le_bytes());
    h.update(super::hostname().as_bytes());
    let mut id = [0u8; 16];
    id.copy_from_slice(&h.finalize().as_bytes()[..16]);
    id
}

pub(super) fn encode_generation(g: Generation) -> [u8; 24] {
    let mut b = [0u8; 24];
    b[..16].copy_from_slice(&g.index);
    b[16..].copy_from_slice(&g.counter.to_le_bytes());
    b
}

pub(super) fn decode_generation(b: &[u8]) -> Option<Generation> {
    (b.len() == 24).then(|| Generation {
        index: b[..16].try_into().expect("16 bytes"),
        counter: u64::from_le_bytes(b[16..].try_into().expect("8 bytes")),
    })
}

/// What a section's body starts with; `jobs` is how many job entries will follow.
struct Head<'h> {
    kind: u8,
    generation: Generation,
    scope: Option<&'h str>,
    job_set: Option<&'h str>,
    plan: Option<PlanDigest>,
    jobs: u64,
    prev: [u8; 32],
}

/// A memo section being written, job by job, straight to its file and hashed as it goes
/// (10^5 jobs: ~40 MB never held in memory). The file: magic, then sections, each its
/// body's length, the body, and a blake3 of the previous section's checksum (zeros for the
/// first) and the body. A body: kind (whole or delta), generation, job set hash (empty:
/// none), scope (the whole section only), the number of jobs, the jobs (id, key, outputs:
/// path, hash, size, exec; stat entries: path, entry), the ids dropped (a delta only),
/// then the run's plan digests (a 0 byte, or a 1 and 64 bytes). Integers are
/// little-endian; strings a u32 length and their bytes. The length is written last, over
/// the zeros it starts as: a section cut short reads as no memo.
pub struct MemoWriter {
    out: io::BufWriter<std::fs::File>,
    /// Where the section's length goes.
    len_at: u64,
    body_len: u64,
    hash: blake3::Hasher,
    /// One job's entry, encoded before it is hashed and written.
    entry: Vec<u8>,
    declared: u64,
    count: u64,
    dropped: Vec<u8>,
    drops: u64,
    /// The plan digests written last: `None` once an entry left out a file its job read.
    plan: Option<PlanDigest>,
    /// The first write that failed: [`MemoWriter::finish`] reports it.
    failed: Option<io::Error>,
}

impl MemoWriter {
    /// A section of `head` written into `file` from `at`, where `file` stands.
    fn start(file: std::fs::File, at: u64, head: &Head) -> io::Result<MemoWriter> {
        let mut body = Vec::with_capacity(128);
        body.push(head.kind);
        body.extend_from_slice(&encode_generation(head.generation));
        put_str(&mut body, head.job_set.unwrap_or(""));
        if let Some(scope) = head.scope {
            put_str(&mut body, scope);
        }
        body.extend_from_slice(&head.jobs.to_le_bytes());
        let mut hash = blake3::Hasher::new();
        hash.update(&head.prev);
        let mut w = MemoWriter {
            out: io::BufWriter::with_capacity(1 << 16, file),
            len_at: at,
            body_len: 0,
            hash,
            entry: Vec::new(),
            declared: head.jobs,
            count: 0,
            dropped: Vec::new(),
            drops: 0,
            plan: head.plan,
            failed: None,
        };
        w.out.write_all(&0u64.to_le_bytes())?;
        w.body(&body);
        Ok(w)
    }

    /// Bytes of the body: hashed, counted and written (the first failure is kept).
    fn body(&mut self, bytes: &[u8]) {
        self.hash.update(bytes);
        self.body_len += bytes.len() as u64;
        if self.failed.is_none() {
            if let Err(e) = self.out.write_all(bytes) {
                self.failed = Some(e);
            }
        }
    }

    pub fn job<'e>(
        &mut self,
        id: &str,
        key: &str,
        outputs: &[OutputFile],
        stats: impl ExactSizeIterator<Item = (&'e str, &'e StatEntry)>,
    ) {
        let mut w = std::mem::take(&mut self.entry);
        w.clear();
        put_str(&mut w, id);
        put_str(&mut w, key);
        w.extend_from_slice(&(outputs.len() as u32).to_le_bytes());
        for o in outputs {
            put_str(&mut w, &o.path);
            put_str(&mut w, &o.hash);
            w.extend_from_slice(&o.size.to_le_bytes());
            w.push(o.exec as u8);
        }
        w.extend_from_slice(&(stats.len() as u32).to_le_bytes());
        for (path, e) in stats {
            put_str(&mut w, path);
            w.extend_from_slice(e);
        }
        self.body(&w);
        self.entry = w;
        self.count += 1;
    }

    /// A job the scope no longer has (in a delta).
    pub fn drop_job(&mut self, id: &str) {
        put_str(&mut self.dropped, id);
        self.drops += 1;
    }

    /// The entry just written lacks the stat entry of a file its job read or wrote: the
    /// memo can still decide jobs one by one, but no longer a whole run (no plan digests).
    pub fn left_out_a_file(&mut self) {
        self.plan = None;
    }

    /// Job entries and drops written so far.
    pub fn len(&self) -> usize {
        (self.count + self.drops) as usize
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The drops and the checksum written, then the length at the section's start.
    fn finish(mut self) -> io::Result<()> {
        if self.count != self.declared {
            return Err(io::Error::other(format!(
                "a memo section declared {} jobs and was given {}",
                self.declared, self.count
            )));
        }
        let mut tail = std::mem::take(&mut self.dropped);
        tail.splice(0..0, self.drops.to_le_bytes());
        match self.plan {
            Some(d) => {
                tail.push(1);
                tail.extend_from_slice(&d.stages);
                tail.extend_from_slice(&d.whole);
            }
            None => tail.push(0),
        }
        self.body(&tail);
        if let Some(e) = self.failed.take() {
            return Err(e);
        }
        self.out.write_all(self.hash.finalize().as_bytes())?;
        let mut f = self.out.into_inner().map_err(|e| e.into_error())?;
        f.seek(io::SeekFrom::Start(self.len_at))?;
        f.write_all(&self.body_len.to_le_bytes())
    }
}

fn chain(prev: &[u8; 32], body: &[u8]) -> blake3::Hash {
    let mut h = blake3::Hasher::new();
    h.update(prev);
    h.update(body);
    h.finalize()
}

fn put_str(w: &mut Vec<u8>, s: &str) {
    w.extend_from_slice(&(s.len() as u32).to_le_bytes());
    w.extend_from_slice(s.as_bytes());
}

/// The memo in `bytes` if every section is whole and chained, of this format and of
/// `scope`.
fn decode(bytes: &[u8], scope: &str) -> Option<RunMemo> {
    let mut file = Reader(bytes.strip_prefix(MAGIC)?);
    let mut memo: Option<RunMemo> = None;
    let mut tail = [0u8; 32];
    while !file.0.is_empty() {
        let len = usize::try_from(file.u64()?).ok()?;
        let body = file.take(len)?;
        let sum = file.take(32)?;
        if chain(&tail, body).as_bytes() != sum {
            return None;
        }
        tail.copy_from_slice(sum);
        let mut r = Reader(body);
        let kind = r.take(1)?[0];
        let generation = decode_generation(r.take(24)?)?;
        let job_set = Some(r.str()?.to_string()).filter(|h| !h.is_empty());
        let m = match (kind, memo.as_mut()) {
            (WHOLE, None) => {
                if r.str()? != scope {
                    return None;
                }
                memo.insert(RunMemo {
                    generation,
                    jobs: FxHashMap::default(),
                    job_set,
                    plan: None,
                    file_len: 0,
                    tail,
                    appended: 0,
                })
            }
            (DELTA, Some(m)) => {
                m.generation = generation;
                m.job_set = job_set;
                m
            }
            _ => return None,
        };
        let n = r.u64()? as usize;
        // Bounded by what the bytes can hold: a count is never trusted to size memory.
        m.jobs.reserve(n.min(body.len() / 8));
        for _ in 0..n {
            let id = r.str()?.to_string();
            let job = job_entry(&mut r)?;
            m.jobs.insert(id, job);
        }
        let drops = r.u64()? as usize;
        for _ in 0..drops {
            m.jobs.remove(r.str()?);
        }
        let plan = match r.take(1)?[0] {
            0 => None,
            1 => Some(PlanDigest { stages: r.take(32)?.try_into().ok()?, whole: r.take(32)?.try_into().ok()? }),
            _ => return None,
        };
        // A delta's digest stands only on sections that all had one.
        m.plan = match kind {
            WHOLE => plan,
            _ => m.plan.and(plan),
        };
        if kind == DELTA {
            m.appended += n + drops;
        }
        if !r.0.is_empty() {
            return None;
        }
        m.tail = tail;
    }
    let mut memo = memo?;
    memo.file_len = bytes.len() as u64;
    Some(memo)
}

/// One job's entry, after its id.
fn job_entry(r: &mut Reader) -> Option<MemoJob> {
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
    Some(MemoJob { key, outputs: Arc::new(outputs), stats })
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
        cache.write_memo("ws\0p.yaml", Some("set1"), None, 1, fill(&[("a", &a)])).unwrap();
        let memo = cache.read_memo("ws\0p.yaml").expect("written at this generation");
        assert_eq!(memo.jobs.get("a"), Some(&a));
        assert_eq!(memo.job_set.as_deref(), Some("set1"));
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
            cache.write_memo("s", None, None, 0, |_| {}).unwrap();
            cache.generation().unwrap()
        };
        std::fs::remove_dir_all(dir.path().join("index")).unwrap();
        let cache = Cache::open(dir.path()).unwrap();
        assert_ne!(cache.generation().unwrap(), first);
        assert!(cache.read_memo("s").is_none());
    }

    fn fill<'a>(jobs: &'a [(&'a str, &'a MemoJob)]) -> impl FnOnce(&mut MemoWriter) + 'a {
        move |w| {
            for (id, j) in jobs {
                w.job(id, &j.key, &j.outputs, j.stats.iter().map(|(p, e)| (p.as_str(), e)));
            }
        }
    }

    #[test]
    fn appended_changes_apply_in_order_and_only_to_the_file_they_were_made_from() {
        let dir = tempfile::tempdir().unwrap();
        let cache = Cache::open(dir.path()).unwrap();
        let (a, b, c) = (job("ka"), job("kb"), job("kc"));
        cache.write_memo("s", Some("set1"), None, 2, fill(&[("a", &a), ("b", &b)])).unwrap();
        let first = cache.read_memo("s").unwrap();
        let entry = super::super::LatestEntry { key: "k".into(), components: vec![] };
        cache.commit(&[], &[(Cache::latest_key("s", "c"), entry)]).unwrap();
        assert!(cache.read_memo("s").is_none(), "the commit voided it");

        // A run that changed `b`, added `c` and dropped `a`.
        let b2 = job("kb2");
        cache
            .append_memo("s", &first, Some("set2"), None, 2, |w| {
                fill(&[("b", &b2), ("c", &c)])(w);
                w.drop_job("a");
                assert_eq!(w.len(), 3);
            })
            .unwrap();
        let second = cache.read_memo("s").expect("the delta carries the current generation");
        assert_eq!(second.jobs.len(), 2);
        assert_eq!(second.jobs.get("b"), Some(&b2));
        assert_eq!(second.jobs.get("c"), Some(&c));
        assert_eq!(second.job_set.as_deref(), Some("set2"));
        assert_eq!(second.appended, 3);
        assert!(second.can_append(MIN_COMPACT - 3) && !second.can_append(MIN_COMPACT - 2));

        // The memo the first run read is no longer the file: appending to it is refused.
        assert!(cache.append_memo("s", &first, None, None, 0, |_| {}).is_err());

        // A delta section moved onto another file breaks the chain; a torn one is no memo.
        let path = cache.memo_path("s");
        let bytes = std::fs::read(&path).unwrap();
        let delta = bytes[first.file_len as usize..].to_vec();
        cache.write_memo("s", Some("other"), None, 2, fill(&[("a", &a), ("b", &b)])).unwrap();
        let mut spliced = std::fs::read(&path).unwrap();
        spliced.extend_from_slice(&delta);
        std::fs::write(&path, &spliced).unwrap();
        assert!(cache.load_memo("s").is_none(), "a delta of another file's chain");
        std::fs::write(&path, &bytes[..bytes.len() - 5]).unwrap();
        assert!(cache.load_memo("s").is_none(), "a torn delta");
        std::fs::write(&path, &bytes).unwrap();
        assert!(cache.read_memo("s").is_some());
    }

    #[test]
    fn a_section_not_written_to_its_end_leaves_the_memo_as_it_was() {
        let dir = tempfile::tempdir().unwrap();
        let cache = Cache::open(dir.path()).unwrap();
        let (a, b) = (job("ka"), job("kb"));
        cache.write_memo("s", Some("set1"), None, 1, fill(&[("a", &a)])).unwrap();
        let bytes = std::fs::read(cache.memo_path("s")).unwrap();
        // Fewer entries than declared: refused, the file untouched, nothing left beside it.
        assert!(cache.write_memo("s", Some("set2"), None, 2, fill(&[("b", &b)])).is_err());
        let first = cache.read_memo("s").expect("the memo before");
        assert!(cache.append_memo("s", &first, None, None, 2, fill(&[("b", &b)])).is_err());
        let names: Vec<_> =
            std::fs::read_dir(dir.path().join("memo")).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names.len(), 1, "{names:?}");
        assert_eq!(std::fs::read(cache.memo_path("s")).unwrap(), bytes, "a refused append is cut off again");
        assert!(cache.read_memo("s").is_some());
        // The length is what a reader trusts: zeroed, the whole file is no memo.
        let mut cut = bytes.clone();
        cut[MAGIC.len()..MAGIC.len() + 8].fill(0);
        std::fs::write(cache.memo_path("s"), &cut).unwrap();
        assert!(cache.read_memo("s").is_none());
    }

    #[test]
    fn the_plan_digest_stands_while_every_section_had_one_and_named_every_file() {
        let dir = tempfile::tempdir().unwrap();
        let cache = Cache::open(dir.path()).unwrap();
        let (a, b) = (job("ka"), job("kb"));
        let (d1, d2) = (PlanDigest { stages: [1; 32], whole: [3; 32] }, PlanDigest { stages: [2; 32], whole: [4; 32] });
        cache.write_memo("s", Some("set1"), Some(d1), 1, fill(&[("a", &a)])).unwrap();
        let first = cache.read_memo("s").unwrap();
        assert_eq!(first.plan, Some(d1));
        cache.append_memo("s", &first, Some("set2"), Some(d2), 1, fill(&[("b", &b)])).unwrap();
        let second = cache.read_memo("s").unwrap();
        assert_eq!(second.plan, Some(d2), "the last section's run's plan");
        // A run whose plan has no digest voids it, and a later one cannot bring it back:
        // the entries that run wrote may leave out what their jobs read.
        cache.append_memo("s", &second, None, None, 0, |_| {}).unwrap();
        let third = cache.read_memo("s").unwrap();
        assert_eq!(third.plan, None);
        cache.append_memo("s", &third, None, Some(d1), 0, |_| {}).unwrap();
        assert_eq!(cache.read_memo("s").unwrap().plan, None);
        // An entry that left out a file of its job's: no digest either.
        cache
            .write_memo("s", Some("set3"), Some(d1), 1, |w| {
                fill(&[("a", &a)])(w);
                w.left_out_a_file();
            })
            .unwrap();
        let whole = cache.read_memo("s").unwrap();
        assert_eq!((whole.plan, whole.jobs.len()), (None, 1));
    }
}
