//! What to do about an error, as data. An error type says it through [`Hint`]; the front
//! end renders it (the CLI's `help:` line under the message, `--json`'s `error.hint`). No
//! `Display` string carries it, so a message can be matched, logged or shown in a table
//! without the advice, and the advice read without parsing the message.

/// An error that can say what the user should do next.
pub trait Hint {
    /// The next step, when one can be named (a sentence, imperative, no `help:` prefix).
    fn hint(&self) -> Option<String>;
}

/// `message` as a person reads it in a terminal: the hint, if any, on an indented `help:`
/// line of its own.
pub fn render(message: &str, hint: Option<&str>) -> String {
    match hint {
        Some(h) => format!("{message}\n  help: {h}"),
        None => message.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_hint_is_a_line_of_its_own() {
        assert_eq!(render("cannot read `a`", Some("check the path")), "cannot read `a`\n  help: check the path");
        assert_eq!(render("cannot read `a`", None), "cannot read `a`");
    }
}
