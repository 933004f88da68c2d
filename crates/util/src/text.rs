//! Reading user text files before any parser sees them: UTF-8 decoding with the byte offset
//! (and line, column) of the first bad byte, and a cheap nesting-depth pre-scan of YAML so
//! that a hostile file is a located error instead of a stack overflow or minutes of work in
//! serde_yaml's event loader. Shared by the pipeline loader and the domain readers (aircraft,
//! rules, variant specs), so it sits below both.

use std::fmt;
use std::path::Path;

/// The deepest nesting of YAML collections (flow or block) a Hangar file may have. Real
/// files stay under 10; serde_yaml's own recursion limit is 128.
pub const MAX_YAML_DEPTH: usize = 64;

/// Why a text file could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("cannot read: {0}")]
    Io(#[from] std::io::Error),
    #[error("{0}")]
    NotUtf8(NotUtf8),
}

/// The first byte that is not valid UTF-8.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NotUtf8 {
    /// 0-based byte offset.
    pub offset: usize,
    /// 1-based line and column (column in characters of the valid text before it).
    pub line: usize,
    pub column: usize,
    pub byte: u8,
}

impl fmt::Display for NotUtf8 {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "byte {} (line {}, column {}) is not valid UTF-8 (0x{:02x}): save the file as UTF-8",
            self.offset, self.line, self.column, self.byte
        )
    }
}

/// Decodes `bytes` as UTF-8; the error locates the first invalid byte.
pub fn decode_utf8(bytes: Vec<u8>) -> Result<String, NotUtf8> {
    String::from_utf8(bytes).map_err(|e| {
        let offset = e.utf8_error().valid_up_to();
        let bytes = e.as_bytes();
        // The prefix is valid by construction.
        let before = std::str::from_utf8(&bytes[..offset]).unwrap_or_default();
        let line = before.matches('\n').count() + 1;
        let column = before.rsplit('\n').next().unwrap_or_default().chars().count() + 1;
        NotUtf8 { offset, line, column, byte: bytes[offset] }
    })
}

/// For callers whose errors hold an `io::Error`: a bad byte becomes `InvalidData` with the
/// located message.
impl From<ReadError> for std::io::Error {
    fn from(e: ReadError) -> Self {
        match e {
            ReadError::Io(e) => e,
            ReadError::NotUtf8(b) => std::io::Error::new(std::io::ErrorKind::InvalidData, b.to_string()),
        }
    }
}

/// Reads a UTF-8 text file.
pub fn read_text(path: &Path) -> Result<String, ReadError> {
    let bytes = std::fs::read(path)?;
    decode_utf8(bytes).map_err(ReadError::NotUtf8)
}

/// Something in YAML text that Hangar refuses before serde_yaml sees it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct YamlProblem {
    /// 1-based line and column.
    pub line: usize,
    pub column: usize,
    pub kind: YamlProblemKind,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub enum YamlProblemKind {
    /// Lists and maps nested deeper than the limit, at the collection that crossed it.
    TooDeep { limit: usize },
    /// A key given twice in one mapping (serde keeps the last one without a word).
    DuplicateKey { key: String, first_line: usize },
}

impl fmt::Display for YamlProblem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.kind {
            YamlProblemKind::TooDeep { limit } => {
                write!(f, "lists and maps nest more than {limit} deep here; flatten the structure")
            }
            YamlProblemKind::DuplicateKey { key, first_line } => write!(
                f,
                "key `{key}` is given twice in one map (first at line {first_line}); the second would silently replace the first: remove one"
            ),
        }
    }
}

fn too_deep(line: usize, column: usize, limit: usize) -> YamlProblem {
    YamlProblem { line, column, kind: YamlProblemKind::TooDeep { limit } }
}

/// Refuses YAML nested deeper than `limit`: a lexical bound on flow brackets, then
/// yaml-rust2's iterative event parser, stopped at the first collection past `limit`. A
/// syntax error is left to the real parser, which reports it with its own position.
pub fn check_yaml_depth(src: &str, limit: usize) -> Result<(), YamlProblem> {
    walk_yaml(src, limit, false)
}

/// [`check_yaml_depth`], and every mapping's keys unique (for readers that deserialise
/// into maps, where a repeated key would silently replace the first).
pub fn check_yaml(src: &str, limit: usize) -> Result<(), YamlProblem> {
    walk_yaml(src, limit, true)
}

enum Frame {
    /// Keys seen (scalar keys, with their line) and whether the next node is a key.
    Map {
        keys: std::collections::HashMap<String, usize>,
        expect_key: bool,
    },
    Seq,
}

fn walk_yaml(src: &str, limit: usize, unique_keys: bool) -> Result<(), YamlProblem> {
    use yaml_rust2::parser::{Event, Parser};
    // libyaml (serde_yaml) and yaml-rust2 disagree on some inputs (line breaks, errors):
    // the lexical bound holds whatever the parsers make of the text.
    lexical_flow_depth(src, limit)?;
    let mut parser = Parser::new_from_str(src);
    let mut stack: Vec<Frame> = Vec::new();
    // A node starts: in a map it is a key or a value, and the turn passes to the other.
    let node_starts = |stack: &mut Vec<Frame>| -> bool {
        match stack.last_mut() {
            Some(Frame::Map { expect_key, .. }) => {
                let was_key = *expect_key;
                *expect_key = !was_key;
                was_key
            }
            _ => false,
        }
    };
    loop {
        match parser.next_token() {
            Ok((Event::StreamEnd, _)) => return Ok(()),
            // The scanner looks ahead through a flow collection (it might be a key) and gives
            // up at 255 open levels before the parser has seen the first: that is too deep.
            Err(e) if e.info().contains("recursion limit") => {
                let m = e.marker();
                return Err(too_deep(m.line(), m.col() + 1, limit));
            }
            // A syntax error is the real parser's to report.
            Err(_) => return Ok(()),
            Ok((Event::MappingStart(..) | Event::SequenceStart(..), mark)) if stack.len() >= limit => {
                return Err(too_deep(mark.line(), mark.col() + 1, limit));
            }
            Ok((Event::MappingStart(..), _)) => {
                node_starts(&mut stack);
                stack.push(Frame::Map { keys: Default::default(), expect_key: true });
            }
            Ok((Event::SequenceStart(..), _)) => {
                node_starts(&mut stack);
                stack.push(Frame::Seq);
            }
            Ok((Event::MappingEnd | Event::SequenceEnd, _)) => {
                stack.pop();
            }
            Ok((Event::Scalar(text, ..), mark)) => {
                let is_key = node_starts(&mut stack);
                if let (true, true, Some(Frame::Map { keys, .. })) = (unique_keys, is_key, stack.last_mut()) {
                    if let Some(first) = keys.get(&text) {
                        let kind = YamlProblemKind::DuplicateKey { key: text, first_line: *first };
                        return Err(YamlProblem { line: mark.line(), column: mark.col() + 1, kind });
                    }
                    keys.insert(text, mark.line());
                }
            }
            Ok((Event::Alias(..), _)) => {
                node_starts(&mut stack);
            }
            Ok(_) => {}
        }
    }
}

/// An over-estimate of flow nesting: `[` and `{` outside comments and quoted scalars,
/// with every line break either parser knows (libyaml also breaks lines at NEL, U+2028 and
/// U+2029, where yaml-rust2 sees one comment line). Deeper than `limit` is refused.
fn lexical_flow_depth(src: &str, limit: usize) -> Result<(), YamlProblem> {
    let (mut depth, mut line, mut column) = (0usize, 1usize, 0usize);
    // The quote that opened the scalar we are in, if any.
    let mut quote: Option<char> = None;
    let (mut escaped, mut in_comment, mut token_start) = (false, false, true);
    let mut chars = src.chars().peekable();
    while let Some(c) = chars.next() {
        column += 1;
        if matches!(c, '\n' | '\r' | '\u{85}' | '\u{2028}' | '\u{2029}') {
            if !(c == '\r' && chars.peek() == Some(&'\n')) {
                (line, column) = (line + 1, 0);
            }
            (in_comment, token_start) = (false, true);
            continue;
        }
        if in_comment {
            continue;
        }
        if let Some(q) = quote {
            match (escaped, c) {
                (true, _) => escaped = false,
                (false, '\\') if q == '"' => escaped = true,
                (false, x) if x == q => quote = None,
                _ => {}
            }
            continue;
        }
        match c {
            '#' if token_start => in_comment = true,
            '"' | '\'' if token_start => quote = Some(c),
            '[' | '{' => {
                depth += 1;
                if depth > limit {
                    return Err(too_deep(line, column, limit));
                }
            }
            ']' | '}' => depth = depth.saturating_sub(1),
            _ => {}
        }
        token_start = c.is_whitespace() || matches!(c, '[' | '{' | ',' | ':' | '-' | '?');
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn duplicate_keys_are_found_in_any_map() {
        let src = "a: 1\nb: { x: 1, y: [ { k: 1 }, { k: 2 } ], x: 3 }\nc:\n  - d: 1\n    d: 2\n";
        let e = check_yaml(src, MAX_YAML_DEPTH).unwrap_err();
        assert_eq!((e.line, e.column), (2, 39));
        assert!(e.to_string().contains("key `x` is given twice in one map (first at line 2)"), "{e}");
        let e = check_yaml(&src.replace(", x: 3", ""), MAX_YAML_DEPTH).unwrap_err();
        assert_eq!((e.line, e.column), (5, 5));
        assert!(check_yaml_depth(src, MAX_YAML_DEPTH).is_ok(), "the depth check alone allows them");
        // Values equal to keys, and the same key in sibling maps, are fine.
        assert!(check_yaml("a: a\nb: [ {a: 1}, {a: 2} ]\nc: { a: b, b: a }\n", MAX_YAML_DEPTH).is_ok());
    }

    #[test]
    fn bad_utf8_is_located() {
        let e = decode_utf8(b"a: 1\nbc: \xff\n".to_vec()).unwrap_err();
        assert_eq!((e.offset, e.line, e.column, e.byte), (9, 2, 5, 0xff));
        assert!(e.to_string().contains("byte 9 (line 2, column 5)"), "{e}");
        assert_eq!(decode_utf8("é\n".as_bytes().to_vec()).unwrap(), "é\n");
    }

    #[test]
    fn deep_yaml_is_refused_quickly_with_its_position() {
        let src = format!("params:\n  x: {}1{}\n", "[".repeat(100_000), "]".repeat(100_000));
        let t = std::time::Instant::now();
        let e = check_yaml_depth(&src, MAX_YAML_DEPTH).unwrap_err();
        assert!(t.elapsed().as_secs_f64() < 1.0, "{:?}", t.elapsed());
        assert_eq!(e.line, 2);
        // The lexical bound counts the flow openers only: the 65th `[`.
        assert_eq!(e.column, 5 + 65);
        // Not a flow collection at the start: the parser's events count.
        let src = format!("params:\n  x: [1, {}1{}]\n", "[".repeat(61), "]".repeat(61));
        assert!(check_yaml_depth(&src, MAX_YAML_DEPTH).is_ok());
        let src = format!("params:\n  x: [1, {}1{}]\n", "[".repeat(62), "]".repeat(62));
        assert!(check_yaml_depth(&src, MAX_YAML_DEPTH).is_err());
        let block = format!("{}x\n", "- ".repeat(200));
        assert!(check_yaml_depth(&block, MAX_YAML_DEPTH).is_err());
        assert!(check_yaml_depth("a: [[1, 2], {b: [3]}]\n", MAX_YAML_DEPTH).is_ok());
        assert!(check_yaml_depth("a: [\n", MAX_YAML_DEPTH).is_ok(), "syntax errors are the parser's");
        // A syntax error before deep flow collections (found by the fuzzers, crates/*/tests/fuzz.rs: serde_yaml
        // took 10 s): the lexical bound still applies; comments and strings do not count.
        let bad = format!("a: 1\n b: 2\n{}", "{a: ".repeat(40_000));
        let e = check_yaml_depth(&bad, MAX_YAML_DEPTH).unwrap_err();
        assert_eq!((e.line, e.column), (3, 4 * 64 + 1));
        let nel = format!("# a comment\u{2028}{}", "{a: ".repeat(40_000));
        assert_eq!(check_yaml_depth(&nel, MAX_YAML_DEPTH).unwrap_err().line, 2);
        let quoted = format!("a: '{}'\nb: it's [{}]\n", "[".repeat(1000), "x".repeat(10));
        assert!(check_yaml_depth(&quoted, MAX_YAML_DEPTH).is_ok());
        let quiet = format!("a: 1\n b: 2 # {}\nc: \"{}\"\n", "[".repeat(1000), "{".repeat(1000));
        assert!(check_yaml_depth(&quiet, MAX_YAML_DEPTH).is_ok());
    }
}

/// `s` with every control character but newline and tab written as a visible escape
/// (`\u{1b}`): a run name, a path or a value from a file can then never move the cursor,
/// recolour the terminal or set its title when it is printed. DEL and the C1 controls
/// count as control characters (some terminals act on C1 alone).
pub fn terminal_safe(s: &str) -> std::borrow::Cow<'_, str> {
    let unsafe_char = |c: char| c.is_control() && c != '\n' && c != '\t';
    if !s.chars().any(unsafe_char) {
        return std::borrow::Cow::Borrowed(s);
    }
    let mut out = String::with_capacity(s.len() + 8);
    for c in s.chars() {
        if unsafe_char(c) {
            out.push_str(&format!("\\u{{{:x}}}", c as u32));
        } else {
            out.push(c);
        }
    }
    std::borrow::Cow::Owned(out)
}

#[cfg(test)]
mod terminal_tests {
    use super::terminal_safe;

    #[test]
    fn escapes_controls_but_keeps_lines_and_tabs() {
        assert_eq!(terminal_safe("plain\tline\n"), "plain\tline\n");
        assert_eq!(terminal_safe("a\x1b]0;pwned\x07b"), "a\\u{1b}]0;pwned\\u{7}b");
        assert_eq!(terminal_safe("cr\rdel\x7fc1\u{9b}"), "cr\\u{d}del\\u{7f}c1\\u{9b}");
    }
}

/// `s` with the password of every `scheme://user:password@host` in it replaced by `***`
/// (a URL without a password keeps its user): remote URLs and the errors that quote them
/// are printed and stored in run records, and an endpoint may carry its credentials.
pub fn redact_credentials(s: &str) -> std::borrow::Cow<'_, str> {
    if !s.contains("://") {
        return std::borrow::Cow::Borrowed(s);
    }
    let mut out = String::with_capacity(s.len());
    let mut rest = s;
    let mut changed = false;
    while let Some(i) = rest.find("://") {
        let (head, tail) = rest.split_at(i + 3);
        out.push_str(head);
        // The authority ends at the first '/', '?', '#', quote or space.
        let end = tail.find(|c: char| matches!(c, '/' | '?' | '#' | '"' | '\'' | '`') || c.is_whitespace());
        let authority = &tail[..end.unwrap_or(tail.len())];
        match authority.rfind('@') {
            Some(at) => {
                let userinfo = &authority[..at];
                let user = userinfo.split_once(':').map_or(userinfo, |(u, _)| u);
                if userinfo.contains(':') {
                    out.push_str(user);
                    out.push_str(":***");
                    changed = true;
                } else {
                    out.push_str(userinfo);
                }
                out.push_str(&authority[at..]);
            }
            None => out.push_str(authority),
        }
        rest = &tail[authority.len()..];
    }
    out.push_str(rest);
    if changed {
        std::borrow::Cow::Owned(out)
    } else {
        std::borrow::Cow::Borrowed(s)
    }
}

#[cfg(test)]
mod redact_tests {
    use super::redact_credentials;

    #[test]
    fn passwords_in_urls_are_replaced() {
        assert_eq!(
            redact_credentials("GET http://GK1:s3cr3t@127.0.0.1:3900/b/k failed"),
            "GET http://GK1:***@127.0.0.1:3900/b/k failed"
        );
        assert_eq!(redact_credentials("s3://bucket/prefix"), "s3://bucket/prefix");
        assert_eq!(
            redact_credentials("ftp://user@host/x and https://a:b:c@h"),
            "ftp://user@host/x and https://a:***@h"
        );
        assert_eq!(redact_credentials("no url here: a:b@c"), "no url here: a:b@c");
    }
}
