//! A job's script that is one plain command, run without a shell: hangar opens its
//! redirections and starts the program itself ([`plain_command`]), one `exec` of `sh`
//! fewer a job (each `exec` of a dynamically linked program costs its loader's start,
//! about a third of a tiny job's CPU time on a VM). When the program cannot be started
//! that way (a script without `#!`, an argument over the kernel's limit), the shell runs
//! it as `exec <script>` ([`exec_form`]): the shell becomes the command instead of forking it.
//!
//! Only a script the shell reads as a single simple command qualifies:
//! the template renderer's assignment lines, then one line of words made of a
//! conservative set of characters and the renderer's own quoted expansions (no other
//! quotes or expansions, no globs, separators or comments), whose first word is not a
//! variable assignment, a keyword or a builtin with no program of the same name. Plain
//! file redirections after the command word (`<`, `>`, `>>`, `2>`, `2>>`, each a word of
//! its own before a target word like the others) qualify too: they are opened in the
//! order written, as `sh` opens them before it becomes the command, and a target that
//! cannot be opened fails the job with the shell's status (2), as a program that cannot
//! be found does (127, or 126 when it is not executable). Anything else runs as written.

/// Characters a word may hold: those the template renderer leaves unquoted, none of which
/// the shell treats specially.
use crate::pipeline::template::shell_safe as plain;

/// Words `exec` must not stand before: keywords, builtins that act on the shell itself or
/// have no program of their name on PATH, and builtins whose program behaves otherwise
/// (coreutils' `echo` takes `-e`, dash's prints it).
const SHELL_ONLY: &[&str] = &[
    ".", ":", "alias", "bg", "break", "case", "cd", "command", "continue", "do", "done", "elif", "else", "esac",
    "eval", "exec", "exit", "export", "fc", "fg", "fi", "for", "getopts", "hash", "if", "jobs", "local", "read",
    "readonly", "return", "select", "set", "shift", "source", "then", "times", "trap", "type", "ulimit", "umask",
    "unalias", "unset", "until", "wait", "while", "echo", "printf", "pwd", "test", "kill",
];

/// A plain command, its words expanded as the shell would: what to start, with what.
#[derive(Debug, PartialEq, Eq)]
pub(crate) struct PlainCommand {
    /// The command word as written (the program's `argv[0]`), then its arguments.
    pub argv: Vec<String>,
    /// The redirections, in the order written.
    pub redirections: Vec<Redirection>,
}

#[derive(Debug, PartialEq, Eq)]
pub(crate) struct Redirection {
    /// 0 (`<`), 1 (`>`, `>>`) or 2 (`2>`, `2>>`).
    pub fd: i32,
    /// Appended to (`>>`, `2>>`) rather than truncated.
    pub append: bool,
    /// The target, relative to the job's working directory unless absolute.
    pub path: String,
}

/// `script` as a [`PlainCommand`] when it is one simple command (see the module doc),
/// else `None`. The renderer's assignment lines (`HANGAR_REF_0=value # item`, see
/// `pipeline::template`) give the values its quoted expansions (`"${HANGAR_REF_0}"`) take.
pub(crate) fn plain_command(script: &str) -> Option<PlainCommand> {
    let (_, line, values) = split(script)?;
    let expand = |word: &str| expand(word, &values);
    let mut words = line.split(' ').filter(|w| !w.is_empty());
    let mut argv = vec![words.next()?.to_string()];
    let mut redirections = Vec::new();
    while let Some(w) = words.next() {
        match REDIRECTIONS.iter().position(|r| *r == w) {
            Some(i) => {
                let (fd, append) = REDIRECTION_FDS[i];
                redirections.push(Redirection { fd, append, path: expand(words.next()?)? });
            }
            None => argv.push(expand(w)?),
        }
    }
    Some(PlainCommand { argv, redirections })
}

/// `exec <script>` when `script` is one simple command (see the module doc), else `None`.
/// The lines the template renderer puts in front stay as they are; the command after them
/// may expand those variables (`"${HANGAR_REF_0}"`) in its arguments.
pub(crate) fn exec_form(script: &str) -> Option<String> {
    let (prelude, line, _) = split(script)?;
    Some(format!("{prelude}exec {line}"))
}

/// The renderer's assignment lines, the one command line after them, checked to be a
/// plain command (its words as the module doc says) and trimmed, and the lines' values.
fn split(script: &str) -> Option<(&str, &str, Values<'_>)> {
    let (prelude, command, values) = split_prelude(script)?;
    let line = command.trim_matches(' ');
    let line = line.strip_suffix('\n').unwrap_or(line).trim_matches(' ');
    let mut words = line.split(' ').filter(|w| !w.is_empty());
    let first = words.next()?;
    if !first.chars().all(plain) || first.contains('=') || first.starts_with('-') || SHELL_ONLY.contains(&first) {
        return None;
    }
    while let Some(w) = words.next() {
        let target = if REDIRECTIONS.contains(&w) { words.next()? } else { w };
        if REDIRECTIONS.contains(&target) || !plain_or_refs(target) {
            return None;
        }
    }
    Some((prelude, line, values))
}

/// The variables the renderer's assignment lines set, with their values.
type Values<'a> = Vec<(&'a str, String)>;

/// The redirections allowed, each written as a word of its own before its target, and
/// the descriptor each opens (appending or not).
const REDIRECTIONS: &[&str] = &["<", ">", ">>", "2>", "2>>"];
const REDIRECTION_FDS: [(i32, bool); 5] = [(0, false), (1, false), (1, true), (2, false), (2, true)];

/// A word of plain characters and quoted expansions of the renderer's variables.
fn plain_or_refs(word: &str) -> bool {
    let mut rest = word;
    while !rest.is_empty() {
        if let Some(after) = rest.strip_prefix("\"${HANGAR_REF_") {
            let Some(end) = after.find("}\"") else { return false };
            if end == 0 || !after[..end].chars().all(|c| c.is_ascii_digit() || c == '_') {
                return false;
            }
            rest = &after[end + 2..];
        } else {
            let c = rest.chars().next().expect("not empty");
            if !plain(c) {
                return false;
            }
            rest = &rest[c.len_utf8()..];
        }
    }
    true
}

/// A checked word (see [`plain_or_refs`]) with each quoted expansion replaced by its
/// variable's value; `None` when a variable has no assignment line (the shell would take
/// it from the environment: left to the shell).
fn expand(word: &str, values: &Values<'_>) -> Option<String> {
    let mut out = String::new();
    let mut rest = word;
    while let Some(at) = rest.find("\"${") {
        out.push_str(&rest[..at]);
        let after = &rest[at + 3..];
        let end = after.find("}\"")?;
        let name = &after[..end];
        out.push_str(&values.iter().find(|(n, _)| *n == name)?.1);
        rest = &after[end + 2..];
    }
    out.push_str(rest);
    Some(out)
}

/// The renderer's assignment lines, what follows them, and the variables the lines assign
/// with their values; `None` when a line that starts like one is not exactly one.
fn split_prelude(script: &str) -> Option<(&str, &str, Values<'_>)> {
    const PREFIX: &str = "HANGAR_REF_";
    let mut rest = script;
    let mut values = Vec::new();
    while let Some(after) = rest.strip_prefix(PREFIX) {
        let eq = after.find('=')?;
        if eq == 0 || !after[..eq].chars().all(|c| c.is_ascii_digit() || c == '_') {
            return None;
        }
        let (value_end, value) = quoted_value(&after[eq + 1..])?;
        values.push((&rest[..PREFIX.len() + eq], value));
        let tail = after[eq + 1 + value_end..].strip_prefix(" # ")?;
        let nl = tail.find('\n')?;
        rest = &tail[nl + 1..];
    }
    Some((&script[..script.len() - rest.len()], rest, values))
}

/// The length of a value as `template::shell_quote` writes it (plain characters, or
/// single-quoted pieces joined by `\'`), and the value it stands for.
fn quoted_value(s: &str) -> Option<(usize, String)> {
    if !s.starts_with('\'') {
        let len = s.find(|c: char| !plain(c)).unwrap_or(s.len());
        return Some((len, s[..len].to_string()));
    }
    let mut value = String::new();
    let mut at = 0;
    loop {
        // s[at] is an opening quote.
        let close = at + 1 + s[at + 1..].find('\'')?;
        value.push_str(&s[at + 1..close]);
        at = close + 1;
        if s[at..].starts_with("\\''") {
            value.push('\'');
            at += 2;
        } else {
            return Some((at, value));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::{exec_form, plain_command, PlainCommand, Redirection};

    #[test]
    fn a_plain_command_is_its_words_expanded_and_its_redirections_in_order() {
        let s = "HANGAR_REF_0=data/1.txt # item\nHANGAR_REF_1='/w s/it'\\''s; x' # out\ntr a-z A-Z < \"${HANGAR_REF_0}\" > out/\"${HANGAR_REF_1}\".txt 2>> log";
        let r = |fd, append, path: &str| Redirection { fd, append, path: path.into() };
        assert_eq!(
            plain_command(s),
            Some(PlainCommand {
                argv: vec!["tr".into(), "a-z".into(), "A-Z".into()],
                redirections: vec![r(0, false, "data/1.txt"), r(1, false, "out//w s/it's; x.txt"), r(2, true, "log")],
            })
        );
        let s = "HANGAR_REF_0_0=a # list\nHANGAR_REF_0_1='' # list\ncp \"${HANGAR_REF_0_0}\" \"${HANGAR_REF_0_1}\" b";
        assert_eq!(plain_command(s).unwrap().argv, ["cp", "a", "", "b"]);
        // What the shell must run: other expansions, and a variable with no assignment
        // line (the shell would read it from the environment).
        for s in
            ["cp a b; echo c", "echo x", "cp \"${HANGAR_REF_0}\" b", "HANGAR_REF_0=a # i\ncp \"${HANGAR_REF_1}\" b"]
        {
            assert_eq!(plain_command(s), None, "{s:?}");
        }
    }

    #[test]
    fn only_one_plain_command_is_execed() {
        assert_eq!(
            exec_form("cp data/a.txt /w/cache/tmp/x/out/a.txt").as_deref(),
            Some("exec cp data/a.txt /w/cache/tmp/x/out/a.txt")
        );
        assert_eq!(
            exec_form("  python3 stages/remesh.py --target=0.6 \n").as_deref(),
            Some("exec python3 stages/remesh.py --target=0.6")
        );
        for s in [
            "",
            "cp a b; echo done",
            "cp a b && echo done",
            "cp a b | tee log",
            "cp a b >log",
            "cp a b >",
            "cp a b > > log",
            "cp a b 2>&1",
            "cp a b >& log",
            "cp a b < > log",
            "< in tr a b",
            "tr a b <in",
            "cp a b &",
            "cp a b\necho two",
            "echo $HOME",
            "echo 'quoted'",
            "ls *.txt",
            "cd out",
            "exit 3",
            "FOO=1 make",
            "if true",
            "(cp a b)",
            "cp a b # comment",
            "echo `date`",
            "wait",
            "echo -e x",
            "-x y",
        ] {
            assert_eq!(exec_form(s), None, "{s:?}");
        }
    }

    #[test]
    fn plain_file_redirections_after_the_command_word_are_execed() {
        let s = "HANGAR_REF_0=data/1.txt # item\nHANGAR_REF_1=out/1.txt # out\ntr a-z A-Z < \"${HANGAR_REF_0}\" > \"${HANGAR_REF_1}\"";
        let want = "HANGAR_REF_0=data/1.txt # item\nHANGAR_REF_1=out/1.txt # out\nexec tr a-z A-Z < \"${HANGAR_REF_0}\" > \"${HANGAR_REF_1}\"";
        assert_eq!(exec_form(s).as_deref(), Some(want));
        assert_eq!(exec_form("sort a >> b 2> err 2>> log").as_deref(), Some("exec sort a >> b 2> err 2>> log"));
    }

    /// Each form of a script through the real `sh`: the same status, output and files,
    /// also when a redirection cannot be opened or the command is missing.
    #[test]
    fn the_exec_form_behaves_as_the_script_under_sh() {
        let d = tempfile::tempdir().unwrap();
        std::fs::write(d.path().join("in.txt"), "abc\n").unwrap();
        for script in [
            "tr a-z A-Z < in.txt > out.txt",
            "tr a-z A-Z < missing.txt > out.txt",
            "tr a-z A-Z < in.txt > no/such/dir.txt",
            "cat in.txt missing.txt > out.txt 2> err.txt",
            "no-such-command-here < in.txt > out.txt",
        ] {
            let run = |s: &str| {
                let _ = std::fs::remove_file(d.path().join("out.txt"));
                let out = std::process::Command::new("sh").arg("-c").arg(s).current_dir(d.path()).output().unwrap();
                (out.status.code(), std::fs::read(d.path().join("out.txt")).ok())
            };
            let execed = exec_form(script).unwrap_or_else(|| panic!("{script:?} was not execed"));
            assert_eq!(run(script), run(&execed), "{script:?}");
        }
    }

    #[test]
    fn the_renderers_assignments_stay_and_its_expansions_are_allowed() {
        let s = "HANGAR_REF_0=data/1.txt # item\nHANGAR_REF_1='/w s/it'\\''s; x' # out\ncp \"${HANGAR_REF_0}\" \"${HANGAR_REF_1}\"";
        let want = "HANGAR_REF_0=data/1.txt # item\nHANGAR_REF_1='/w s/it'\\''s; x' # out\nexec cp \"${HANGAR_REF_0}\" \"${HANGAR_REF_1}\"";
        assert_eq!(exec_form(s).as_deref(), Some(want));
        // A quoted value holding a newline is one assignment.
        let s = "HANGAR_REF_0='a\nb' # item\ncat \"${HANGAR_REF_0}\"";
        assert_eq!(exec_form(s).as_deref(), Some("HANGAR_REF_0='a\nb' # item\nexec cat \"${HANGAR_REF_0}\""));
        for s in [
            "HANGAR_REF_0=a # item\n\"${HANGAR_REF_0}\" x",
            "HANGAR_REF_0=a # item\ncp ${HANGAR_REF_0} b",
            "HANGAR_REF_0=a # item\ncp \"${HOME}\" b",
            "HANGAR_REF_0=a # item\ncp a b\necho c",
            "HANGAR_REF_0=a\ncp a b",
            "HANGAR_REF_0=a b # item\ncp a b",
            "cat <<EOF\nx\nEOF",
            "cp a \\\n b",
        ] {
            assert_eq!(exec_form(s), None, "{s:?}");
        }
    }
}
