use super::*;

fn words(v: &VarRef) -> Result<Rendered, TemplateError> {
    match v.root.as_str() {
        "evil" => Ok(Rendered::Word("x; rm -rf / #'$(id)".into())),
        "list" => Ok(Rendered::List(vec!["a b".into(), "c".into()])),
        _ => Err(TemplateError::UnknownVariable(v.dotted())),
    }
}

fn quoting(cmd: &str) -> Result<Vec<Quoting>, ShellRefError> {
    Template::parse(cmd).unwrap().shell_quoting()
}

#[test]
fn parses_and_renders_references_as_expansions() {
    let t = Template::parse("echo $${HOME} ${ evil } $x ${list} \"${list}\" ${evil}").unwrap();
    assert_eq!(t.vars().count(), 4);
    let s = t.render(Mode::Shell, &mut words).unwrap();
    assert_eq!(
        s,
        "HANGAR_REF_0='x; rm -rf / #'\\''$(id)' # evil\nHANGAR_REF_1_0='a b' # list\nHANGAR_REF_1_1=c # list\n\
         echo ${HOME} \"${HANGAR_REF_0}\" $x \"${HANGAR_REF_1_0}\" \"${HANGAR_REF_1_1}\" \
         \"${HANGAR_REF_1_0} ${HANGAR_REF_1_1}\" \"${HANGAR_REF_0}\""
    );
    assert!(Template::parse("${a").is_err());
    assert!(Template::parse("${a b}").is_err());
    assert!(Template::parse("${list}").unwrap().render(Mode::Plain, &mut words).is_err());
    // Without references the command is unchanged (and so is its job key).
    assert_eq!(Template::parse("echo 'a' \"$b\"").unwrap().render(Mode::Shell, &mut words).unwrap(), "echo 'a' \"$b\"");
}

#[test]
fn outs_take_an_index_and_nothing_else_does() {
    let t = Template::parse("cp a ${outs[1]}").unwrap();
    assert_eq!(t.vars().next().unwrap().index, Some(1));
    assert_eq!(t.vars().next().unwrap().dotted(), "outs[1]");
    assert!(t.check_outs_index(2).is_ok());
    assert!(t.check_outs_index(1).unwrap_err().to_string().contains("out of range"));
    assert!(Template::parse("${params.x[0]}").unwrap_err().to_string().contains("params.list.0"));
    assert!(Template::parse("${outs[x]}").is_err());
}

#[test]
fn errors_print_the_messages_they_always_did() {
    let e = Template::parse("a ${b").unwrap_err();
    assert_eq!(e.to_string(), "unterminated `${` in `a ${b` (write `$${` for a literal `${`)");
    assert!(matches!(e, TemplateError::Unterminated { offset: 2, .. }));
    assert_eq!(Template::parse("${a b}").unwrap_err().to_string(), "`${a b}` is not a valid reference");
    let t = Template::parse("${outs[1]}").unwrap();
    assert_eq!(
        t.check_outs_index(1).unwrap_err().to_string(),
        "`${outs[1]}` is out of range: the stage declares 1 out (indexes start at 0)"
    );
    let e = Template::parse("${list}").unwrap().render(Mode::Plain, &mut words).unwrap_err();
    assert_eq!(e.to_string(), "`${list}` is a list; it cannot stand in a path");
    let e = Template::parse("echo '${evil}'").unwrap().render(Mode::Shell, &mut words).unwrap_err();
    assert!(e.to_string().starts_with("`${evil}` at line 1, column 7 of the command stands inside single quotes"));
    let r = Template::parse("${params.m}").unwrap().vars().next().unwrap().clone();
    let e = TemplateError::Value { reference: r, why: scalar_text(&Value::Mapping(Default::default())).unwrap_err() };
    assert_eq!(e.to_string(), "`${params.m}` is a map; address one of its keys");
}

#[test]
fn the_lexer_knows_each_quoting_context() {
    use Quoting::{Bare, Double};
    let ok = |cmd: &str, want: &[Quoting]| assert_eq!(quoting(cmd).unwrap(), want, "{cmd}");
    ok("echo ${a} x${a}.txt", &[Bare, Bare]);
    ok("echo \"${a}\" \"p${a}q\" \"$$x ${a}\"", &[Double, Double, Double]);
    ok("echo 'lit' ${a} \"it's\" ${a}", &[Bare, Bare]);
    ok("echo $(cat ${a}) \"$(cat ${a} \"${a}\")\"", &[Bare, Bare, Double]);
    ok("echo `cat ${a}` \"`cat ${a}`\" \"`echo \\\"${a}\\\"`\"", &[Bare, Bare, Double]);
    ok("echo $${X:-${a}} \"$${X:-${a}}\"", &[Bare, Double]);
    ok("cat <<EOF\nline ${a} \"${a}\" '${a}'\nEOF\necho ${a}", &[Double, Double, Double, Bare]);
    ok("cat <<-EOF > x\n\tline ${a}\n\tEOF\necho ${a}", &[Double, Bare]);
    ok("cat <<A <<'B'\n${a}\nA\nlit\nB\necho ${a}", &[Double, Bare]);
    ok("echo hi # it's ${a}\necho ${a}", &[Bare, Bare]);
}

#[test]
fn references_where_nothing_expands_are_refused_with_what_to_write() {
    let e = quoting("echo '${a}'").unwrap_err();
    assert!(e.message.contains("single quotes") && e.message.contains("line 1, column 7"), "{e:?}");
    assert!(e.help.contains("double quotes"));
    let e = quoting("cat <<'EOF' > out\nvalue ${a}\nEOF").unwrap_err();
    assert!(e.message.contains("line 2, column 7") && e.help.contains("<<EOF"), "{e:?}");
    assert!(quoting("cat <<\"E\"\n${a}\nE").is_err());
    assert!(quoting("cat <<\\E\n${a}\nE").is_err());
    assert!(quoting("echo $'\\t${a}'").unwrap_err().message.contains("$'...'"));
    assert_eq!(quoting("echo $(( ${a} + $(cat ${a}) ))").unwrap(), [Quoting::Arith, Quoting::Bare]);
    let t = Template::parse("echo $(( ${evil} + 1 ))").unwrap();
    assert!(t.render(Mode::Shell, &mut words).unwrap_err().to_string().contains("must be an integer"));
    assert!(quoting("echo \\${a} \"\\${a}\"").unwrap_err().help.contains("backslash"));
    assert!(quoting("cat <<${a}\nx\n").is_err());
    assert!(quoting("echo \"`echo '${a}'`\"").is_err());
    // `#` inside a word starts no comment: the quote after it counts.
    assert!(quoting("echo a#'${a}'").is_err());
}

#[test]
fn the_lexer_never_panics_on_any_mix_of_shell_syntax() {
    let pieces =
        ["'", "\"", "`", "\\", "$", "(", ")", "{", "}", "<<", "<<-", "EOF", "\n", "\t", "#", " ", "x", "${a}", "$${"];
    let mut rng = hangar_util::rng::SplitMix64::new(7);
    for _ in 0..20_000 {
        let n = rng.below(30);
        let cmd: String = (0..n).map(|_| pieces[rng.below(pieces.len())]).collect();
        if let Ok(t) = Template::parse(&cmd) {
            if let Ok(q) = t.shell_quoting() {
                assert_eq!(q.len(), t.vars().count(), "{cmd:?}");
            }
        }
    }
}

#[test]
fn no_accepted_command_runs_a_value() {
    // Random commands mixing every quoting construct around references whose value
    // tries to run `touch`: whatever sh makes of an accepted one, the value stays data.
    let pieces = ["'", "\"", "`", "\\", "$", "(", ")", "{", "}", "<<", "EOF", "\n", " ", "x", "${a}", ";"];
    let dir = tempfile::tempdir().unwrap();
    let value = "$(touch PWNED) `touch PWNED` ';touch PWNED;' \";touch PWNED;\" \nEOF\ntouch PWNED\n";
    let mut rng = hangar_util::rng::SplitMix64::new(11);
    let mut ran = 0;
    while ran < 1500 {
        let n = 1 + rng.below(16);
        let cmd: String = (0..n).map(|_| pieces[rng.below(pieces.len())]).collect();
        let Ok(t) = Template::parse(&cmd) else { continue };
        let Ok(script) = t.render(Mode::Shell, &mut |_| Ok(Rendered::Word(value.into()))) else { continue };
        ran += 1;
        std::process::Command::new("sh")
            .arg("-c")
            .arg(&script)
            .current_dir(dir.path())
            .stdin(std::process::Stdio::null())
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .status()
            .unwrap();
        assert!(!dir.path().join("PWNED").exists(), "{cmd:?} ran the value:\n{script}");
    }
}

#[test]
fn quoted_words_round_trip_through_sh() {
    let nasty = "it's; `id` $(id) \"q\" \\ \n*";
    let out =
        std::process::Command::new("sh").arg("-c").arg(format!("printf %s {}", shell_quote(nasty))).output().unwrap();
    assert_eq!(String::from_utf8(out.stdout).unwrap(), nasty);
}
