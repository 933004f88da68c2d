//! A shared remote cache: job records and content-addressed objects on an object store
//! (`s3://bucket/prefix` for any S3-compatible server, `file:///path` for a shared
//! folder), through the `object_store` crate. Keys are the same content hashes as the
//! local index's, so a remote hit is exact.
//!
//! Layout under the prefix: `v1/objects/ab/cdef…` (bytes named by their blake3) and
//! `v1/records/<key>` (a [`RemoteRecord`]: the job record and the key's components).
//! Objects are immutable; a record is written only after every object it names is there
//! (see [`transfer`]), so a reader never sees a record whose objects are missing, and it
//! is written with a create-only put where the store has one (else the last of two
//! writers wins; both entries are valid).
//!
//! Everything read is checked before use: a record must name its key and the job's
//! declared outs, every object's blake3 and size must match before it enters the local
//! store. Network trouble never fails a run: object_store retries with backoff, then the
//! lookup counts as failed and the job runs locally; after [`BREAKER`] failures in a row
//! the run stops asking.
//!
//! The remote has its own small tokio runtime: callers are the scheduler's probe threads
//! and the commands, which block on it (from inside the scheduler's runtime too).

pub mod config;
pub mod gc;
mod local;
mod parts;
pub mod transfer;

pub use config::{RemoteConfig, RemoteMode};

use hangar_util::text::redact_credentials;
use object_store::path::Path as StorePath;
use object_store::ObjectStore;
use serde::{Deserialize, Serialize};
use std::collections::HashSet;
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

/// Failures in a row after which a run stops asking the remote.
pub(crate) const BREAKER: u32 = 3;

#[derive(Debug, thiserror::Error)]
pub enum RemoteError {
    #[error("remote `{url}`: {message}")]
    Config { url: String, message: String, help: String },
    #[error("remote `{url}` refused the credentials: {message}")]
    Auth { url: String, message: String },
    #[error("remote `{url}` cannot be reached: {message}")]
    Unreachable { url: String, message: String },
    #[error("remote `{url}`: {message}")]
    Other { url: String, message: String },
}

impl hangar_util::hint::Hint for RemoteError {
    fn hint(&self) -> Option<String> {
        match self {
            RemoteError::Config { help, .. } => Some(help.clone()),
            RemoteError::Auth { .. } => {
                Some("check AWS_ACCESS_KEY_ID / AWS_SECRET_ACCESS_KEY (or AWS_PROFILE) for this remote".into())
            }
            _ => None,
        }
    }
}

impl RemoteError {
    /// Whether it is the remote's fault (network, server, credentials) rather than ours.
    pub fn is_network(&self) -> bool {
        matches!(self, RemoteError::Unreachable { .. } | RemoteError::Auth { .. })
    }
}

/// What a remote did during one run or command; `--json` prints it.
#[derive(Debug, Default, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default)]
pub struct RemoteSummary {
    pub url: String,
    pub mode: RemoteMode,
    /// Records asked for (jobs the local cache lacked).
    pub lookups: u64,
    pub hits: u64,
    /// Lookups that failed (network, server, credentials), and those skipped after
    /// [`BREAKER`] failures in a row.
    pub lookups_failed: u64,
    /// Jobs whose outputs were downloaded and placed.
    pub pulled_jobs: u64,
    pub pulled_objects: u64,
    pub pulled_bytes: u64,
    /// Remote records or objects found damaged (skipped; the job ran here).
    pub corrupt: u64,
    pub pushed_jobs: u64,
    pub pushed_objects: u64,
    pub pushed_bytes: u64,
    pub push_failed: u64,
    /// The first failure, for the warning line.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub first_error: Option<String>,
}

impl RemoteSummary {
    /// The summary line's words, or nothing when the remote was not needed.
    pub fn describe(&self) -> Option<String> {
        let mut parts = Vec::new();
        if self.pulled_jobs > 0 {
            parts.push(format!("{} pulled ({})", self.pulled_jobs, human_bytes(self.pulled_bytes)));
        }
        if self.pushed_jobs > 0 {
            parts.push(format!("{} pushed ({})", self.pushed_jobs, human_bytes(self.pushed_bytes)));
        }
        if self.lookups_failed > 0 {
            parts.push(format!("{} lookup(s) failed", self.lookups_failed));
        }
        if self.push_failed > 0 {
            parts.push(format!("{} push(es) failed", self.push_failed));
        }
        if self.corrupt > 0 {
            parts.push(format!("{} damaged remote entr(ies) skipped", self.corrupt));
        }
        (!parts.is_empty()).then(|| format!("remote {}: {}", self.url, parts.join(", ")))
    }
}

pub use hangar_util::bytes::human as human_bytes;

#[derive(Default)]
pub(crate) struct Counters {
    pub lookups: AtomicU64,
    pub hits: AtomicU64,
    pub lookups_failed: AtomicU64,
    pub pulled_jobs: AtomicU64,
    pub pulled_objects: AtomicU64,
    pub pulled_bytes: AtomicU64,
    pub corrupt: AtomicU64,
    pub pushed_jobs: AtomicU64,
    pub pushed_objects: AtomicU64,
    pub pushed_bytes: AtomicU64,
    pub push_failed: AtomicU64,
}

/// Where things live under the remote's prefix.
#[derive(Clone)]
pub(crate) struct Layout {
    prefix: String,
}

impl Layout {
    fn path(&self, rel: &str) -> StorePath {
        if self.prefix.is_empty() {
            StorePath::from(rel)
        } else {
            StorePath::from(format!("{}/{rel}", self.prefix))
        }
    }

    pub fn records(&self) -> StorePath {
        self.path("v1/records")
    }

    pub fn objects(&self) -> StorePath {
        self.path("v1/objects")
    }

    pub fn record(&self, key: &str) -> StorePath {
        self.path(&format!("v1/records/{key}"))
    }

    pub fn object(&self, hash: &str) -> StorePath {
        let cut = 2.min(hash.len());
        self.path(&format!("v1/objects/{}/{}", &hash[..cut], &hash[cut..]))
    }
}

/// What a run's threads and background pushes share.
pub(crate) struct Shared {
    pub url: String,
    pub store: Arc<dyn ObjectStore>,
    /// A `file://` remote's folder: what is read there must be a regular file (a FIFO
    /// would block the reader for ever, a link could read anything).
    pub local_root: Option<std::path::PathBuf>,
    pub layout: Layout,
    pub counters: Counters,
    /// Network failures in a row (lookups and pushes alike); at [`BREAKER`] the remote is
    /// no longer asked.
    failures_in_a_row: AtomicU32,
    first_error: Mutex<Option<String>>,
    /// Objects found damaged on the remote: a push uploads these even though they exist.
    bad_objects: Mutex<HashSet<String>>,
    /// Warnings not yet shown (the scheduler prints them between batches).
    warnings: Mutex<Vec<String>>,
    /// Keys whose push (objects, then record) completed, not yet taken by the caller.
    pub(crate) pushed: Mutex<Vec<String>>,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl Shared {
    pub fn available(&self) -> bool {
        self.failures_in_a_row.load(Ordering::Relaxed) < BREAKER
    }

    pub fn succeeded(&self) {
        self.failures_in_a_row.store(0, Ordering::Relaxed);
    }

    /// Notes a network failure; the first one, and the one that trips the breaker, become
    /// warnings.
    pub fn failed(&self, e: &RemoteError) {
        let n = self.failures_in_a_row.fetch_add(1, Ordering::Relaxed) + 1;
        let mut first = lock(&self.first_error);
        if first.is_none() {
            *first = Some(e.to_string());
            drop(first);
            self.warn(format!("hangar: {e}; going on without it"));
        }
        if n == BREAKER {
            self.warn(format!("hangar: remote `{}` failed {BREAKER} times in a row; not asking it again", self.url));
        }
    }

    pub fn warn(&self, w: String) {
        lock(&self.warnings).push(redact_credentials(&w).into_owned());
    }

    pub fn mark_bad_object(&self, hash: &str) {
        lock(&self.bad_objects).insert(hash.to_string());
    }

    pub fn is_bad_object(&self, hash: &str) -> bool {
        lock(&self.bad_objects).contains(hash)
    }

    /// Maps an object_store failure onto what the caller does with it.
    pub fn classify(&self, e: &object_store::Error) -> RemoteError {
        let url = self.url.clone();
        let message = redact_credentials(&error_chain(e)).into_owned();
        let auth =
            matches!(e, object_store::Error::Unauthenticated { .. } | object_store::Error::PermissionDenied { .. })
                || {
                    let lower = message.to_ascii_lowercase();
                    [
                        "status 403",
                        "status 401",
                        "403 forbidden",
                        "signaturedoesnotmatch",
                        "accessdenied",
                        "invalidaccesskeyid",
                    ]
                    .iter()
                    .any(|w| lower.contains(w))
                };
        if auth {
            RemoteError::Auth { url, message }
        } else {
            RemoteError::Unreachable { url, message }
        }
    }
}

/// One configured remote, open for a run or a command.
pub struct Remote {
    pub mode: RemoteMode,
    pub(crate) shared: Arc<Shared>,
    rt: Option<tokio::runtime::Runtime>,
    /// Background pushes of this run (see [`Remote::push_later`]).
    pushes: Mutex<Vec<tokio::task::JoinHandle<()>>>,
}

impl Drop for Remote {
    fn drop(&mut self) {
        // Dropping a runtime blocks, which tokio refuses inside another runtime.
        if let Some(rt) = self.rt.take() {
            rt.shutdown_background();
        }
    }
}

impl Remote {
    /// Opens the remote `cfg` names (nothing is sent yet).
    pub fn open(cfg: &RemoteConfig) -> Result<Remote, RemoteError> {
        let (store, prefix, local_root) = config::build_store(&cfg.url)?;
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .thread_name("hangar-remote")
            .enable_all()
            .build()
            .map_err(|e| RemoteError::Other {
                url: redact_credentials(&cfg.url).into_owned(),
                message: format!("cannot start a runtime: {e}"),
            })?;
        Ok(Remote {
            mode: cfg.mode,
            shared: Arc::new(Shared {
                url: redact_credentials(&cfg.url).into_owned(),
                store,
                local_root,
                layout: Layout { prefix },
                counters: Counters::default(),
                failures_in_a_row: AtomicU32::new(0),
                first_error: Mutex::new(None),
                bad_objects: Mutex::new(HashSet::new()),
                warnings: Mutex::new(Vec::new()),
                pushed: Mutex::new(Vec::new()),
            }),
            rt: Some(rt),
            pushes: Mutex::new(Vec::new()),
        })
    }

    /// The remote's URL, as configured, with any password in it replaced by `***` (it is
    /// printed and stored in run records).
    pub fn url(&self) -> &str {
        &self.shared.url
    }

    pub fn reads(&self) -> bool {
        self.mode != RemoteMode::Off
    }

    pub fn writes(&self) -> bool {
        self.mode == RemoteMode::Write
    }

    /// Runs `fut` on the remote's runtime and waits for it, from any thread.
    pub(crate) fn block<F, T>(&self, fut: F) -> Result<T, RemoteError>
    where
        F: std::future::Future<Output = T> + Send + 'static,
        T: Send + 'static,
    {
        let (tx, rx) = std::sync::mpsc::sync_channel(1);
        self.runtime().spawn(async move {
            let _ = tx.send(fut.await);
        });
        rx.recv()
            .map_err(|_| RemoteError::Other { url: self.url().to_string(), message: "a remote task panicked".into() })
    }

    pub(crate) fn spawn<F>(&self, fut: F)
    where
        F: std::future::Future<Output = ()> + Send + 'static,
    {
        let h = self.runtime().spawn(fut);
        lock(&self.pushes).push(h);
    }

    fn runtime(&self) -> &tokio::runtime::Runtime {
        self.rt.as_ref().expect("the runtime lives until drop")
    }

    /// Whether the remote is still asked (fewer than [`BREAKER`] failures in a row).
    pub fn available(&self) -> bool {
        self.shared.available()
    }

    /// Warnings since last asked.
    pub fn take_warnings(&self) -> Vec<String> {
        std::mem::take(&mut *lock(&self.shared.warnings))
    }

    /// The keys pushed since last asked (their `unpushed` marks may go).
    pub fn take_pushed(&self) -> Vec<String> {
        std::mem::take(&mut *lock(&self.shared.pushed))
    }

    /// Waits for the background pushes started so far.
    pub fn wait_pushes(&self) {
        let handles = std::mem::take(&mut *lock(&self.pushes));
        for h in handles {
            let _ = self.block(h);
        }
    }

    pub fn summary(&self) -> RemoteSummary {
        let c = &self.shared.counters;
        let l = |a: &AtomicU64| a.load(Ordering::Relaxed);
        RemoteSummary {
            url: self.url().to_string(),
            mode: self.mode,
            lookups: l(&c.lookups),
            hits: l(&c.hits),
            lookups_failed: l(&c.lookups_failed),
            pulled_jobs: l(&c.pulled_jobs),
            pulled_objects: l(&c.pulled_objects),
            pulled_bytes: l(&c.pulled_bytes),
            corrupt: l(&c.corrupt),
            pushed_jobs: l(&c.pushed_jobs),
            pushed_objects: l(&c.pushed_objects),
            pushed_bytes: l(&c.pushed_bytes),
            push_failed: l(&c.push_failed),
            first_error: lock(&self.shared.first_error).clone(),
        }
    }
}

/// An error with its sources, on one line.
fn error_chain(e: &dyn std::error::Error) -> String {
    let mut s = e.to_string();
    let mut src = e.source();
    while let Some(inner) = src {
        let t = inner.to_string();
        if !s.contains(&t) {
            s.push_str(": ");
            s.push_str(&t);
        }
        src = inner.source();
    }
    s
}
