//! What a built-in's `with:` arguments may name: a path another job makes only through a
//! dependency on it.

use super::common::Ws;

#[test]
fn a_builtin_naming_another_stages_output_must_depend_on_it() {
    let ws = Ws::new();
    let pipeline = |deps: &str, header: &str| {
        format!(
            "stages:\n  make:\n    run: mkdir -p ${{out}} && echo hi > ${{out}}/x.txt\n    outs: [\"build/a/\"]\n  read:\n{deps}    uses: concat\n    with: {{ header: {header} }}\n    outs: [b.txt]\n"
        )
    };
    // A file inside another stage's out, and a folder over it: both name what `make` makes.
    for header in ["build/a/x.txt", "build"] {
        ws.write("p.yaml", &pipeline("", header));
        let r = ws.hangar(&["run", "p.yaml"]);
        assert_ne!(r.code, 0, "{}", r.stderr);
        assert!(
            r.stderr.contains(&format!("`read` reads `{header}` (`with.header`), which stage `make` makes")),
            "{}",
            r.stderr
        );
        assert!(r.stderr.contains("add `make` to `deps:` of stage `read`"), "{}", r.stderr);
        assert!(!ws.p("b.txt").exists(), "the job did not run");
    }
    // Declared, it runs once and then is up to date (the loop the check prevents: a key
    // that changed with whether the other job had run yet).
    ws.write("p.yaml", &pipeline("    deps: [make]\n", "build/a/x.txt"));
    let r = ws.run_ok("p.yaml", &[]);
    assert_eq!(r.stage("read", "ran"), 1);
    assert_eq!(ws.run_ok("p.yaml", &[]).ran(), 0);
}
