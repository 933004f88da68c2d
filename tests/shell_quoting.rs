//! The quoting promise of docs/pipeline.md: no param value or file name can inject shell
//! syntax into a `run:` command, in any context the author writes the reference in; and a
//! reference where the shell expands nothing is refused when the pipeline is loaded.
//!
//! Every test runs a real pipeline through the binary with hostile values, asserts that
//! no marker file appears and that the output holds exactly the value's bytes.

mod common;
use common::Ws;

/// Breaks out of every quoting and construct a command can have: quotes, `$(`, backticks,
/// a `)` and a `}`, here-document delimiters on lines of their own, a glob, an option.
const EVIL: &str = "it's \"q\" $(touch PWNED) `touch PWNED` ${HOME} $HOME \\ * ? [a] ; | & ) } -n\nEOF\nEND\n'";

/// A YAML scalar holding exactly `s` (a JSON string is a YAML double-quoted scalar).
fn y(s: &str) -> String {
    serde_json::to_string(s).unwrap()
}

/// A workspace whose pipeline has `params.evil` (EVIL), `params.list` and the stage
/// `a` running `run` (a block scalar) with `outs`.
fn ws_with(run: &str, outs: &str) -> Ws {
    let ws = Ws::new();
    let list = format!("[{}, {}, {}, {}]", y("a  b"), y("$(touch PWNED)"), y("'"), y("*"));
    let body: String = run.lines().map(|l| format!("      {l}\n")).collect();
    ws.write(
        "p.yaml",
        &format!("params:\n  evil: {}\n  list: {list}\nstages:\n  a:\n    run: |\n{body}    outs: {outs}\n", y(EVIL)),
    );
    ws
}

fn run_clean(ws: &Ws) {
    ws.run_ok("p.yaml", &[]);
    assert!(!ws.p("PWNED").exists(), "a value ran as a command");
}

#[test]
fn unquoted_references_are_one_word_each() {
    let ws = ws_with("printf '%s\\n' ${params.evil} > ${out}\nprintf '[%s]\\n' ${params.list} >> ${out}", "[o.txt]");
    run_clean(&ws);
    assert_eq!(ws.read("o.txt"), format!("{EVIL}\n[a  b]\n[$(touch PWNED)]\n[']\n[*]\n"));
}

#[test]
fn double_quoted_references_stay_data() {
    // The example: the word-by-word single quotes became literal inside the
    // double quotes and `$(touch PWNED)` ran.
    let ws = Ws::new();
    ws.write("p.yaml", "params:\n  evil: \"$(touch PWNED)\"\nstages:\n  a:\n    run: echo \"${params.evil}\" > ${out}\n    outs: [e.txt]\n");
    run_clean(&ws);
    assert_eq!(ws.read("e.txt"), "$(touch PWNED)\n");

    let ws = ws_with("printf '%s\\n' \"${params.evil}\" \"${params.list}\" > \"${out}\"", "[o.txt]");
    run_clean(&ws);
    assert_eq!(ws.read("o.txt"), format!("{EVIL}\na  b $(touch PWNED) ' *\n"));
}

#[test]
fn references_glued_to_text_keep_the_text_and_the_value() {
    let ws = ws_with(
        "printf '%s\\n' pre${params.evil}.txt \"a${params.evil}b\" x${params.list}y \"<${params.list}>\" > ${out}",
        "[o.txt]",
    );
    run_clean(&ws);
    assert_eq!(
        ws.read("o.txt"),
        format!("pre{EVIL}.txt\na{EVIL}b\nxa  b\n$(touch PWNED)\n'\n*y\n<a  b $(touch PWNED) ' *>\n")
    );
}

#[test]
fn references_inside_command_substitutions_stay_data() {
    let ws = ws_with(
        "printf '%s\\n' \"$(printf '%s' ${params.evil})\" \"$(printf '%s' \"${params.evil}\")\" > ${out}\n\
         printf '%s\\n' $(printf '%s' ${params.evil} | wc -c) \"$(printf '[%s]' ${params.list})\" >> ${out}",
        "[o.txt]",
    );
    run_clean(&ws);
    let n = EVIL.len();
    assert_eq!(ws.read("o.txt"), format!("{EVIL}\n{EVIL}\n{n}\n[a  b][$(touch PWNED)]['][*]\n"));
}

#[test]
fn references_inside_backquotes_stay_data() {
    let ws = ws_with(
        "printf '%s\\n' \"`printf '%s' ${params.evil}`\" \"`printf '%s' \\\"${params.evil}\\\"`\" > ${out}\n\
         printf '%s\\n' `printf '%s' ${params.evil} | wc -c` \"`printf '[%s]' ${params.list}`\" >> ${out}",
        "[o.txt]",
    );
    run_clean(&ws);
    let n = EVIL.len();
    assert_eq!(ws.read("o.txt"), format!("{EVIL}\n{EVIL}\n{n}\n[a  b][$(touch PWNED)]['][*]\n"));
}

#[test]
fn references_in_unquoted_here_documents_stay_data() {
    // EVIL holds lines `EOF` and `END`: spliced into the body they would end it early.
    let ws = ws_with(
        "cat > ${out} <<EOF\nvalue: ${params.evil}\nquoted: \"${params.evil}\" '${params.list}'\nEOF\n\
         cat >> ${out} <<-END\n\tsub: $(printf '%s' ${params.evil} | wc -c)\n\tEND",
        "[o.txt]",
    );
    run_clean(&ws);
    let n = EVIL.len();
    assert_eq!(ws.read("o.txt"), format!("value: {EVIL}\nquoted: \"{EVIL}\" 'a  b $(touch PWNED) ' *'\nsub: {n}\n"));
}

#[test]
fn references_in_parameter_expansions_and_comments_stay_data() {
    let ws = ws_with(
        "# a comment naming ${params.evil}\nprintf '%s\\n' $${NOT_SET:-${params.evil}} \"$${NOT_SET:-${params.evil}}\" > ${out}",
        "[o.txt]",
    );
    run_clean(&ws);
    assert_eq!(ws.read("o.txt"), format!("{EVIL}\n{EVIL}\n"));
}

#[test]
fn arithmetic_takes_integers_only() {
    let ws = Ws::new();
    ws.write(
        "p.yaml",
        "params:\n  n: 3\nstages:\n  a:\n    run: echo $(( ${params.n} * 2 )) > ${out}\n    outs: [n.txt]\n",
    );
    run_clean(&ws);
    assert_eq!(ws.read("n.txt"), "6\n");
    // bash evaluates `a[$(cmd)]` in arithmetic: such a value is refused before anything runs.
    ws.write("p.yaml", "params:\n  n: \"a[$(touch PWNED)]\"\nstages:\n  a:\n    run: echo $(( ${params.n} * 2 )) > ${out}\n    outs: [n.txt]\n");
    let r = ws.hangar(&["run", "p.yaml"]);
    assert_ne!(r.code, 0);
    assert!(r.stderr.contains("must be an integer"), "{}", r.stderr);
    assert!(!ws.p("PWNED").exists());
}

/// File names that break every quoting: quotes, `$(`, backticks, `$`, spaces, a newline,
/// a leading `-`.
const NAMES: &[&str] = &[
    "it's $(touch PWNED).txt",
    "`touch PWNED`.txt",
    "-n.txt",
    "a\"b $HOME ${HOME}.txt",
    "new\nline.txt",
    "sp  ace \\ * ?.txt",
];

fn names_ws(run: &str) -> Ws {
    let ws = Ws::new();
    for (i, n) in NAMES.iter().enumerate() {
        ws.write(&format!("data/{n}"), &format!("content {i}\n"));
    }
    let body: String = run.lines().map(|l| format!("      {l}\n")).collect();
    ws.write(
        "p.yaml",
        &format!(
            "inputs:\n  f: {{ glob: \"data/*.txt\" }}\nstages:\n  each:\n    foreach: f\n    run: |\n{body}    \
             outs: [\"copy/${{item.name}}\", \"second/${{item.name}}\"]\n"
        ),
    );
    ws
}

#[test]
fn hostile_file_names_reach_in_item_and_outs_as_data() {
    let ws = names_ws(
        "printf '%s\\n' ${in} \"${item.name}\" \"dir=${item.dir}\" > ${out}\ncat ${item} >> ${outs[0]}\n\
         cat > ${outs[1]} <<EOF\n${item.stem}|`printf '%s' \"${in}\" | wc -c`|$(cat ${in})\nEOF\n\
         for o in ${outs}; do test -f \"$o\" || exit 9; done",
    );
    run_clean(&ws);
    for (i, n) in NAMES.iter().enumerate() {
        assert_eq!(ws.read(&format!("copy/{n}")), format!("data/{n}\n{n}\ndir=data\ncontent {i}\n"), "{n:?}");
        let stem = &n[..n[1..].find('.').unwrap() + 1];
        let len = format!("data/{n}").len();
        assert_eq!(ws.read(&format!("second/{n}")), format!("{stem}|{len}|content {i}\n"), "{n:?}");
    }
    // The key holds the values, not where the job wrote: nothing re-runs.
    assert_eq!(ws.run_ok("p.yaml", &[]).ran(), 0);
}

#[test]
fn hostile_dep_names_reach_deps_as_data() {
    let ws = Ws::new();
    for (i, n) in NAMES.iter().enumerate() {
        ws.write(&format!("data/{n}"), &format!("content {i}\n"));
    }
    ws.write(
        "p.yaml",
        "stages:\n  all:\n    deps: [data/]\n    run: |\n      printf '[%s]\\n' ${deps} > ${out}\n      \
         printf '%s\\n' \"${deps}\" >> ${out}\n      cat ${deps} >> ${out}\n    outs: [all.txt]\n",
    );
    run_clean(&ws);
    let mut paths: Vec<String> = NAMES.iter().map(|n| format!("data/{n}")).collect();
    paths.sort();
    let mut want: String = paths.iter().map(|p| format!("[{p}]\n")).collect();
    want.push_str(&format!("{}\n", paths.join(" ")));
    for p in &paths {
        let i = NAMES.iter().position(|n| format!("data/{n}") == *p).unwrap();
        want.push_str(&format!("content {i}\n"));
    }
    assert_eq!(ws.read("all.txt"), want);
}

#[test]
fn a_changed_value_changes_the_key() {
    let ws = ws_with("printf '%s\\n' \"${params.evil}\" > ${out}", "[o.txt]");
    run_clean(&ws);
    assert_eq!(ws.run_ok("p.yaml", &[]).ran(), 0);
    let text = ws.read("p.yaml").replace("it's", "it is");
    ws.write("p.yaml", &text);
    assert_eq!(ws.run_ok("p.yaml", &[]).ran(), 1);
    assert_eq!(ws.read("o.txt"), format!("{}\n", EVIL.replace("it's", "it is")));
}

/// A load error for `run` (the block scalar at line 6 of p.yaml), with what to write.
fn refused(run: &str, what: &str, help: &str) {
    let ws = ws_with(run, "[o.txt]");
    let r = ws.hangar(&["run", "p.yaml"]);
    assert_eq!(r.code, 2, "{}\n{}", r.stdout, r.stderr);
    assert!(r.stderr.contains("p.yaml:6:") && r.stderr.contains("stages.a.run"), "{}", r.stderr);
    assert!(r.stderr.contains(what) && r.stderr.contains(help), "{}", r.stderr);
    assert!(!ws.p("o.txt").exists() && !ws.p("PWNED").exists());
    // `hangar check`-like commands refuse it too: the refusal is part of loading.
    let r = ws.hangar(&["dag", "p.yaml"]);
    assert_eq!(r.code, 2, "{}", r.stderr);
}

#[test]
fn a_reference_in_single_quotes_is_refused_at_load() {
    refused(
        "echo 'value: ${params.evil}' > ${out}",
        "`${params.evil}` at line 1, column 14 of the command stands inside single quotes",
        "use double quotes",
    );
    refused("printf \"%s\" \"`echo '${params.evil}'`\" > ${out}", "inside single quotes", "double quotes");
    refused("printf $'\\t${params.evil}' > ${out}", "$'...'", "double quotes");
}

#[test]
fn a_reference_in_a_quoted_here_document_is_refused_at_load() {
    refused(
        "cat > ${out} <<'EOF'\nfirst line\nvalue: ${params.evil}\nEOF",
        "`${params.evil}` at line 3, column 8 of the command stands in a here-document with a quoted delimiter",
        "write the delimiter unquoted (`<<EOF`",
    );
    refused("cat > ${out} <<\"EOF\"\n${params.evil}\nEOF", "quoted delimiter", "<<EOF");
    refused("cat > ${out} <<\\EOF\n${params.evil}\nEOF", "quoted delimiter", "<<EOF");
}

#[test]
fn a_reference_after_a_backslash_is_refused_at_load() {
    refused("echo \\${params.evil} > ${out}", "right after a backslash", "write `$${` for a literal `${`");
}

#[test]
fn outs_index_out_of_range_is_located() {
    let ws = Ws::new();
    ws.write("p.yaml", "stages:\n  a:\n    run: echo x > ${outs[1]}\n    outs: [o.txt]\n");
    let r = ws.hangar(&["run", "p.yaml"]);
    assert_eq!(r.code, 2);
    assert!(r.stderr.contains("p.yaml:3:") && r.stderr.contains("`${outs[1]}` is out of range"), "{}", r.stderr);
    ws.write("p.yaml", "stages:\n  a:\n    run: echo x > ${outs[0]}; echo y > ${outs[1]}\n    outs: [o.txt, p.txt]\n");
    ws.run_ok("p.yaml", &[]);
    assert_eq!(ws.read("p.txt"), "y\n");
}
