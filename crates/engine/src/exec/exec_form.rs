//! A job's script as `exec <script>` when it is one plain command: `sh` then becomes the
//! command instead of forking it, one process fewer a job (dash forks even for the last
//! command of `-c`). Only a script the shell reads as a single simple command qualifies:
//! the template renderer's assignment lines, then one line of words made of a
//! conservative set of characters and the renderer's own quoted expansions (no other
//! quotes or expansions, no globs, separators or comments), whose first word is not a
//! variable assignment, a keyword or a builtin with no program of the same name. Plain
//! file redirections after the command word (`<`, `>`, `>>`, `2>`, `2>>`, each a word of
//! its own before a target word like the others) qualify too: under `exec` the shell opens
//! them for itself and the command inherits them, as it would have after a fork, and a
//! target that cannot be opened fails the script with the same status and message.
//! Anything else runs as written; both forms exit with the command's status in the same
//! process group.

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

/// `exec <script>` when `script` is one simple command (see the module doc), else `None`.
/// The lines the template renderer puts in front (`HANGAR_REF_0=value # item`, see
/// `pipeline::template`) stay as they are; the command after them may expand those
/// variables (`"${HANGAR_REF_0}"`) in its arguments.
pub(crate) fn exec_form(script: &str) -> Option<String> {
    let (prelude, command) = split_prelude(script)?;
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
    Some(format!("{prelude}exec {line}"))
}

/// The redirections allowed, each written as a word of its own before its target.
const REDIRECTIONS: &[&str] = &["<", ">", ">>", "2>", "2>>"];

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

/// The renderer's assignment lines and what follows them; `None` when a line that starts
/// like one is not exactly one.
fn split_prelude(script: &str) -> Option<(&str, &str)> {
    let mut rest = script;
    while let Some(after) = rest.strip_prefix("HANGAR_REF_") {
        let eq = after.find('=')?;
        if eq == 0 || !after[..eq].chars().all(|c| c.is_ascii_digit() || c == '_') {
            return None;
        }
        let value_end = quoted_value_len(&after[eq + 1..])?;
        let tail = after[eq + 1 + value_end..].strip_prefix(" # ")?;
        let nl = tail.find('\n')?;
        rest = &tail[nl + 1..];
    }
    Some((&script[..script.len() - rest.len()], rest))
}

/// The length of a value as `template::shell_quote` writes it: plain characters, or
/// single-quoted pieces joined by `\'`.
fn quoted_value_len(s: &str) -> Option<usize> {
    if !s.starts_with('\'') {
        return Some(s.find(|c: char| !plain(c)).unwrap_or(s.len()));
    }
    let mut at = 0;
    loop {
        // s[at] is an opening quote.
        let close = at + 1 + s[at + 1..].find('\'')?;
        at = close + 1;
        if s[at..].starts_with("\\''") {
            at += 2;
        } else {
            return Some(at);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::exec_form;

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
