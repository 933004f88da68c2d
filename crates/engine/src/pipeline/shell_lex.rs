//! The small shell lexer behind a template's quoting check: over a command's literal
//! parts, with each `${...}` reference a hole, it tells for every hole whether it stands
//! outside quotes, inside double quotes (or an unquoted here-document body), inside
//! arithmetic, or where the shell would expand nothing (single quotes, `$'...'`, a quoted
//! here-document, a delimiter) or a backslash would escape it.

/// How a reference in a shell command is expanded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Quoting {
    /// Outside quotes (also inside `$(...)`, backticks, `${x:-...}`): `"${HANGAR_REF_0}"`.
    Bare,
    /// Inside double quotes or an unquoted here-document body: `${HANGAR_REF_0}`.
    Double,
    /// Inside arithmetic `$((...))`: `${HANGAR_REF_0}`, and the value must be an integer
    /// (bash evaluates `a[$(cmd)]` in arithmetic; an integer is only a number).
    Arith,
}

#[derive(Debug, Clone, PartialEq)]
pub(super) enum Refusal {
    Single,
    AnsiC,
    QuotedHeredoc(String),
    Delimiter,
    Escaped,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Atom {
    C(char),
    /// The k-th reference.
    Hole(usize),
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Frame {
    /// `$( ... )`, with the depth of plain parentheses inside.
    Sub(u32),
    /// `${ ... }`, inside double quotes or not.
    Param {
        dq: bool,
    },
    /// `$(( ... ))`, with the depth of parentheses inside.
    Arith(u32),
    Double,
    Single,
    AnsiC,
    Comment,
    /// The body of the here-document `docs[i]`.
    Here(usize),
}

struct Heredoc {
    delim: String,
    strip_tabs: bool,
    quoted: bool,
}

/// Assigns each hole of `atoms` its quoting (or refusal) in `out`. Backquoted command
/// substitutions are lexed again, recursively, after the shell's backslash removal.
pub(super) fn lex(atoms: &[Atom], out: &mut [Result<Quoting, Refusal>]) {
    use Atom::{Hole, C};
    let mut stack: Vec<Frame> = Vec::new();
    let mut docs: Vec<Heredoc> = Vec::new();
    let mut pending: std::collections::VecDeque<usize> = Default::default();
    let mut line_start = false;
    let mut i = 0;
    let at = |j: usize| atoms.get(j).copied();
    while i < atoms.len() {
        let top = stack.last().copied();
        if let (Some(Frame::Here(d)), true) = (top, line_start) {
            // Is this line the delimiter?
            let end = atoms[i..].iter().position(|a| *a == C('\n')).map(|e| i + e).unwrap_or(atoms.len());
            let text: Option<String> =
                atoms[i..end].iter().map(|a| if let C(c) = a { Some(*c) } else { None }).collect();
            let doc = &docs[d];
            let is_end = text.is_some_and(|t| {
                let t = if doc.strip_tabs { t.trim_start_matches('\t') } else { t.as_str() };
                t == doc.delim
            });
            if is_end {
                i = end + 1;
                stack.pop();
                if let Some(next) = pending.pop_front() {
                    stack.push(Frame::Here(next));
                }
                continue;
            }
        }
        line_start = false;
        let arith = stack
            .iter()
            .rev()
            .take_while(|f| !matches!(f, Frame::Sub(_) | Frame::Here(_)))
            .any(|f| matches!(f, Frame::Arith(_)));
        let a = atoms[i];
        if let Hole(k) = a {
            out[k] = match top {
                Some(Frame::Single) => Err(Refusal::Single),
                Some(Frame::AnsiC) => Err(Refusal::AnsiC),
                Some(Frame::Here(d)) if docs[d].quoted => Err(Refusal::QuotedHeredoc(docs[d].delim.clone())),
                _ if arith => Ok(Quoting::Arith),
                Some(Frame::Double) | Some(Frame::Param { dq: true }) | Some(Frame::Here(_)) => Ok(Quoting::Double),
                _ => Ok(Quoting::Bare),
            };
            i += 1;
            continue;
        }
        let C(c) = a else { unreachable!() };
        let dq_like = matches!(top, Some(Frame::Double) | Some(Frame::Param { dq: true }) | Some(Frame::Here(_)));
        match top {
            Some(Frame::Single) => {
                if c == '\'' {
                    stack.pop();
                }
                i += 1;
            }
            Some(Frame::AnsiC) => {
                match (c, at(i + 1)) {
                    ('\\', Some(Hole(k))) => {
                        out[k] = Err(Refusal::AnsiC);
                        i += 1;
                    }
                    ('\\', _) => i += 1,
                    ('\'', _) => {
                        stack.pop();
                    }
                    _ => {}
                }
                i += 1;
            }
            Some(Frame::Comment) => {
                if c == '\n' {
                    stack.pop();
                    newline(&mut stack, &mut pending, &mut line_start);
                }
                i += 1;
            }
            Some(Frame::Here(d)) if docs[d].quoted => {
                line_start = c == '\n';
                i += 1;
            }
            _ if dq_like => {
                let in_here = matches!(top, Some(Frame::Here(_)));
                match c {
                    '\\' => match at(i + 1) {
                        Some(Hole(k)) => {
                            out[k] = Err(Refusal::Escaped);
                            i += 2;
                        }
                        Some(C(n)) if "$`\\\n".contains(n) || (n == '"' && !in_here) => i += 2,
                        _ => i += 1,
                    },
                    '"' if top == Some(Frame::Double) => {
                        stack.pop();
                        i += 1;
                    }
                    '"' if !in_here => {
                        stack.push(Frame::Double);
                        i += 1;
                    }
                    '}' if matches!(top, Some(Frame::Param { .. })) => {
                        stack.pop();
                        i += 1;
                    }
                    '`' => i = backtick(atoms, i, !in_here, out),
                    '$' => i = dollar(atoms, i, true, &mut stack),
                    '\n' if in_here => {
                        line_start = true;
                        i += 1;
                    }
                    _ => i += 1,
                }
            }
            _ => {
                // Unquoted: the top level, `$(...)`, `${...}` outside double quotes, `$((...))`.
                let word_start = i == 0 || matches!(at(i - 1), Some(C(p)) if " \t\n;&|()<>".contains(p));
                match c {
                    '\\' => match at(i + 1) {
                        Some(Hole(k)) => {
                            out[k] = Err(Refusal::Escaped);
                            i += 2;
                        }
                        Some(_) => i += 2,
                        None => i += 1,
                    },
                    '\'' => {
                        stack.push(Frame::Single);
                        i += 1;
                    }
                    '"' => {
                        stack.push(Frame::Double);
                        i += 1;
                    }
                    '`' => i = backtick(atoms, i, false, out),
                    '$' => i = dollar(atoms, i, false, &mut stack),
                    '#' if word_start && matches!(top, None | Some(Frame::Sub(_))) => {
                        stack.push(Frame::Comment);
                        i += 1;
                    }
                    '(' => {
                        match stack.last_mut() {
                            Some(Frame::Sub(depth)) | Some(Frame::Arith(depth)) => *depth += 1,
                            _ => {}
                        }
                        i += 1;
                    }
                    ')' => {
                        match stack.last_mut() {
                            Some(Frame::Sub(0)) => {
                                stack.pop();
                            }
                            Some(Frame::Arith(0)) => {
                                stack.pop();
                                if at(i + 1) == Some(C(')')) {
                                    i += 1;
                                }
                            }
                            Some(Frame::Sub(depth)) | Some(Frame::Arith(depth)) => *depth -= 1,
                            _ => {}
                        }
                        i += 1;
                    }
                    '}' if matches!(top, Some(Frame::Param { .. })) => {
                        stack.pop();
                        i += 1;
                    }
                    '<' if at(i + 1) == Some(C('<')) && matches!(top, None | Some(Frame::Sub(_))) => {
                        i = heredoc_operator(atoms, i, &mut docs, &mut pending, out);
                    }
                    '\n' => {
                        newline(&mut stack, &mut pending, &mut line_start);
                        i += 1;
                    }
                    _ => i += 1,
                }
            }
        }
    }
}

/// An unquoted newline: the next pending here-document's body starts on the next line.
fn newline(stack: &mut Vec<Frame>, pending: &mut std::collections::VecDeque<usize>, line_start: &mut bool) {
    if let Some(d) = pending.pop_front() {
        stack.push(Frame::Here(d));
        *line_start = true;
    }
}

/// At `$` (index `i`): pushes the frame it opens, returns the index after it.
fn dollar(atoms: &[Atom], i: usize, in_dq: bool, stack: &mut Vec<Frame>) -> usize {
    use Atom::C;
    let at = |j: usize| atoms.get(j).copied();
    match (at(i + 1), at(i + 2)) {
        (Some(C('(')), Some(C('('))) => {
            stack.push(Frame::Arith(0));
            i + 3
        }
        (Some(C('(')), _) => {
            stack.push(Frame::Sub(0));
            i + 2
        }
        (Some(C('{')), _) => {
            stack.push(Frame::Param { dq: in_dq });
            i + 2
        }
        (Some(C('\'')), _) if !in_dq => {
            stack.push(Frame::AnsiC);
            i + 2
        }
        (Some(C('"')), _) if !in_dq => {
            stack.push(Frame::Double);
            i + 2
        }
        _ => i + 1,
    }
}

/// At an opening backquote (index `i`): lexes its content as the shell will (after removing
/// the backslashes before `$`, `` ` ``, `\\`, and `"` inside double quotes), returns the
/// index after the closing backquote.
fn backtick(atoms: &[Atom], i: usize, in_dq: bool, out: &mut [Result<Quoting, Refusal>]) -> usize {
    use Atom::C;
    let mut inner = Vec::new();
    let mut j = i + 1;
    while j < atoms.len() {
        match atoms[j] {
            C('`') => break,
            C('\\') => match atoms.get(j + 1) {
                Some(C(n)) if "$`\\".contains(*n) || (in_dq && *n == '"') => {
                    inner.push(C(*n));
                    j += 2;
                }
                _ => {
                    inner.push(C('\\'));
                    j += 1;
                }
            },
            a => {
                inner.push(a);
                j += 1;
            }
        }
    }
    lex(&inner, out);
    j + 1
}

/// At `<<` (index `i`): reads the delimiter word and registers the here-document, returns
/// the index after the word. `<<<` (a here-string) is skipped.
fn heredoc_operator(
    atoms: &[Atom],
    i: usize,
    docs: &mut Vec<Heredoc>,
    pending: &mut std::collections::VecDeque<usize>,
    out: &mut [Result<Quoting, Refusal>],
) -> usize {
    use Atom::{Hole, C};
    let mut j = i + 2;
    if atoms.get(j) == Some(&C('<')) {
        return j + 1;
    }
    let strip_tabs = atoms.get(j) == Some(&C('-'));
    if strip_tabs {
        j += 1;
    }
    while matches!(atoms.get(j), Some(C(' ')) | Some(C('\t'))) {
        j += 1;
    }
    let mut delim = String::new();
    let mut quoted = false;
    let mut quote: Option<char> = None;
    while let Some(&a) = atoms.get(j) {
        match (a, quote) {
            (Hole(k), _) => out[k] = Err(Refusal::Delimiter),
            (C(c), Some(q)) if c == q => quote = None,
            (C('\\'), Some('"')) | (C('\\'), None) => {
                quoted = true;
                if let Some(C(n)) = atoms.get(j + 1) {
                    delim.push(*n);
                    j += 1;
                }
            }
            (C(c), Some(_)) => delim.push(c),
            (C(c), None) if c == '\'' || c == '"' => {
                quoted = true;
                quote = Some(c);
            }
            (C(c), None) if " \t\n;&|<>()".contains(c) => break,
            (C(c), None) => delim.push(c),
        }
        j += 1;
    }
    if !delim.is_empty() || quoted {
        docs.push(Heredoc { delim, strip_tabs, quoted });
        pending.push_back(docs.len() - 1);
    }
    j
}
