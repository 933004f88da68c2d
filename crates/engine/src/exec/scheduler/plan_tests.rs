//! The plan's tests: readiness, parallel expansion, located dep errors.

use super::*;
use crate::exec::builtin::Registry;

fn pipeline(yaml: &str) -> Pipeline {
    crate::pipeline::parse(yaml, Path::new("p.yaml"), "p.yaml".into(), &Registry::default()).unwrap()
}

fn ids(plan: &Plan, js: impl IntoIterator<Item = JobId>) -> Vec<String> {
    js.into_iter().map(|j| plan.node(j).id.clone()).collect()
}

#[test]
fn jobs_become_ready_as_what_they_read_becomes_final() {
    let ws = tempfile::tempdir().unwrap();
    let p = pipeline(
        "inputs:\n  v: { values: [x, y] }\nstages:\n  a:\n    foreach: v\n    run: x\n    outs: [\"a/${item}.txt\"]\n  \
         b:\n    deps: [a/x.txt]\n    run: x\n    outs: [b.txt]\n  c:\n    deps: [a]\n    run: x\n    outs: [c.txt]\n",
    );
    let mut plan = Plan::new(&p, ws.path().to_path_buf(), None).unwrap();
    plan.expand().unwrap();
    assert_eq!(ids(&plan, plan.ready.clone()), ["a[x]", "a[y]"]);
    let b = JobId(2);
    assert_eq!(plan.node(b).path_deps, vec![("a/x.txt".to_string(), vec![JobId(0)])], "the producer is found");
    plan.ready.clear();
    assert!(plan.settle(JobId(0), Status::Done).is_empty());
    plan.settled(JobId(0));
    assert_eq!(ids(&plan, plan.ready.clone()), ["b"], "b reads only a[x]; c waits for the whole stage");
    plan.settle(JobId(1), Status::Failed);
    plan.settled(JobId(1));
    assert_eq!(ids(&plan, plan.ready.clone()), ["b", "c"]);
    assert_eq!(plan.upstream_problem(JobId(3)).as_deref(), Some("upstream stage `a` did not complete"));
    assert_eq!(plan.upstream_problem(b), None);
}

#[test]
fn many_jobs_made_on_several_threads_are_the_jobs_one_thread_makes() {
    let ws = tempfile::tempdir().unwrap();
    let n = PARALLEL_EXPAND_FROM + 7;
    let values: Vec<String> = (0..n).map(|i| format!("v{i}")).collect();
    let yaml = |outs: &str| {
        format!(
            "inputs:\n  v: {{ values: [{}] }}\nstages:\n  a:\n    foreach: v\n    matrix: {{ m: [1, 2] }}\n    \
             run: x\n    outs: [{outs}]\n",
            values.join(", ")
        )
    };
    let p = pipeline(&yaml("\"a/${item}-${matrix.m}.txt\""));
    let mut plan = Plan::new(&p, ws.path().to_path_buf(), None).unwrap();
    plan.expand().unwrap();
    assert_eq!(plan.nodes.len(), 2 * n);
    for (k, node) in plan.nodes.iter().enumerate() {
        let (v, m) = (&values[k / 2], k % 2 + 1);
        assert_eq!(node.id, format!("a[{v},m={m}]"));
        assert_eq!(node.outs, [format!("a/{v}-{m}.txt")]);
        assert_eq!(plan.outs_map[&node.outs[0]], JobId(k));
    }
    assert_eq!(plan.stages[0].jobs, (0..2 * n).map(JobId).collect::<Vec<_>>());
    // The first error in job order, whichever thread met it: an out produced twice
    // early in the list (found when registering), one escaping the workspace late in
    // it (found while making the jobs, on the second thread).
    let expand_err = |values: &[String]| {
        let p = pipeline(&format!(
            "inputs:\n  v: {{ values: [{}] }}\nstages:\n  a:\n    foreach: v\n    run: x\n    outs: [\"a/${{item}}.txt\"]\n",
            values.join(", ")
        ));
        let mut plan = Plan::new(&p, ws.path().to_path_buf(), None).unwrap();
        plan.expand().unwrap_err()
    };
    let mut values = values;
    values[100] = "v0".into();
    values[n - 3] = "../../esc".into();
    let e = expand_err(&values);
    assert_eq!(e.field, "stages.a.outs", "{}", e.message);
    assert!(e.message.contains("`a/v0.txt` is produced by both `a[v0]` and `a[v0]`"), "{}", e.message);
    values[100] = "v100".into();
    let e = expand_err(&values);
    assert_eq!(e.field, "stages.a.outs[0]", "{}", e.message);
    assert!(e.message.contains("(in job `a[../../esc]`)"), "{}", e.message);
}

#[test]
fn a_missing_dep_is_located_with_help() {
    let ws = tempfile::tempdir().unwrap();
    let p = pipeline("stages:\n  a:\n    deps: [nope.txt]\n    run: x\n    outs: [a.txt]\n");
    let mut plan = Plan::new(&p, ws.path().to_path_buf(), None).unwrap();
    let e = plan.expand().unwrap_err();
    assert_eq!(e.field, "stages.a.deps[0]");
    assert_eq!(e.message, "dep `nope.txt` does not exist and no stage produces it");
    assert_eq!(e.help.as_deref(), Some("create it, or name the stage that writes it in `deps`"));
}
