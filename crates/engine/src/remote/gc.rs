//! `hangar gc --remote`: drop the remote's records that no listed pipeline's latest run
//! names, then the objects no kept record names. Entries younger than the grace period
//! are kept whatever they are: another machine may be pushing them right now (its objects
//! go up before its record, so an object can be unreferenced for a moment).

use super::transfer::RemoteRecord;
use super::{Remote, RemoteError};
use futures::TryStreamExt;
use object_store::{ObjectMeta, ObjectStoreExt};
use serde::Serialize;
use std::collections::HashSet;
use std::time::Duration;

#[derive(Debug, Default, Serialize)]
pub struct RemoteGc {
    pub dry_run: bool,
    pub records_kept: usize,
    pub records_removed: usize,
    pub objects_kept: usize,
    pub objects_removed: usize,
    pub bytes_freed: u64,
    /// Unreferenced entries left because they are younger than the grace period.
    pub too_young: usize,
}

impl Remote {
    /// Collects the remote's garbage (see the module doc); `keep` holds job keys.
    pub fn gc(&self, keep: &HashSet<String>, dry_run: bool, grace: Duration) -> Result<RemoteGc, RemoteError> {
        let shared = self.shared.clone();
        let (keep, cutoff) = (keep.clone(), chrono_cutoff(grace));
        self.block(async move {
            let net = |e: object_store::Error| shared.classify(&e);
            let store = shared.store.clone();
            let mut report = RemoteGc { dry_run, ..Default::default() };
            let records: Vec<ObjectMeta> =
                store.list(Some(&shared.layout.records())).try_collect().await.map_err(net)?;
            let mut referenced = HashSet::new();
            let mut doomed = Vec::new();
            for meta in records {
                let key = meta.location.filename().unwrap_or_default().to_string();
                let young = meta.last_modified > cutoff;
                if keep.contains(&key) || young {
                    report.records_kept += 1;
                    report.too_young += usize::from(young && !keep.contains(&key));
                    // A kept record's objects are live (a young one's too: it may be in use).
                    // A FIFO or link in a file:// remote is never read (it would block).
                    if super::transfer::refuse_local(&shared, &meta.location).is_some()
                        || meta.size > super::transfer::MAX_RECORD_BYTES
                    {
                        continue;
                    }
                    let bytes = store.get(&meta.location).await.map_err(net)?.bytes().await.map_err(net)?;
                    if let Ok(r) = serde_json::from_slice::<RemoteRecord>(&bytes) {
                        referenced.extend(r.record.outputs.into_iter().map(|o| o.hash));
                    }
                } else {
                    report.records_removed += 1;
                    doomed.push(meta.location);
                }
            }
            let objects: Vec<ObjectMeta> =
                store.list(Some(&shared.layout.objects())).try_collect().await.map_err(net)?;
            let mut doomed_objects = Vec::new();
            for meta in objects {
                let parts: Vec<String> = meta.location.parts().map(|p| p.as_ref().to_string()).collect();
                let n = parts.len();
                let hash = if n >= 2 { format!("{}{}", parts[n - 2], parts[n - 1]) } else { String::new() };
                if referenced.contains(&hash) {
                    report.objects_kept += 1;
                } else if meta.last_modified > cutoff {
                    report.too_young += 1;
                    report.objects_kept += 1;
                } else {
                    report.objects_removed += 1;
                    report.bytes_freed += meta.size;
                    doomed_objects.push(meta.location);
                }
            }
            if !dry_run {
                // Records first: a record never outlives its objects.
                for p in doomed.into_iter().chain(doomed_objects) {
                    match store.delete(&p).await {
                        Ok(()) | Err(object_store::Error::NotFound { .. }) => {}
                        Err(e) => return Err(net(e)),
                    }
                }
            }
            Ok(report)
        })?
    }
}

/// Now minus `grace`, in the type object_store's listings carry.
fn chrono_cutoff(grace: Duration) -> chrono::DateTime<chrono::Utc> {
    chrono::Utc::now() - chrono::Duration::from_std(grace).unwrap_or_else(|_| chrono::Duration::zero())
}
