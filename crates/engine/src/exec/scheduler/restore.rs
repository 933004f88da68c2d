//! Putting back what the probes found ([`super::probe`]): outside a dry run, outputs
//! missing from the workspace restored from the object store and the remote's entries
//! pulled and placed; the one place deciding ready jobs writes. A batch's writes run on
//! the probes' threads when there are enough of them to pay.

use super::probe::{in_chunks, threads_for, Probe, Read};
use super::status::{self, Found, Freshness, RemoteLookup};
use crate::cache::publish::Publisher;
use crate::remote::Remote;
use std::path::Path;

/// What putting back writes with; shared by the threads.
pub struct Restorer<'s> {
    pub publisher: &'s Publisher,
    pub dry_run: bool,
    pub remote: Option<&'s Remote>,
    /// Where pulled objects land before they enter the store.
    pub pull_tmp: &'s Path,
}

/// One job's freshness once acted on; `None` when nothing was looked up (forced, or not
/// keyed), an error when its lookup could not read the index.
pub type Settled = Option<Result<Freshness, sled::Error>>;

impl Restorer<'_> {
    /// What each probe's finding comes to, in order (each finding taken out of its probe).
    pub fn bring_back_all(&self, probes: &mut [Probe]) -> Vec<Settled> {
        let found: Vec<_> = probes
            .iter_mut()
            .map(|p| match &mut p.read {
                Read::Keyed(k) => k.found.take(),
                _ => None,
            })
            .collect();
        let writes = found.iter().filter(|f| matches!(f, Some(Ok(f)) if f.needs_writes())).count();
        let items: Vec<(&str, Option<Result<Found, sled::Error>>)> =
            probes.iter().zip(found).map(|(p, f)| (key_of(p), f)).collect();
        let (threads, from) = threads_for(self.remote.is_some());
        // A dry run writes nothing, and a few writes do not pay for threads.
        let threads = if self.dry_run || writes < from { 1 } else { threads };
        in_chunks(items, threads, from, |chunk| {
            chunk.into_iter().map(|(key, f)| f.map(|f| f.map(|f| self.bring_back(key, f)))).collect()
        })
    }

    fn bring_back(&self, key: &str, found: Found) -> Freshness {
        let remote = self.remote.map(|remote| RemoteLookup { remote, tmp: self.pull_tmp });
        status::bring_back(self.publisher, key, found, self.dry_run, remote.as_ref())
    }
}

/// The key a probe derived ("" when it derived none: then nothing was found either).
fn key_of(p: &Probe) -> &str {
    match &p.read {
        Read::Keyed(k) => &k.key,
        _ => "",
    }
}
