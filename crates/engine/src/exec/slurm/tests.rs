use super::*;
use crate::exec::JobAction;
use crate::pipeline::Resources;

#[test]
fn preflight_messages_are_whole_sentences() {
    assert_eq!(
        PreflightError::NotOnPath("sbatch").to_string(),
        "`sbatch` is not on PATH: the Slurm executor needs Slurm's client commands \
         (install slurm-client, or load your cluster's slurm module)"
    );
    let e = |known: &[&str]| PreflightError::NoPartition {
        partition: "gpu".into(),
        known: known.iter().map(|s| s.to_string()).collect(),
    };
    assert_eq!(e(&[]).to_string(), "Slurm partition `gpu` does not exist");
    assert_eq!(e(&["a", "b"]).to_string(), "Slurm partition `gpu` does not exist (partitions: a, b)");
}

fn spec(resources: Resources, timeout: Option<Duration>) -> JobSpec {
    JobSpec {
        id: "work[a]".into(),
        stage: "work".into(),
        action: JobAction::Shell { script: "true".into() },
        workspace: "/ws".into(),
        staging: "/ws/cache/tmp/r/1".into(),
        outs: vec![],
        deps: Default::default(),
        env: vec![],
        log_out: "/ws/cache/logs/r/work/1.out".into(),
        log_err: "/ws/cache/logs/r/work/1.err".into(),
        timeout,
        resources,
        python_env: None,
        key: "k".into(),
    }
}

#[test]
fn states_classify() {
    assert_eq!(classify("PENDING"), SlurmState::Pending);
    assert_eq!(classify("CONFIGURING"), SlurmState::Pending);
    assert_eq!(classify("RUNNING"), SlurmState::Running);
    assert_eq!(classify("COMPLETING"), SlurmState::Running);
    for s in ["COMPLETED", "FAILED", "TIMEOUT", "CANCELLED", "NODE_FAIL", "OUT_OF_MEMORY", "PREEMPTED"] {
        assert_eq!(classify(s), SlurmState::Done(s.into()));
    }
    assert_eq!(classify("CANCELLED by 0"), SlurmState::Done("CANCELLED".into()));
    assert_eq!(classify("cancelled+"), SlurmState::Done("CANCELLED".into()));
}

#[test]
fn states_map_to_outcomes() {
    let ok = JobResult { outcome: "success".into(), exit_code: Some(0), message: String::new(), host: "n1".into() };
    let bad = JobResult { outcome: "failed".into(), exit_code: Some(3), message: "exited 3".into(), host: "n1".into() };
    let slow = JobResult { outcome: "timed_out".into(), exit_code: None, message: String::new(), host: "n".into() };
    assert_eq!(final_outcome("7", "COMPLETED", Some(&ok), false), Outcome::Success);
    assert!(matches!(final_outcome("7", "COMPLETED", None, false), Outcome::Failed { .. }));
    assert_eq!(
        final_outcome("7", "FAILED", Some(&bad), false),
        Outcome::Failed { exit_code: Some(3), message: "exited 3".into() }
    );
    assert_eq!(final_outcome("7", "FAILED", Some(&slow), false), Outcome::TimedOut);
    assert!(matches!(final_outcome("7", "FAILED", None, false), Outcome::Failed { .. }));
    assert_eq!(final_outcome("7", "TIMEOUT", None, false), Outcome::TimedOut);
    assert_eq!(final_outcome("7", "CANCELLED", None, true), Outcome::Cancelled);
    let Outcome::Failed { message, .. } = final_outcome("7", "CANCELLED", None, false) else { panic!() };
    assert!(message.contains("outside hangar"), "{message}");
    let Outcome::Failed { message, .. } = final_outcome("7", "NODE_FAIL", Some(&ok), false) else { panic!() };
    assert!(message.contains("NODE_FAIL") && message.contains('7'), "{message}");
    let Outcome::Failed { message, .. } = final_outcome("7", "OUT_OF_MEMORY", None, false) else { panic!() };
    assert!(message.contains("mem_mb"), "{message}");
    assert_eq!(final_outcome("7", "VANISHED", Some(&ok), false), Outcome::Success);
    assert!(matches!(final_outcome("7", "VANISHED", None, false), Outcome::Failed { .. }));
    assert!(matches!(final_outcome("7", "SPECIAL_EXIT", Some(&ok), false), Outcome::Failed { .. }));
}

#[test]
fn results_round_trip() {
    for o in [
        Outcome::Success,
        Outcome::TimedOut,
        Outcome::Cancelled,
        Outcome::Failed { exit_code: Some(2), message: "exited with status 2".into() },
    ] {
        let a = Attempt { outcome: o.clone(), host: "n".into(), executor_id: None };
        let r: JobResult = serde_json::from_str(&serde_json::to_string(&JobResult::from_attempt(&a)).unwrap()).unwrap();
        assert_eq!(r.outcome(), o);
    }
}

#[test]
fn sbatch_flags_map_resources() {
    let cfg = SlurmConfig::new("/bin/hangar".into());
    let a = sbatch_args(&cfg, &spec(Resources::default(), None));
    assert!(a.contains(&"--cpus-per-task=1".to_string()));
    assert!(a.contains(&"--chdir=/ws".to_string()));
    // Name, output and array are the submission's, not the job's: equal flags batch.
    assert!(!a.iter().any(|f| f.starts_with("--job-name") || f.starts_with("--output") || f.starts_with("--array")));
    assert!(!a.iter().any(|f| f.starts_with("--mem") || f.starts_with("--gres") || f.starts_with("--time")));
    assert!(!a.iter().any(|f| f.starts_with("--partition") || f.starts_with("--account")));

    let mut cfg = cfg;
    cfg.partition = Some("gpu".into());
    cfg.account = Some("lab".into());
    cfg.extra = vec!["--qos=high".into(), "--exclusive".into()];
    let r = Resources { cpus: 8, mem_mb: 16000, gpus: 2 };
    let a = sbatch_args(&cfg, &spec(r, Some(Duration::from_secs(90))));
    for f in [
        "--cpus-per-task=8",
        "--mem=16000M",
        "--gres=gpu:2",
        "--time=2",
        "--partition=gpu",
        "--account=lab",
        "--qos=high",
        "--exclusive",
    ] {
        assert!(a.contains(&f.to_string()), "{f} missing from {a:?}");
    }
    // Extra flags come last (they override).
    assert_eq!(a.last().unwrap(), "--exclusive");
}

#[test]
fn time_limits_round_up_to_minutes() {
    assert_eq!(time_minutes(Duration::from_millis(500)), 1);
    assert_eq!(time_minutes(Duration::from_secs(60)), 1);
    assert_eq!(time_minutes(Duration::from_secs(61)), 2);
    assert_eq!(time_minutes(Duration::from_secs(3600)), 60);
}

#[test]
fn parses_slurm_output() {
    assert_eq!(parse_job_id("1234\n").as_deref(), Some("1234"));
    assert_eq!(parse_job_id("1234;cluster\n").as_deref(), Some("1234"));
    assert_eq!(parse_job_id("Submitted batch job 12"), None);
    assert_eq!(parse_job_id(""), None);
    let m = parse_states("12|RUNNING|n1\n13|PENDING|\n14|CANCELLED by 0|n2\n14.batch|CANCELLED|n2\n");
    assert_eq!(m["12"], ("RUNNING".into(), "n1".into()));
    assert_eq!(m["13"].0, "PENDING");
    assert_eq!(classify(&m["14"].0), SlurmState::Done("CANCELLED".into()));
    assert_eq!(m.len(), 3);
}

#[test]
fn batch_script_quotes_paths() {
    let s = batch_script(Path::new("/opt/my hangar/hangar"), Path::new("/c/submissions/t 1.json"));
    assert!(s.starts_with("#!/bin/sh\n"));
    assert!(s.contains("exec '/opt/my hangar/hangar' exec-job --submission '/c/submissions/t 1.json'"), "{s}");
    // A cache path is data, never a command substitution.
    let s = batch_script(Path::new("/h"), Path::new("/w/$(touch PWNED)/t.json"));
    assert!(s.contains("--submission '/w/$(touch PWNED)/t.json'"), "{s}");
}

#[test]
fn reads_max_array_size() {
    let conf = "MaxArraySize            = 1001\nMaxJobCount             = 50000\n";
    assert_eq!(max_array_size(conf), Some(1001));
    assert_eq!(max_array_size("MaxJobCount = 3\n"), None);
}
