//! A small, safe expression language for rule settings: numbers, named quantities,
//! `+ - * / ^` (power binds tightest and is right-associative; unary minus binds looser
//! than power, so `-2^2` is -4 as in mathematics), parentheses and a fixed set of
//! functions (`sqrt ln log10 exp abs min max pow`). There are no side effects, no loops and
//! nothing to call outside this module, so a rules file cannot run code.
//!
//! Evaluation never yields infinities or NaN: division by zero and any operation whose
//! result is not a finite number (`sqrt(-1)`, `ln(0)`, overflow) is an error at the
//! column of the operator or function, because a mesh setting of `inf` has no meaning.

use indexmap::IndexMap;
use std::fmt;

/// Functions and their arity (`None`: two or more arguments).
const FUNCTIONS: [(&str, Option<usize>); 8] = [
    ("sqrt", Some(1)),
    ("ln", Some(1)),
    ("log10", Some(1)),
    ("exp", Some(1)),
    ("abs", Some(1)),
    ("pow", Some(2)),
    ("min", None),
    ("max", None),
];

/// An error in an expression, at a 1-based character column of its source.
#[derive(Debug, Clone, PartialEq)]
pub struct ExprError {
    pub column: usize,
    pub kind: ExprErrorKind,
}

#[derive(Debug, Clone, PartialEq)]
pub enum ExprErrorKind {
    UnexpectedChar(char),
    BadNumber(String),
    UnexpectedEnd,
    UnexpectedToken(String),
    UnclosedParen,
    UnknownFunction { name: String, suggestion: Option<String> },
    Arity { name: String, expected: String, got: usize },
    UnknownVariable { name: String, suggestion: Option<String> },
    DivisionByZero,
    NotFinite(String),
    TooDeep(usize),
}

impl fmt::Display for ExprErrorKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let hint = |s: &Option<String>| s.as_ref().map(|s| format!(" (did you mean `{s}`?)")).unwrap_or_default();
        match self {
            Self::UnexpectedChar(c) => write!(f, "unexpected character `{c}`"),
            Self::BadNumber(s) => write!(f, "malformed number `{s}`"),
            Self::UnexpectedEnd => write!(f, "unexpected end of expression"),
            Self::UnexpectedToken(t) => write!(f, "unexpected `{t}`"),
            Self::UnclosedParen => write!(f, "`(` is never closed"),
            Self::UnknownFunction { name, suggestion } => {
                let known: Vec<&str> = FUNCTIONS.iter().map(|f| f.0).collect();
                write!(f, "unknown function `{name}`{}; known: {}", hint(suggestion), known.join(", "))
            }
            Self::Arity { name, expected, got } => write!(f, "`{name}` takes {expected}, got {got}"),
            Self::UnknownVariable { name, suggestion } => write!(f, "unknown variable `{name}`{}", hint(suggestion)),
            Self::DivisionByZero => write!(f, "division by zero"),
            Self::NotFinite(what) => write!(f, "{what} is not a finite number"),
            Self::TooDeep(n) => write!(f, "the expression nests more than {n} deep; split it into `vars`"),
        }
    }
}

impl fmt::Display for ExprError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} at column {}", self.kind, self.column)
    }
}

impl std::error::Error for ExprError {}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BinOp {
    Add,
    Sub,
    Mul,
    Div,
    Pow,
}

/// A parsed expression; `column`s point into its source for error messages.
#[derive(Debug, Clone, PartialEq)]
pub enum Expr {
    Num(f64),
    Var { name: String, column: usize },
    Neg(Box<Expr>),
    Bin { op: BinOp, lhs: Box<Expr>, rhs: Box<Expr>, column: usize },
    Call { name: String, args: Vec<Expr>, column: usize },
}

#[derive(Debug, Clone, PartialEq)]
enum Tok {
    Num(f64),
    Ident(String),
    Sym(char),
}

/// Splits `src` into tokens, each with its 1-based character column.
fn tokenize(src: &str) -> Result<Vec<(Tok, usize)>, ExprError> {
    let chars: Vec<char> = src.chars().collect();
    let mut out = vec![];
    let mut i = 0;
    while i < chars.len() {
        let c = chars[i];
        let column = i + 1;
        if c.is_whitespace() {
            i += 1;
        } else if c.is_ascii_digit() || (c == '.' && chars.get(i + 1).is_some_and(|d| d.is_ascii_digit())) {
            let start = i;
            while i < chars.len() && (chars[i].is_ascii_digit() || chars[i] == '.') {
                i += 1;
            }
            // An exponent only when digits follow, so `2e` reads as a malformed number.
            if i < chars.len() && (chars[i] == 'e' || chars[i] == 'E') {
                i += 1;
                if i < chars.len() && (chars[i] == '+' || chars[i] == '-') {
                    i += 1;
                }
                while i < chars.len() && chars[i].is_ascii_digit() {
                    i += 1;
                }
            }
            let text: String = chars[start..i].iter().collect();
            // A letter glued to a number (`2x`) is a typo, not an implicit product.
            if i < chars.len() && (chars[i].is_alphanumeric() || chars[i] == '_') {
                let mut j = i;
                while j < chars.len() && (chars[j].is_alphanumeric() || chars[j] == '_') {
                    j += 1;
                }
                let text: String = chars[start..j].iter().collect();
                return Err(ExprError { column, kind: ExprErrorKind::BadNumber(text) });
            }
            let v: f64 =
                text.parse().map_err(|_| ExprError { column, kind: ExprErrorKind::BadNumber(text.clone()) })?;
            if !v.is_finite() {
                return Err(ExprError { column, kind: ExprErrorKind::NotFinite(format!("`{text}`")) });
            }
            out.push((Tok::Num(v), column));
        } else if c.is_alphabetic() || c == '_' {
            let start = i;
            while i < chars.len() && (chars[i].is_alphanumeric() || chars[i] == '_') {
                i += 1;
            }
            out.push((Tok::Ident(chars[start..i].iter().collect()), column));
        } else if "+-*/^(),".contains(c) {
            out.push((Tok::Sym(c), column));
            i += 1;
        } else {
            return Err(ExprError { column, kind: ExprErrorKind::UnexpectedChar(c) });
        }
    }
    Ok(out)
}

struct Parser {
    toks: Vec<(Tok, usize)>,
    at: usize,
    /// Column just past the end of the source, for "unexpected end" errors.
    end: usize,
    /// How many `binary` calls are active (the parser's recursion depth).
    nest: usize,
}

/// The deepest expression accepted: parentheses, unary signs, calls and operator chains
/// all count. Parsing and evaluation recurse over the tree, so a hostile depth (20,000
/// parentheses) would overflow the stack; real rule expressions stay under 10.
pub const MAX_DEPTH: usize = 100;

// Binding powers: + - 1, * / 2, unary minus 3, ^ 4 (right-associative).
const PREC_UNARY: u8 = 3;
const PREC_POW: u8 = 4;

impl Parser {
    fn peek(&self) -> Option<&(Tok, usize)> {
        self.toks.get(self.at)
    }

    fn err_here(&self) -> ExprError {
        match self.peek() {
            None => ExprError { column: self.end, kind: ExprErrorKind::UnexpectedEnd },
            Some((t, c)) => ExprError { column: *c, kind: ExprErrorKind::UnexpectedToken(tok_text(t)) },
        }
    }

    /// An operator, paren or call would nest the expression deeper than [`MAX_DEPTH`].
    fn too_deep(&self, column: usize) -> ExprError {
        ExprError { column, kind: ExprErrorKind::TooDeep(MAX_DEPTH) }
    }

    /// Column of the next token (or the end), for depth errors.
    fn column_here(&self) -> usize {
        self.peek().map(|t| t.1).unwrap_or(self.end)
    }

    /// A binary expression of operators binding at least `min_prec`, with its tree depth.
    /// Every recursion of the parser passes through here, so `nest` bounds the stack.
    fn binary(&mut self, min_prec: u8) -> Result<(Expr, usize), ExprError> {
        self.nest += 1;
        if self.nest > MAX_DEPTH {
            return Err(self.too_deep(self.column_here()));
        }
        let r = self.binary_inner(min_prec);
        self.nest -= 1;
        r
    }

    fn binary_inner(&mut self, min_prec: u8) -> Result<(Expr, usize), ExprError> {
        let (mut lhs, mut depth) = self.prefix()?;
        while let Some((Tok::Sym(c), column)) = self.peek().cloned() {
            let (op, prec, right_assoc) = match c {
                '+' => (BinOp::Add, 1, false),
                '-' => (BinOp::Sub, 1, false),
                '*' => (BinOp::Mul, 2, false),
                '/' => (BinOp::Div, 2, false),
                '^' => (BinOp::Pow, PREC_POW, true),
                _ => break,
            };
            if prec < min_prec {
                break;
            }
            self.at += 1;
            let (rhs, rd) = self.binary(if right_assoc { prec } else { prec + 1 })?;
            depth = depth.max(rd) + 1;
            if depth > MAX_DEPTH {
                return Err(self.too_deep(column));
            }
            lhs = Expr::Bin { op, lhs: Box::new(lhs), rhs: Box::new(rhs), column };
        }
        Ok((lhs, depth))
    }

    fn prefix(&mut self) -> Result<(Expr, usize), ExprError> {
        match self.peek().cloned() {
            Some((Tok::Sym('-'), column)) => {
                self.at += 1;
                let (e, d) = self.binary(PREC_UNARY)?;
                if d + 1 > MAX_DEPTH {
                    return Err(self.too_deep(column));
                }
                Ok((Expr::Neg(Box::new(e)), d + 1))
            }
            Some((Tok::Sym('+'), _)) => {
                self.at += 1;
                self.binary(PREC_UNARY)
            }
            _ => self.primary(),
        }
    }

    fn primary(&mut self) -> Result<(Expr, usize), ExprError> {
        let Some((tok, column)) = self.peek().cloned() else { return Err(self.err_here()) };
        match tok {
            Tok::Num(v) => {
                self.at += 1;
                Ok((Expr::Num(v), 1))
            }
            Tok::Ident(name) => {
                self.at += 1;
                if !matches!(self.peek(), Some((Tok::Sym('('), _))) {
                    return Ok((Expr::Var { name, column }, 1));
                }
                self.at += 1;
                let mut args = vec![];
                let mut depth = 1;
                if matches!(self.peek(), Some((Tok::Sym(')'), _))) {
                    self.at += 1;
                } else {
                    loop {
                        let (a, d) = self.binary(1)?;
                        args.push(a);
                        depth = depth.max(d + 1);
                        match self.peek() {
                            Some((Tok::Sym(','), _)) => self.at += 1,
                            Some((Tok::Sym(')'), _)) => {
                                self.at += 1;
                                break;
                            }
                            None => {
                                return Err(ExprError {
                                    column: column + name.chars().count(),
                                    kind: ExprErrorKind::UnclosedParen,
                                })
                            }
                            Some(_) => return Err(self.err_here()),
                        }
                    }
                }
                if depth > MAX_DEPTH {
                    return Err(self.too_deep(column));
                }
                check_call(&name, args.len(), column)?;
                Ok((Expr::Call { name, args, column }, depth))
            }
            Tok::Sym('(') => {
                self.at += 1;
                let inner = self.binary(1)?;
                match self.peek() {
                    Some((Tok::Sym(')'), _)) => {
                        self.at += 1;
                        Ok(inner)
                    }
                    None => Err(ExprError { column, kind: ExprErrorKind::UnclosedParen }),
                    Some(_) => Err(self.err_here()),
                }
            }
            Tok::Sym(_) => Err(self.err_here()),
        }
    }
}

fn tok_text(t: &Tok) -> String {
    match t {
        Tok::Num(v) => v.to_string(),
        Tok::Ident(s) => s.clone(),
        Tok::Sym(c) => c.to_string(),
    }
}

fn check_call(name: &str, got: usize, column: usize) -> Result<(), ExprError> {
    let Some((_, arity)) = FUNCTIONS.iter().find(|f| f.0 == name) else {
        let suggestion = hangar_util::suggest::did_you_mean(name, FUNCTIONS.iter().map(|f| f.0));
        return Err(ExprError { column, kind: ExprErrorKind::UnknownFunction { name: name.into(), suggestion } });
    };
    let ok = match arity {
        Some(n) => got == *n,
        None => got >= 2,
    };
    if ok {
        return Ok(());
    }
    let expected = match arity {
        Some(1) => "1 argument".to_string(),
        Some(n) => format!("{n} arguments"),
        None => "2 or more arguments".to_string(),
    };
    Err(ExprError { column, kind: ExprErrorKind::Arity { name: name.into(), expected, got } })
}

/// Parses an expression.
pub fn parse(src: &str) -> Result<Expr, ExprError> {
    let toks = tokenize(src)?;
    let mut p = Parser { toks, at: 0, end: src.chars().count() + 1, nest: 0 };
    let (e, _) = p.binary(1)?;
    if p.peek().is_some() {
        return Err(p.err_here());
    }
    Ok(e)
}

/// Parses and evaluates `src` in one go.
pub fn eval_str(src: &str, vars: &IndexMap<String, f64>) -> Result<f64, ExprError> {
    parse(src)?.eval(vars)
}

impl Expr {
    /// The value of the expression with the named quantities of `vars`.
    pub fn eval(&self, vars: &IndexMap<String, f64>) -> Result<f64, ExprError> {
        match self {
            Expr::Num(v) => Ok(*v),
            Expr::Var { name, column } => vars.get(name).copied().ok_or_else(|| {
                let suggestion = hangar_util::suggest::did_you_mean(name, vars.keys().map(String::as_str));
                ExprError { column: *column, kind: ExprErrorKind::UnknownVariable { name: name.clone(), suggestion } }
            }),
            Expr::Neg(e) => Ok(-e.eval(vars)?),
            Expr::Bin { op, lhs, rhs, column } => {
                let (a, b) = (lhs.eval(vars)?, rhs.eval(vars)?);
                let (v, what) = match op {
                    BinOp::Add => (a + b, "the sum"),
                    BinOp::Sub => (a - b, "the difference"),
                    BinOp::Mul => (a * b, "the product"),
                    BinOp::Div if b == 0.0 => {
                        return Err(ExprError { column: *column, kind: ExprErrorKind::DivisionByZero })
                    }
                    BinOp::Div => (a / b, "the quotient"),
                    BinOp::Pow => (a.powf(b), "the power"),
                };
                finite(v, what, *column)
            }
            Expr::Call { name, args, column } => {
                let xs = args.iter().map(|a| a.eval(vars)).collect::<Result<Vec<_>, _>>()?;
                let v = match name.as_str() {
                    "sqrt" => xs[0].sqrt(),
                    "ln" => xs[0].ln(),
                    "log10" => xs[0].log10(),
                    "exp" => xs[0].exp(),
                    "abs" => xs[0].abs(),
                    "pow" => xs[0].powf(xs[1]),
                    "min" => xs.iter().copied().fold(f64::INFINITY, f64::min),
                    "max" => xs.iter().copied().fold(f64::NEG_INFINITY, f64::max),
                    // parse() admits only the functions above.
                    _ => f64::NAN,
                };
                finite(v, &format!("`{name}(...)`"), *column)
            }
        }
    }

    /// The named quantities the expression uses, each with the column of its first use.
    pub fn variables(&self) -> Vec<(String, usize)> {
        let mut out: Vec<(String, usize)> = vec![];
        self.collect(&mut out);
        out
    }

    fn collect(&self, out: &mut Vec<(String, usize)>) {
        match self {
            Expr::Num(_) => {}
            Expr::Var { name, column } => {
                if !out.iter().any(|(n, _)| n == name) {
                    out.push((name.clone(), *column));
                }
            }
            Expr::Neg(e) => e.collect(out),
            Expr::Bin { lhs, rhs, .. } => {
                lhs.collect(out);
                rhs.collect(out);
            }
            Expr::Call { args, .. } => args.iter().for_each(|a| a.collect(out)),
        }
    }
}

fn finite(v: f64, what: &str, column: usize) -> Result<f64, ExprError> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(ExprError { column, kind: ExprErrorKind::NotFinite(what.to_string()) })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ev(s: &str) -> f64 {
        eval_str(s, &IndexMap::new()).unwrap()
    }

    #[test]
    fn numbers_and_precedence() {
        assert_eq!(ev("1 + 2 * 3"), 7.0);
        assert_eq!(ev("(1 + 2) * 3"), 9.0);
        assert_eq!(ev("10 - 4 - 3"), 3.0);
        assert_eq!(ev("8 / 4 / 2"), 1.0);
        assert_eq!(ev(".5e1 + 4.7E-6 * 0"), 5.0);
    }

    #[test]
    fn power_is_right_associative_and_binds_above_unary_minus() {
        assert_eq!(ev("2 ^ 3 ^ 2"), 512.0);
        assert_eq!(ev("-2 ^ 2"), -4.0);
        assert_eq!(ev("(-2) ^ 2"), 4.0);
        assert_eq!(ev("2 ^ -1"), 0.5);
        assert_eq!(ev("- -3"), 3.0);
        assert_eq!(ev("2 * -3"), -6.0);
    }

    #[test]
    fn glued_letters_are_a_malformed_number() {
        let e = parse("1 + 2x").unwrap_err();
        assert_eq!(e.column, 5);
        assert!(matches!(e.kind, ExprErrorKind::BadNumber(_)));
    }

    #[test]
    fn arity_is_checked_when_parsing() {
        let e = parse("pow(2)").unwrap_err();
        assert!(e.to_string().contains("`pow` takes 2 arguments, got 1"), "{e}");
        assert!(parse("min(1)").is_err());
        assert!(parse("max(1, 2, 3)").is_ok());
    }

    #[test]
    fn deep_nesting_is_an_error_at_its_column() {
        let n = 20_000;
        let parens = format!("{}1{}", "(".repeat(n), ")".repeat(n));
        let e = parse(&parens).unwrap_err();
        assert_eq!(e.kind, ExprErrorKind::TooDeep(MAX_DEPTH));
        assert_eq!(e.column, MAX_DEPTH + 1, "the paren that crosses the limit");
        let minus = format!("{}1", "-".repeat(200_000));
        let e = parse(&minus).unwrap_err();
        assert!(e.to_string().contains("nests more than 100 deep") && e.to_string().ends_with("at column 101"), "{e}");
        // Long operator chains make deep trees too (evaluation recurses over them).
        let chain = vec!["1"; 200_000].join("+");
        assert_eq!(parse(&chain).unwrap_err().kind, ExprErrorKind::TooDeep(MAX_DEPTH));
        let pow = vec!["1"; 200_000].join("^");
        assert_eq!(parse(&pow).unwrap_err().kind, ExprErrorKind::TooDeep(MAX_DEPTH));
        let call = format!("{}1{}", "abs(".repeat(20_000), ")".repeat(20_000));
        assert_eq!(parse(&call).unwrap_err().kind, ExprErrorKind::TooDeep(MAX_DEPTH));
        let ok = format!("{}1{}", "(".repeat(50), ")".repeat(50));
        assert_eq!(ev(&ok), 1.0);
        assert_eq!(ev(&vec!["1"; 50].join(" + ")), 50.0);
    }

    #[test]
    fn non_finite_literals_are_refused() {
        let e = parse("2 * 1e400").unwrap_err();
        assert_eq!(e.column, 5);
        assert!(e.to_string().contains("`1e400` is not a finite number"), "{e}");
    }

    #[test]
    fn variables_are_listed_once() {
        let e = parse("a + b * a").unwrap();
        assert_eq!(e.variables(), vec![("a".into(), 1), ("b".into(), 5)]);
    }
}
