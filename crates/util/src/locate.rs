//! Maps a field path (`stages.b.outs[0]`) to its line and column in the YAML source.
//!
//! serde_yaml reports positions only for its own parse errors; semantic errors found after
//! deserialisation (a cycle, a missing dep) still need to point at the file, so the source is
//! walked once more with yaml-rust2's marked event parser.

use std::collections::HashMap;
use yaml_rust2::parser::{Event, MarkedEventReceiver, Parser};
use yaml_rust2::scanner::Marker;

/// A 1-based line and column.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct Pos {
    pub line: usize,
    pub column: usize,
}

/// Positions of every mapping key and sequence element, by field path.
#[derive(Debug, Default, Clone)]
pub struct Locator {
    positions: HashMap<String, Pos>,
    /// Where each mapping value starts (a key's position is in `positions`).
    values: HashMap<String, Pos>,
    /// Keys given twice in one mapping, in file order: serde keeps the last one silently.
    pub duplicates: Vec<Duplicate>,
}

/// A mapping key that appears again in the same mapping.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Duplicate {
    pub path: String,
    pub first: Pos,
    pub again: Pos,
}

enum Frame {
    Map { path: String, pending_key: Option<String>, expect_key: bool, keys: HashMap<String, Pos> },
    Seq { path: String, index: usize },
}

struct Walker {
    stack: Vec<Frame>,
    out: HashMap<String, Pos>,
    values: HashMap<String, Pos>,
    duplicates: Vec<Duplicate>,
}

fn join(parent: &str, key: &str) -> String {
    if parent.is_empty() {
        key.to_string()
    } else {
        format!("{parent}.{key}")
    }
}

impl Walker {
    /// The path of the node that starts now (a value), recording its position.
    fn value_path(&mut self, mark: Marker) -> Option<String> {
        match self.stack.last_mut() {
            None => Some(String::new()),
            Some(Frame::Map { path, pending_key, expect_key, .. }) => {
                let key = pending_key.take()?;
                *expect_key = true;
                let p = join(path, &key);
                self.values.entry(p.clone()).or_insert(Pos { line: mark.line(), column: mark.col() + 1 });
                Some(p)
            }
            Some(Frame::Seq { path, index }) => {
                let p = format!("{path}[{index}]");
                *index += 1;
                let pos = Pos { line: mark.line(), column: mark.col() + 1 };
                self.out.entry(p.clone()).or_insert(pos);
                Some(p)
            }
        }
    }
}

impl MarkedEventReceiver for Walker {
    fn on_event(&mut self, ev: Event, mark: Marker) {
        match ev {
            Event::Scalar(text, ..) => {
                if let Some(Frame::Map { path, pending_key, expect_key, keys }) = self.stack.last_mut() {
                    if *expect_key {
                        let full = join(path, &text);
                        let pos = Pos { line: mark.line(), column: mark.col() + 1 };
                        if let Some(first) = keys.get(&text) {
                            self.duplicates.push(Duplicate { path: full.clone(), first: *first, again: pos });
                        } else {
                            keys.insert(text.clone(), pos);
                        }
                        self.out.entry(full).or_insert(pos);
                        *pending_key = Some(text);
                        *expect_key = false;
                        return;
                    }
                }
                self.value_path(mark);
            }
            Event::Alias(_) => {
                self.value_path(mark);
            }
            Event::MappingStart(..) => {
                let path = self.value_path(mark).unwrap_or_default();
                self.stack.push(Frame::Map { path, pending_key: None, expect_key: true, keys: HashMap::new() });
            }
            Event::SequenceStart(..) => {
                let path = self.value_path(mark).unwrap_or_default();
                self.stack.push(Frame::Seq { path, index: 0 });
            }
            Event::MappingEnd | Event::SequenceEnd => {
                self.stack.pop();
            }
            _ => {}
        }
    }
}

impl Locator {
    /// Walks `source`; a source that does not parse yields an empty locator (serde_yaml
    /// reports the parse error with its own position).
    pub fn new(source: &str) -> Locator {
        let mut walker =
            Walker { stack: Vec::new(), out: HashMap::new(), values: HashMap::new(), duplicates: Vec::new() };
        let mut parser = Parser::new_from_str(source);
        if parser.load(&mut walker, false).is_err() {
            return Locator::default();
        }
        Locator { positions: walker.out, values: walker.values, duplicates: walker.duplicates }
    }

    /// Where the value at `path` starts (for an error in the value, not its key), else
    /// [`find`](Self::find)'s answer.
    pub fn find_value(&self, path: &str) -> Option<Pos> {
        let mut p = path;
        loop {
            if let Some(pos) = self.values.get(p).or_else(|| self.positions.get(p)) {
                return Some(*pos);
            }
            let cut = p.rfind(['.', '['])?;
            p = &p[..cut];
        }
    }

    /// The position of `path`, or of its nearest ancestor that has one.
    pub fn find(&self, path: &str) -> Option<Pos> {
        let mut p = path;
        loop {
            if let Some(pos) = self.positions.get(p) {
                return Some(*pos);
            }
            let cut = p.rfind(['.', '['])?;
            p = &p[..cut];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_block_and_flow_positions() {
        let src = "name: x\nstages:\n  a:\n    run: echo\n    outs: [o1, o2]\n  b: { deps: [a] }\n";
        let loc = Locator::new(src);
        assert_eq!(loc.find("stages.a.run"), Some(Pos { line: 4, column: 5 }));
        assert_eq!(loc.find("stages.a.outs[1]").map(|p| p.line), Some(5));
        assert_eq!(loc.find("stages.b.deps[0]").map(|p| p.line), Some(6));
        assert_eq!(loc.find("stages.b.deps[0]").map(|p| p.column), Some(15));
        // Unknown leaf falls back to its ancestor.
        assert_eq!(loc.find("stages.a.nothing"), Some(Pos { line: 3, column: 3 }));
        assert!(loc.duplicates.is_empty());
        assert_eq!(loc.find_value("stages.a.run"), Some(Pos { line: 4, column: 10 }));
        assert_eq!(loc.find_value("stages.b.deps"), Some(Pos { line: 6, column: 14 }));
        assert_eq!(loc.find_value("stages.a.outs[1]").map(|p| p.column), Some(16));
    }

    #[test]
    fn finds_duplicate_keys() {
        let src = "stages:\n  a: { run: x }\n  b: { run: y, outs: [o], run: z }\n  a:\n    run: w\n";
        let loc = Locator::new(src);
        let d: Vec<(&str, usize, usize)> =
            loc.duplicates.iter().map(|d| (d.path.as_str(), d.first.line, d.again.line)).collect();
        assert_eq!(d, vec![("stages.b.run", 3, 3), ("stages.a", 2, 4)]);
    }
}
