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
    let mut lexer =
        Lexer { atoms, out, stack: Vec::new(), docs: Vec::new(), pending: Default::default(), line_start: false };
    let mut i = 0;
    while i < atoms.len() {
        i = lexer.step(i);
    }
}

/// The lexer's state between atoms: the open constructs, the here-documents met and
/// those whose bodies are still to come.
struct Lexer<'a, 'o> {
    atoms: &'a [Atom],
    out: &'o mut [Result<Quoting, Refusal>],
    stack: Vec<Frame>,
    docs: Vec<Heredoc>,
    pending: std::collections::VecDeque<usize>,
    line_start: bool,
}

impl Lexer<'_, '_> {
    fn at(&self, j: usize) -> Option<Atom> {
        self.atoms.get(j).copied()
    }

    /// Lexes the atom at `i` in the state the frame on top gives it; returns the index of
    /// the next atom to lex.
    fn step(&mut self, i: usize) -> usize {
        use Atom::{Hole, C};
        let top = self.stack.last().copied();
        if let (Some(Frame::Here(d)), true) = (top, self.line_start) {
            if let Some(next) = self.heredoc_end(d, i) {
                return next;
            }
        }
        self.line_start = false;
        let c = match self.atoms[i] {
            Hole(k) => {
                self.out[k] = self.hole_quoting(top);
                return i + 1;
            }
            C(c) => c,
        };
        let dq_like = matches!(top, Some(Frame::Double) | Some(Frame::Param { dq: true }) | Some(Frame::Here(_)));
        match top {
            Some(Frame::Single) => {
                if c == '\'' {
                    self.stack.pop();
                }
                i + 1
            }
            Some(Frame::AnsiC) => self.ansi_c(c, i),
            Some(Frame::Comment) => {
                if c == '\n' {
                    self.stack.pop();
                    self.newline();
                }
                i + 1
            }
            Some(Frame::Here(d)) if self.docs[d].quoted => {
                self.line_start = c == '\n';
                i + 1
            }
            _ if dq_like => self.double_like(c, i, top),
            _ => self.unquoted(c, i, top),
        }
    }

    /// At the start of a line of the body of here-document `d` (index `i`): when the line is
    /// its delimiter, closes it (opening the next pending one) and returns the index after
    /// the line.
    fn heredoc_end(&mut self, d: usize, i: usize) -> Option<usize> {
        use Atom::C;
        let atoms = self.atoms;
        let end = atoms[i..].iter().position(|a| *a == C('\n')).map(|e| i + e).unwrap_or(atoms.len());
        let text: Option<String> = atoms[i..end].iter().map(|a| if let C(c) = a { Some(*c) } else { None }).collect();
        let doc = &self.docs[d];
        let is_end = text.is_some_and(|t| {
            let t = if doc.strip_tabs { t.trim_start_matches('\t') } else { t.as_str() };
            t == doc.delim
        });
        if !is_end {
            return None;
        }
        self.stack.pop();
        if let Some(next) = self.pending.pop_front() {
            self.stack.push(Frame::Here(next));
        }
        Some(end + 1)
    }

    /// How a reference under `top` is expanded, or why it cannot be.
    fn hole_quoting(&self, top: Option<Frame>) -> Result<Quoting, Refusal> {
        let arith = self
            .stack
            .iter()
            .rev()
            .take_while(|f| !matches!(f, Frame::Sub(_) | Frame::Here(_)))
            .any(|f| matches!(f, Frame::Arith(_)));
        match top {
            Some(Frame::Single) => Err(Refusal::Single),
            Some(Frame::AnsiC) => Err(Refusal::AnsiC),
            Some(Frame::Here(d)) if self.docs[d].quoted => Err(Refusal::QuotedHeredoc(self.docs[d].delim.clone())),
            _ if arith => Ok(Quoting::Arith),
            Some(Frame::Double) | Some(Frame::Param { dq: true }) | Some(Frame::Here(_)) => Ok(Quoting::Double),
            _ => Ok(Quoting::Bare),
        }
    }

    /// Inside `$'...'`: a backslash escapes the next atom (a reference there is refused).
    fn ansi_c(&mut self, c: char, mut i: usize) -> usize {
        match (c, self.at(i + 1)) {
            ('\\', Some(Atom::Hole(k))) => {
                self.out[k] = Err(Refusal::AnsiC);
                i += 1;
            }
            ('\\', _) => i += 1,
            ('\'', _) => {
                self.stack.pop();
            }
            _ => {}
        }
        i + 1
    }

    /// Inside double quotes, `${...}` within them, or an unquoted here-document body.
    fn double_like(&mut self, c: char, i: usize, top: Option<Frame>) -> usize {
        use Atom::{Hole, C};
        let in_here = matches!(top, Some(Frame::Here(_)));
        match c {
            '\\' => match self.at(i + 1) {
                Some(Hole(k)) => {
                    self.out[k] = Err(Refusal::Escaped);
                    i + 2
                }
                Some(C(n)) if "$`\\\n".contains(n) || (n == '"' && !in_here) => i + 2,
                _ => i + 1,
            },
            '"' if top == Some(Frame::Double) => {
                self.stack.pop();
                i + 1
            }
            '"' if !in_here => {
                self.stack.push(Frame::Double);
                i + 1
            }
            '}' if matches!(top, Some(Frame::Param { .. })) => {
                self.stack.pop();
                i + 1
            }
            '`' => backtick(self.atoms, i, !in_here, self.out),
            '$' => dollar(self.atoms, i, true, &mut self.stack),
            '\n' if in_here => {
                self.line_start = true;
                i + 1
            }
            _ => i + 1,
        }
    }

    /// Unquoted: the top level, `$(...)`, `${...}` outside double quotes, `$((...))`.
    fn unquoted(&mut self, c: char, i: usize, top: Option<Frame>) -> usize {
        use Atom::{Hole, C};
        let word_start = i == 0 || matches!(self.at(i - 1), Some(C(p)) if " \t\n;&|()<>".contains(p));
        match c {
            '\\' => match self.at(i + 1) {
                Some(Hole(k)) => {
                    self.out[k] = Err(Refusal::Escaped);
                    i + 2
                }
                Some(_) => i + 2,
                None => i + 1,
            },
            '\'' => {
                self.stack.push(Frame::Single);
                i + 1
            }
            '"' => {
                self.stack.push(Frame::Double);
                i + 1
            }
            '`' => backtick(self.atoms, i, false, self.out),
            '$' => dollar(self.atoms, i, false, &mut self.stack),
            '#' if word_start && matches!(top, None | Some(Frame::Sub(_))) => {
                self.stack.push(Frame::Comment);
                i + 1
            }
            '(' => {
                if let Some(Frame::Sub(depth)) | Some(Frame::Arith(depth)) = self.stack.last_mut() {
                    *depth += 1;
                }
                i + 1
            }
            ')' => self.close_paren(i),
            '}' if matches!(top, Some(Frame::Param { .. })) => {
                self.stack.pop();
                i + 1
            }
            '<' if self.at(i + 1) == Some(C('<')) && matches!(top, None | Some(Frame::Sub(_))) => {
                heredoc_operator(self.atoms, i, &mut self.docs, &mut self.pending, self.out)
            }
            '\n' => {
                self.newline();
                i + 1
            }
            _ => i + 1,
        }
    }

    /// An unquoted `)` (index `i`): closes `$(...)` or `$((...))` (both its parentheses),
    /// or one level of plain parentheses inside them.
    fn close_paren(&mut self, mut i: usize) -> usize {
        match self.stack.last_mut() {
            Some(Frame::Sub(0)) => {
                self.stack.pop();
            }
            Some(Frame::Arith(0)) => {
                self.stack.pop();
                if self.at(i + 1) == Some(Atom::C(')')) {
                    i += 1;
                }
            }
            Some(Frame::Sub(depth)) | Some(Frame::Arith(depth)) => *depth -= 1,
            _ => {}
        }
        i + 1
    }

    /// An unquoted newline: the next pending here-document's body starts on the next line.
    fn newline(&mut self) {
        if let Some(d) = self.pending.pop_front() {
            self.stack.push(Frame::Here(d));
            self.line_start = true;
        }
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
