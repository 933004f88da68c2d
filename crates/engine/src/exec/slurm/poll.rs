//! Status: one poller per executor, one `squeue` call a poll for every array in flight, ids
//! `squeue` no longer knows asked of `sacct`, and after a few misses resolved from the
//! task's result file; a controller that stops answering fails every job in flight.

use super::*;

/// Registers a waiter for task `id` (starting the poller if none runs).
pub(super) fn wait_for(
    state: &Arc<Mutex<State>>,
    st: &mut State,
    id: &str,
    every: Duration,
) -> oneshot::Receiver<Ended> {
    let (tx, rx) = oneshot::channel();
    st.waiting.insert(id.to_string(), Waiter { tx, node: String::new(), missing: 0 });
    if !st.poller {
        st.poller = true;
        tokio::spawn(poll(state.clone(), every));
    }
    rx
}

/// The poller: one `squeue -r` call per interval for every array in flight; ends when
/// nothing is.
pub(super) async fn poll(state: Arc<Mutex<State>>, every: Duration) {
    let mut errors = 0u32;
    loop {
        tokio::time::sleep(every).await;
        let ids: Vec<String> = {
            let mut st = state.lock().unwrap();
            if st.waiting.is_empty() {
                st.poller = false;
                return;
            }
            st.waiting.keys().cloned().collect()
        };
        let mut seen = HashMap::new();
        let mut error = None;
        for chunk in accounting::distinct_bases(&ids).chunks(IDS_PER_CALL) {
            match slurm_cmd("squeue", &squeue_args(chunk)).await {
                Ok((true, out, _)) => seen.extend(parse_states(&out)),
                // Every id unknown (purged): squeue says so and fails.
                Ok((false, _, err)) if err.contains("Invalid job id") => {}
                Ok((false, _, err)) => error = Some(format!("squeue keeps failing: {}", err.trim())),
                Err(e) => error = Some(e),
            }
        }
        if let Some(e) = error {
            errors += 1;
            if errors >= FAILED_POLLS {
                fail_all(&state, &e);
            }
            continue;
        }
        errors = 0;
        let missing: Vec<&String> = ids.iter().filter(|id| !seen.contains_key(*id)).collect();
        let mut from_sacct = HashMap::new();
        for chunk in missing.chunks(IDS_PER_CALL) {
            let args = vec![
                "-n".to_string(),
                "-P".into(),
                "-X".into(),
                "-o".into(),
                "JobID,State,NodeList".into(),
                format!("--jobs={}", chunk.iter().map(|s| s.as_str()).collect::<Vec<_>>().join(",")),
            ];
            if let Ok((true, out, _)) = slurm_cmd("sacct", &args).await {
                from_sacct.extend(parse_states(&out));
            }
        }
        let mut st = state.lock().unwrap();
        for id in &ids {
            let Some(w) = st.waiting.get_mut(id) else { continue };
            let ended = match seen.get(id).or_else(|| from_sacct.get(id)) {
                Some((s, node)) => {
                    if !node.is_empty() && node != "(null)" && node != "None assigned" {
                        w.node = node.clone();
                    }
                    match classify(s) {
                        SlurmState::Done(s) => Some(s),
                        _ => None,
                    }
                }
                None => {
                    w.missing += 1;
                    (w.missing >= MISSING_POLLS).then(|| "VANISHED".to_string())
                }
            };
            if let Some(s) = ended {
                let w = st.waiting.remove(id).expect("present");
                let _ = w.tx.send(Ended { state: s, node: w.node });
            }
        }
    }
}

pub(super) fn fail_all(state: &Mutex<State>, why: &str) {
    let mut st = state.lock().unwrap();
    for (_, w) in st.waiting.drain() {
        let _ = w.tx.send(Ended { state: format!("UNKNOWN ({why})"), node: w.node });
    }
}
