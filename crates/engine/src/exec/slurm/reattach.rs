//! Re-attaching to a dead orchestrator's cluster jobs: a job whose key a ledger record
//! holds waits on the recorded task instead of being submitted again, and a completed
//! task's staging directory becomes this run's; `in_flight` lists such tasks for `status`.

use super::*;

/// One in-flight task of a recorded submission, as `hangar status` shows it.
#[derive(Debug, Clone, Serialize)]
pub struct InFlight {
    pub job: String,
    pub stage: String,
    pub executor_id: String,
    pub state: String,
}

/// The recorded tasks Slurm still has pending or running (a dead orchestrator's, which
/// the next run re-attaches to).
pub fn in_flight(ledger: &Ledger) -> Vec<InFlight> {
    let subs = ledger.load();
    let ids: Vec<String> = subs.iter().flat_map(|s| (0..s.tasks.len()).filter_map(move |i| s.task_id(i))).collect();
    let states = task_states(&ids).unwrap_or_default();
    let mut v = vec![];
    for s in &subs {
        for (i, t) in s.tasks.iter().enumerate() {
            let Some(id) = s.task_id(i) else { continue };
            if let Some((state, _)) = states.get(&id).filter(|(st, _)| is_active(st)) {
                v.push(InFlight { job: t.job.clone(), stage: t.stage.clone(), executor_id: id, state: state.clone() });
            }
        }
    }
    v
}

/// A job whose key a dead orchestrator's record holds: waits on that task instead of
/// submitting it again. `None`: there is none, or it did not succeed (submit afresh).
pub(super) async fn reattach(
    cfg: &SlurmConfig,
    state: &Arc<Mutex<State>>,
    ledger: &Ledger,
    spec: &JobSpec,
) -> Option<Attempt> {
    if spec.key.is_empty() {
        return None;
    }
    let (token, index, task, id) = {
        let mut st = state.lock().unwrap();
        let (token, index) = st.inherited.remove(&spec.key)?;
        let o = st.open.get(&token)?;
        let task = o.sub.tasks.get(index)?.clone();
        (token, index, task, o.sub.task_id(index))
    };
    // Only a staging directory of this cache is ever taken over (a record is data).
    if !ledger.owns_staging(&task.staging) {
        state.lock().unwrap().resolve(ledger, &token, index);
        return None;
    }
    let id = match id {
        Some(id) => Some(id),
        // Recorded, but the orchestrator died before it learnt the id: find it by name.
        None => match find_by_name(ledger, state, &token).await {
            Ok(found) => found.and_then(|()| state.lock().unwrap().open.get(&token).and_then(|o| o.sub.task_id(index))),
            // Submitting again could make two writers of one staging directory.
            Err(why) => {
                let m = format!("cannot tell whether the killed run's Slurm submission of this job exists: {why}");
                return Some(attempt(failed(m), "slurm".into(), None));
            }
        },
    };
    let Some(id) = id else {
        state.lock().unwrap().resolve(ledger, &token, index);
        return None;
    };
    let ended = {
        let mut st = state.lock().unwrap();
        if st.cancelled {
            return Some(attempt(Outcome::Cancelled, "slurm".into(), None));
        }
        wait_for(state, &mut st, &id, cfg.poll.max(MIN_POLL))
    };
    let (outcome, host) = outcome_of(state, &id, ended, &task.staging, &task.log).await;
    let adopted = match &outcome {
        Outcome::Success => adopt(&task, spec).map_err(|e| format!("cannot take over its staging directory: {e}")),
        Outcome::Cancelled => {
            state.lock().unwrap().resolve(ledger, &token, index);
            return Some(attempt(Outcome::Cancelled, host, Some(id)));
        }
        Outcome::Failed { message, .. } => Err(message.clone()),
        Outcome::TimedOut => Err("timed out".into()),
    };
    state.lock().unwrap().resolve(ledger, &token, index);
    match adopted.and_then(|()| consume_result(&spec.staging).map_err(|e| e.to_string())) {
        Ok(()) => {
            state.lock().unwrap().reattached.push(id.clone());
            Some(attempt(Outcome::Success, host, Some(id)))
        }
        Err(why) => {
            hangar_util::errln!(
                "hangar: {} (re-attached Slurm task {id}) did not succeed ({why}); submitting it again",
                spec.id
            );
            let _ = std::fs::remove_dir_all(&task.staging);
            None
        }
    }
}

/// Removes a successful task's result file, durably, before its outputs are published: if
/// this process dies while publishing, a later run finds no result in the (kept) staging
/// directory and runs the job again instead of adopting a half-moved output.
pub(super) fn consume_result(staging: &Path) -> std::io::Result<()> {
    std::fs::remove_file(staging.join(RESULT_FILE))?;
    std::fs::File::open(staging)?.sync_all()
}

/// Moves a finished inherited task's staging directory (and its logs) to this run's.
pub(super) fn adopt(task: &SubmittedTask, spec: &JobSpec) -> std::io::Result<()> {
    let old = std::fs::read(&task.spec).ok().and_then(|b| serde_json::from_slice::<JobSpec>(&b).ok());
    if let Some(old) = old {
        let _ = std::fs::copy(&old.log_out, &spec.log_out);
        let _ = std::fs::copy(&old.log_err, &spec.log_err);
    }
    std::fs::remove_dir_all(&spec.staging)?;
    std::fs::rename(&task.staging, &spec.staging)
}

/// The id of submission `token`, which was recorded but not yet given an id when its
/// orchestrator died: asked of Slurm by the job name. `Ok(None)`: never submitted.
pub(super) async fn find_by_name(ledger: &Ledger, state: &Mutex<State>, token: &str) -> Result<Option<()>, String> {
    let Some(name) = state.lock().unwrap().open.get(token).map(|o| o.sub.job_name.clone()) else {
        return Ok(None);
    };
    let found = tokio::task::spawn_blocking(move || lookup_name(&name)).await.map_err(|e| e.to_string())??;
    let Some(id) = found else { return Ok(None) };
    let mut st = state.lock().unwrap();
    let Some(o) = st.open.get_mut(token) else { return Ok(None) };
    o.sub.cluster_id = Some(id);
    if let Err(e) = ledger.record(&o.sub) {
        hangar_util::errln!("hangar: cannot update the submission record {}: {e}", ledger.path_of(token).display());
    }
    Ok(Some(()))
}
