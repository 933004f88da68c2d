//! Freshness and its explanations: whether a cached job's outputs are still in the
//! workspace (or can be restored from the object store), and why a job would run, told
//! component by component against the last key recorded for it.

use super::keys::KeyComponent;
use super::plan::dep_covers;
use crate::cache::memo::MemoJob;
use crate::cache::objects::CorruptObject;
use crate::cache::publish::Publisher;
use crate::cache::{Cache, JobRecord, LatestEntry, OutputFile};
use crate::fingerprint::{walk_files, Hash, StatEntry};
use crate::remote::transfer::{Pull, RemoteRecord};
use crate::remote::Remote;
use std::collections::{BTreeMap, HashSet};
use std::path::Path;
use std::sync::Arc;

/// What a job whose key is known needs, once acted on ([`bring_back`]).
pub enum Freshness {
    /// Its outputs are in place: nothing to do.
    Cached(Arc<Vec<OutputFile>>),
    /// Dry run: these outputs are missing or changed, and could be restored.
    Restorable(JobRecord, Vec<String>),
    /// These outputs were missing or changed and are back.
    Restored(JobRecord, Vec<String>),
    /// Dry run: the local cache lacks it, the remote has it.
    Pullable(JobRecord),
    /// The local cache lacked it: pulled from the remote, outputs placed.
    Pulled(JobRecord),
    /// It must run; with why restoring it failed, when that was tried.
    Stale(Option<String>),
}

/// What the caches hold for a job's key, read without writing anything ([`lookup`]).
pub enum Found {
    /// Its outputs are in place: nothing to do.
    Cached(Arc<Vec<OutputFile>>),
    /// These outputs are missing or changed; the store has every object to put them back.
    Restorable(Box<JobRecord>, Vec<String>),
    /// The local cache lacks it (or its objects); the remote has this entry.
    OnRemote(Box<RemoteRecord>),
    /// It must run; with why the caches could not supply it, when there is a why.
    Stale(Option<String>),
}

impl Found {
    /// Whether [`bring_back`] writes for it outside a dry run (places files, downloads).
    pub fn needs_writes(&self) -> bool {
        matches!(self, Found::Restorable(..) | Found::OnRemote(_))
    }
}

/// Where a job's outputs may come back from the remote (its record was checked against
/// the job's outs when looked up).
pub struct RemoteLookup<'r> {
    pub remote: &'r Remote,
    /// Where pulled objects are downloaded before they enter the store.
    pub tmp: &'r Path,
}

/// Looks `key` up in the index, then, when the local cache cannot supply it, on
/// `remote`: reads only (the remote's record, not its objects).
pub fn lookup(
    cache: &Cache,
    ws: &Path,
    key: &str,
    outs: &[String],
    remote: Option<&Remote>,
) -> Result<Found, sled::Error> {
    // A record that declares other outs than the job (a hand-made or damaged entry: the
    // outs are part of the key) never places anything.
    let local = cache.job(key)?.filter(|rec| rec.outs == outs && rec.check_outputs().is_ok());
    let state = local.as_ref().map(|rec| outputs_state(cache, ws, &rec.outs, &rec.outputs, &[]));
    Ok(match (local, state) {
        (Some(rec), Some(OutputsState::Present)) => Found::Cached(Arc::new(rec.outputs)),
        (Some(rec), Some(OutputsState::Restorable(missing))) => Found::Restorable(Box::new(rec), missing),
        // Not here, or its objects are gone: the remote may have it.
        _ => match remote.map(|r| r.lookup(key, Some(outs))) {
            Some(Pull::Found(e)) => Found::OnRemote(e),
            Some(Pull::Damaged(why)) => Found::Stale(Some(why)),
            Some(Pull::Miss | Pull::Failed) | None => Found::Stale(None),
        },
    })
}

/// What `found` becomes once acted on: outside a dry run, missing outputs restored from
/// the store and a remote entry's objects pulled, journalled and placed; a dry run says
/// what it would do and writes nothing.
pub fn bring_back(
    publisher: &Publisher,
    key: &str,
    found: Found,
    dry_run: bool,
    remote: Option<&RemoteLookup>,
) -> Freshness {
    match found {
        Found::Cached(outputs) => Freshness::Cached(outputs),
        Found::Stale(why) => Freshness::Stale(why),
        Found::Restorable(rec, missing) if dry_run => Freshness::Restorable(*rec, missing),
        Found::Restorable(rec, missing) => match publisher.place(&outs_to_restore(&rec, &missing), &rec.outputs) {
            Ok(()) => Freshness::Restored(*rec, missing),
            Err(e) => Freshness::Stale(Some(match CorruptObject::of(&e) {
                Some(c) => format!("its cached object {} is corrupt (dropped)", c.hash),
                None => format!("cannot restore it: {e}"),
            })),
        },
        Found::OnRemote(entry) if dry_run => Freshness::Pullable(entry.record),
        Found::OnRemote(entry) => match remote {
            Some(r) => from_remote(publisher, key, entry, r),
            None => Freshness::Stale(None),
        },
    }
}

/// The memo's answer for a job whose key is `key`, declaring `outs`: cached when the
/// last clean run left it with that key and its outputs are all in place (read through the
/// memo's stat entries); `None` sends the job to [`lookup`].
pub fn from_memo(cache: &Cache, ws: &Path, memo: &MemoJob, key: &str, outs: &[String]) -> Option<Found> {
    (memo.key == key && outputs_state(cache, ws, outs, &memo.outputs, &memo.stats) == OutputsState::Present)
        .then(|| Found::Cached(memo.outputs.clone()))
}

/// A remote entry's objects pulled into the store, its record journalled, its outputs
/// placed.
fn from_remote(publisher: &Publisher, key: &str, entry: Box<RemoteRecord>, r: &RemoteLookup) -> Freshness {
    let rec = match r.remote.fetch(&publisher.objects, r.tmp, entry) {
        Pull::Found(e) => e.record,
        Pull::Damaged(why) => return Freshness::Stale(Some(why)),
        Pull::Miss | Pull::Failed => return Freshness::Stale(None),
    };
    // Journalled before the outputs are placed, like a job that ran here.
    let _ = publisher.journal.append_job(key, &rec, None, false);
    match publisher.place(&rec.outs, &rec.outputs) {
        Ok(()) => Freshness::Pulled(rec),
        Err(e) => Freshness::Stale(Some(format!("cannot place what the remote had: {e}"))),
    }
}

/// The workspace side of a cached job.
#[derive(Debug, PartialEq)]
enum OutputsState {
    /// Every output is there with its recorded bytes.
    Present,
    /// These outputs (files or directory outs) are missing or changed; the store has
    /// every object to put them back.
    Restorable(Vec<String>),
    /// Something is missing from the store too: the job must run.
    ObjectsMissing,
}

fn outputs_state(
    cache: &Cache,
    ws: &Path,
    outs: &[String],
    outputs: &[OutputFile],
    known: &[(String, StatEntry)],
) -> OutputsState {
    let fp = &cache.fingerprints;
    let mut bad = Vec::new();
    for o in outputs {
        let ok =
            fp.file_knowing(known, &o.path, &crate::near::path(ws, &o.path)).map(|h| h == o.hash()).unwrap_or(false);
        if !ok {
            bad.push(o.path.clone());
        }
    }
    // A directory out must hold exactly its recorded files.
    for out in outs.iter().filter(|o| o.ends_with('/')) {
        let base = out.trim_end_matches('/');
        let listed: HashSet<String> =
            walk_files(&ws.join(base)).unwrap_or_default().into_iter().map(|f| format!("{base}/{f}")).collect();
        let recorded: HashSet<&str> =
            outputs.iter().filter(|o| dep_covers(base, &o.path)).map(|o| o.path.as_str()).collect();
        if listed.len() != recorded.len() || !listed.iter().all(|f| recorded.contains(f.as_str())) {
            bad.push(out.clone());
        }
    }
    if bad.is_empty() {
        return OutputsState::Present;
    }
    if outputs.iter().all(|o| cache.objects.contains(&o.hash())) {
        OutputsState::Restorable(bad)
    } else {
        OutputsState::ObjectsMissing
    }
}

/// The declared outs to place again for the missing or changed paths `bad`.
fn outs_to_restore(rec: &JobRecord, bad: &[String]) -> Vec<String> {
    rec.outs.iter().filter(|o| bad.iter().any(|b| dep_covers(o, b) || b == *o)).cloned().collect()
}

/// Why a job with `key` and `components` would run, given the entry recorded for it last.
pub fn explain(prev: Option<&LatestEntry>, key: Option<&str>, components: &[(KeyComponent, Hash)]) -> Vec<String> {
    let Some(prev) = prev else { return vec!["never run".into()] };
    if Some(prev.key.as_str()) == key {
        return vec!["its outputs are no longer in the cache".into()];
    }
    explain_change(&prev.components, &super::keys::stored(components))
}

/// What changed between two keys' stored components (name, hash): each component changed,
/// added or removed, in name order; "the key derivation changed" when none did.
pub fn explain_change(old: &[(String, String)], new: &[(String, String)]) -> Vec<String> {
    let old: BTreeMap<&str, &str> = old.iter().map(|(a, b)| (a.as_str(), b.as_str())).collect();
    let new: BTreeMap<&str, &str> = new.iter().map(|(a, b)| (a.as_str(), b.as_str())).collect();
    let mut reasons = Vec::new();
    for (name, h) in &new {
        match old.get(name) {
            Some(o) if o == h => {}
            Some(_) => reasons.push(format!("{} changed", KeyComponent::parse(name).describe())),
            None => reasons.push(format!("{} added", KeyComponent::parse(name).describe())),
        }
    }
    for name in old.keys() {
        if !new.contains_key(name) {
            reasons.push(format!("{} removed", KeyComponent::parse(name).describe()));
        }
    }
    if reasons.is_empty() {
        reasons.push("the key derivation changed".into());
    }
    reasons
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fingerprint::hash_bytes;

    #[test]
    fn reasons_name_what_changed_was_added_or_removed() {
        let a = (KeyComponent::Input { path: "a.txt".into() }, hash_bytes(b"a"));
        let cmd = (KeyComponent::Cmd, hash_bytes(b"echo"));
        let prev = LatestEntry {
            key: "old".into(),
            components: vec![
                ("input:a.txt".into(), hash_bytes(b"A").to_hex().to_string()),
                ("param:gone".into(), hash_bytes(b"1").to_hex().to_string()),
            ],
        };
        assert_eq!(explain(None, Some("k"), &[]), ["never run"]);
        assert_eq!(explain(Some(&prev), Some("old"), &[]), ["its outputs are no longer in the cache"]);
        assert_eq!(
            explain(Some(&prev), Some("new"), &[a.clone(), cmd]),
            ["the command added", "input `a.txt` changed", "param `gone` removed"]
        );
        let same = LatestEntry { key: "old".into(), components: super::super::keys::stored(std::slice::from_ref(&a)) };
        assert_eq!(explain(Some(&same), Some("new"), &[a]), ["the key derivation changed"]);
    }
}
