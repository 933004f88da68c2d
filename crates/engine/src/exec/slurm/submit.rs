//! Submission: jobs handed over together are collected for a short window, grouped by
//! their `sbatch` flags and submitted as job arrays (one `sbatch` at a time), each written
//! to the ledger before `sbatch` runs and again with the id it got.

use super::*;

/// Collects the jobs handed over within a short window (longer while more keep coming),
/// then submits them as arrays; ends when the queue stays empty.
pub(super) async fn submitter(cfg: Arc<SlurmConfig>, state: Arc<Mutex<State>>, ledger: Ledger) {
    loop {
        let started = std::time::Instant::now();
        tokio::time::sleep(cfg.batch_window).await;
        let mut seen = state.lock().unwrap().queue.len();
        while started.elapsed() < MAX_BATCH_WAIT {
            tokio::time::sleep(cfg.batch_window / 2).await;
            let now = state.lock().unwrap().queue.len();
            if now == seen {
                break;
            }
            seen = now;
        }
        let (batch, cancelled) = {
            let mut st = state.lock().unwrap();
            if st.queue.is_empty() {
                st.submitter = false;
                return;
            }
            (std::mem::take(&mut st.queue), st.cancelled)
        };
        if cancelled {
            for r in batch {
                let _ = r.tx.send(Err(attempt(Outcome::Cancelled, "slurm".into(), None)));
            }
            continue;
        }
        // Jobs with the same flags form one array, in the order they came.
        let mut groups: Vec<(Vec<String>, Vec<Request>)> = vec![];
        for r in batch {
            let flags = sbatch_args(&cfg, &r.spec);
            match groups.iter_mut().find(|(f, g)| *f == flags && g[0].spec.stage == r.spec.stage) {
                Some((_, g)) => g.push(r),
                None => groups.push((flags, vec![r])),
            }
        }
        let chunk = if cfg.arrays && cfg.max_array_size > 0 { cfg.max_array_size as usize } else { 1 };
        for (flags, reqs) in groups {
            let mut reqs = reqs.into_iter().peekable();
            while reqs.peek().is_some() {
                let part: Vec<Request> = reqs.by_ref().take(chunk).collect();
                submit(&cfg, &state, &ledger, &flags, part).await;
            }
        }
    }
}

pub(super) fn now_ms() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_millis() as u64).unwrap_or(0)
}

/// One `sbatch` for `reqs` (an array unless arrays are off): recorded in the ledger
/// before and after, then every job is told its task id.
pub(super) async fn submit(
    cfg: &SlurmConfig,
    state: &Arc<Mutex<State>>,
    ledger: &Ledger,
    flags: &[String],
    reqs: Vec<Request>,
) {
    // A cluster with MaxArraySize=0 has arrays switched off.
    let array = cfg.arrays && cfg.max_array_size > 0;
    let token = {
        let mut st = state.lock().unwrap();
        st.seq += 1;
        format!("{}-{}-{}", now_ms(), std::process::id(), st.seq)
    };
    let first = &reqs[0].spec;
    // Looked up with `--name`, which splits at commas: only the stage's safe characters.
    let stage: String =
        first.stage.chars().map(|c| if c.is_ascii_alphanumeric() || "_-.".contains(c) { c } else { '_' }).collect();
    let job_name = format!("hangar:{stage}#{token}");
    let log_dir = first.log_err.parent().map(Path::to_path_buf).unwrap_or_default();
    let tasks = match write_tasks(&reqs, &token, &log_dir, array) {
        Ok(tasks) => tasks,
        Err(why) => return fail_all(reqs, why),
    };
    let mut sub = Submission {
        token: token.clone(),
        job_name: job_name.clone(),
        cluster_id: None,
        array,
        submitted_ms: now_ms(),
        tasks,
    };
    let ledger_file = match ledger.record(&sub) {
        Ok(p) => p,
        Err(e) => {
            return fail_all(
                reqs,
                format!("cannot record the Slurm submission in {}: {e}", ledger.path_of(&token).display()),
            )
        }
    };
    let script = script_path(ledger, &token);
    if let Err(e) = std::fs::write(&script, batch_script(&cfg.hangar, &ledger_file)) {
        ledger.remove(&token);
        return fail_all(reqs, format!("cannot write the batch script {}: {e}", script.display()));
    }
    let args = sbatch_argv(cfg, flags, &sub, &log_dir, &script);
    if state.lock().unwrap().cancelled {
        return withdraw(ledger, &token, &script, reqs);
    }
    let id = match sbatch(state, &args).await {
        Ok(id) => id,
        Err(why) => {
            ledger.remove(&token);
            let _ = std::fs::remove_file(&script);
            return fail_all(reqs, why);
        }
    };
    sub.cluster_id = Some(id.clone());
    if let Err(e) = ledger.record(&sub) {
        // The first record stands: a later run finds the id by the job name.
        hangar_util::errln!("hangar: cannot record Slurm job {id} in {}: {e}", ledger_file.display());
    }
    hand_over(cfg, state, ledger, sub, &id, reqs);
}

/// Fails every job of a submission that never reached the cluster, with the same reason.
fn fail_all(reqs: Vec<Request>, why: String) {
    for r in reqs {
        let _ = r.tx.send(Err(attempt(failed(why.clone()), "slurm".into(), None)));
    }
}

/// The run was cancelled before `sbatch`: the submission's ledger entry and script are
/// removed and every job is told it was cancelled.
fn withdraw(ledger: &Ledger, token: &str, script: &Path, reqs: Vec<Request>) {
    ledger.remove(token);
    let _ = std::fs::remove_file(script);
    for r in reqs {
        let _ = r.tx.send(Err(attempt(Outcome::Cancelled, "slurm".into(), None)));
    }
}

/// Writes each job's spec file into its staging (what the node reads) and lists the
/// tasks for the ledger; the first file that cannot be written fails the submission.
fn write_tasks(reqs: &[Request], token: &str, log_dir: &Path, array: bool) -> Result<Vec<SubmittedTask>, String> {
    let mut tasks = Vec::with_capacity(reqs.len());
    for (i, r) in reqs.iter().enumerate() {
        let spec_file = r.spec.staging.join(SPEC_FILE);
        let written = serde_json::to_vec_pretty(&r.spec)
            .map_err(std::io::Error::other)
            .and_then(|json| std::fs::write(&spec_file, json));
        if let Err(e) = written {
            return Err(format!("cannot write the job spec {}: {e}", spec_file.display()));
        }
        let log = if array { log_dir.join(format!("{token}_{i}.slurm")) } else { slurm_log(&r.spec) };
        tasks.push(SubmittedTask {
            job: r.spec.id.clone(),
            stage: r.spec.stage.clone(),
            key: r.spec.key.clone(),
            staging: r.spec.staging.clone(),
            spec: spec_file,
            log,
        });
    }
    Ok(tasks)
}

/// `sbatch`'s command line for `sub`: its name, where its logs go (one per array task),
/// the array's range and limit, the group's flags, then the batch script.
fn sbatch_argv(cfg: &SlurmConfig, flags: &[String], sub: &Submission, log_dir: &Path, script: &Path) -> Vec<String> {
    let (token, job_name) = (&sub.token, &sub.job_name);
    let mut args = vec!["--parsable".to_string(), format!("--job-name={job_name}")];
    if sub.array {
        args.push(format!("--output={}", log_dir.join(format!("{token}_%a.slurm")).display()));
        let limit = cfg.array_limit.map(|n| format!("%{n}")).unwrap_or_default();
        args.push(format!("--array=0-{}{limit}", sub.tasks.len() - 1));
    } else {
        args.push(format!("--output={}", sub.tasks[0].log.display()));
    }
    args.extend(flags.iter().cloned());
    args.push(script.to_string_lossy().into_owned());
    args
}

/// Runs `sbatch` (counted whatever its outcome) and returns the cluster's job id, or
/// why there is none: sbatch's non-empty stderr lines, else its stdout.
async fn sbatch(state: &Arc<Mutex<State>>, args: &[String]) -> Result<String, String> {
    let res = slurm_cmd("sbatch", args).await;
    state.lock().unwrap().sbatch_calls += 1;
    match res {
        Err(e) => Err(e),
        Ok((ok, stdout, stderr)) => match (ok, parse_job_id(&stdout)) {
            (true, Some(id)) => Ok(id),
            _ => {
                let why = stderr.lines().filter(|l| !l.trim().is_empty()).collect::<Vec<_>>().join("; ");
                let why = if why.is_empty() { stdout.trim().to_string() } else { why };
                Err(format!("Slurm refused the job (sbatch): {why}"))
            }
        },
    }
}

/// The submission `sub` got cluster id `id`: opens it for the poller and tells each job
/// its task id, or, when the run was cancelled meanwhile, cancels it on the cluster and
/// hands every task back as cancelled.
fn hand_over(
    cfg: &SlurmConfig,
    state: &Arc<Mutex<State>>,
    ledger: &Ledger,
    sub: Submission,
    id: &str,
    reqs: Vec<Request>,
) {
    let token = sub.token.clone();
    let mut st = state.lock().unwrap();
    let every = cfg.poll.max(MIN_POLL);
    let ids: Vec<String> = (0..reqs.len()).map(|i| sub.task_id(i).expect("the id is set")).collect();
    st.open.insert(token.clone(), Open { sub: sub.clone(), outstanding: (0..reqs.len()).collect(), inherited: false });
    if st.cancelled {
        drop(st);
        let _ = std::process::Command::new("scancel").arg(id).status();
        let mut st = state.lock().unwrap();
        for (i, r) in reqs.into_iter().enumerate() {
            st.resolve(ledger, &token, i);
            let _ = r.tx.send(Err(attempt(Outcome::Cancelled, "slurm".into(), Some(ids[i].clone()))));
        }
        return;
    }
    for (i, r) in reqs.into_iter().enumerate() {
        st.submitted.push(ids[i].clone());
        let ended = wait_for(state, &mut st, &ids[i], every);
        let log = sub.tasks[i].log.clone();
        let _ = r.tx.send(Ok(Submitted { id: ids[i].clone(), token: token.clone(), index: i, log, ended }));
    }
}
