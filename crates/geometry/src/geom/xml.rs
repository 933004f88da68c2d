//! A minimal element tree over quick-xml: enough structure to walk a `.vsp3` file, with
//! element paths for error messages. Malformed XML is an error ([`XmlError`]), never a
//! panic.

use quick_xml::events::Event;
use quick_xml::Reader;

/// Why `src` is not an element tree. `offset` is the byte offset of the event (the start
/// tag for attributes); `path` the open elements around it (`a/b/c`, long ones elided).
#[derive(Debug, thiserror::Error)]
pub enum XmlError {
    #[error("malformed XML at byte {offset} (in {path}): {error}")]
    Syntax { offset: u64, path: String, error: quick_xml::Error },
    #[error("elements nested more than {MAX_DEPTH} deep at byte {offset} (<{name}> in {path}); not an OpenVSP file")]
    TooDeep { offset: u64, name: String, path: String },
    #[error("malformed XML at byte {offset}: unexpected </{name}>")]
    UnexpectedEnd { offset: u64, name: String },
    /// `</name>` where `<open>` is the innermost open element.
    #[error("malformed XML at byte {offset} (in {path}): </{name}> closes <{open}>")]
    Mismatched { offset: u64, path: String, name: String, open: String },
    /// Text that does not decode or unescape.
    #[error("bad text at byte {offset}: {error}")]
    Text { offset: u64, error: quick_xml::Error },
    #[error("bad attribute in <{element}> at byte {offset}: {error}")]
    Attribute { element: String, offset: u64, error: quick_xml::events::attributes::AttrError },
    #[error("bad attribute value in <{element}> at byte {offset}: {error}")]
    AttributeValue { element: String, offset: u64, error: quick_xml::Error },
    /// The innermost element still open at the end.
    #[error("malformed XML: <{0}> is never closed")]
    Unclosed(String),
    #[error("empty XML document")]
    Empty,
}

#[derive(Debug, Clone, Default)]
pub struct Element {
    pub name: String,
    pub attrs: Vec<(String, String)>,
    pub children: Vec<Element>,
    pub text: String,
    /// Byte offset of the start tag, for messages.
    pub offset: u64,
}

impl Element {
    pub fn child(&self, name: &str) -> Option<&Element> {
        self.children.iter().find(|c| c.name == name)
    }
    pub fn children_named<'a>(&'a self, name: &'a str) -> impl Iterator<Item = &'a Element> + 'a {
        self.children.iter().filter(move |c| c.name == name)
    }
    pub fn attr(&self, name: &str) -> Option<&str> {
        self.attrs.iter().find(|(k, _)| k == name).map(|(_, v)| v.as_str())
    }
    /// Text of the child element `name`, trimmed of surrounding newlines only when it
    /// is an id-like token (names keep interior and trailing spaces, see `name_text`).
    pub fn child_text(&self, name: &str) -> Option<&str> {
        self.child(name).map(|c| c.text.as_str())
    }
}

/// The deepest element nesting accepted. OpenVSP files nest about 10 deep; the tree is
/// walked and dropped recursively, so a hostile depth would overflow the stack.
pub const MAX_DEPTH: usize = 128;

/// Parses `src`; the error names the element path and byte offset.
pub fn parse(src: &str) -> Result<Element, XmlError> {
    let mut reader = Reader::from_str(src);
    reader.config_mut().trim_text(false);
    let mut stack: Vec<Element> = vec![Element { name: String::new(), ..Default::default() }];
    let path = |stack: &[Element]| {
        let names: Vec<&str> = stack.iter().skip(1).map(|e| e.name.as_str()).collect();
        if names.len() > 8 {
            format!("{}/.../{}", names[..4].join("/"), names[names.len() - 2..].join("/"))
        } else {
            names.join("/")
        }
    };
    loop {
        let pos = reader.buffer_position();
        let ev = reader.read_event().map_err(|error| XmlError::Syntax { offset: pos, path: path(&stack), error })?;
        match ev {
            Event::Start(s) => {
                let el = start_element(&s, pos)?;
                if stack.len() > MAX_DEPTH {
                    return Err(XmlError::TooDeep { offset: pos, name: el.name, path: path(&stack) });
                }
                stack.push(el);
            }
            Event::Empty(s) => {
                let el = start_element(&s, pos)?;
                stack.last_mut().expect("root frame").children.push(el);
            }
            Event::End(e) => {
                let name = String::from_utf8_lossy(e.name().as_ref()).into_owned();
                if stack.len() < 2 {
                    return Err(XmlError::UnexpectedEnd { offset: pos, name });
                }
                let el = stack.pop().expect("checked");
                if el.name != name {
                    return Err(XmlError::Mismatched { offset: pos, path: path(&stack), name, open: el.name });
                }
                stack.last_mut().expect("root frame").children.push(el);
            }
            Event::Text(t) => {
                let text = |e: quick_xml::Error| XmlError::Text { offset: pos, error: e };
                let txt = t.decode().map_err(|e| text(e.into()))?;
                let txt = quick_xml::escape::unescape(&txt).map_err(|e| text(e.into()))?;
                stack.last_mut().expect("root frame").text.push_str(&txt);
            }
            Event::CData(t) => {
                stack.last_mut().expect("root frame").text.push_str(&String::from_utf8_lossy(&t));
            }
            Event::GeneralRef(r) => {
                let name = String::from_utf8_lossy(&r).into_owned();
                let s = match name.as_str() {
                    "lt" => "<",
                    "gt" => ">",
                    "amp" => "&",
                    "quot" => "\"",
                    "apos" => "'",
                    _ => "",
                };
                stack.last_mut().expect("root frame").text.push_str(s);
            }
            Event::Eof => break,
            _ => {}
        }
    }
    if stack.len() != 1 {
        return Err(XmlError::Unclosed(stack.last().map(|e| e.name.clone()).unwrap_or_default()));
    }
    let mut root = stack.pop().expect("root frame");
    let first = root.children.drain(..).next().ok_or(XmlError::Empty)?;
    Ok(first)
}

fn start_element(s: &quick_xml::events::BytesStart, offset: u64) -> Result<Element, XmlError> {
    let name = String::from_utf8_lossy(s.name().as_ref()).into_owned();
    let mut attrs = Vec::new();
    for a in s.attributes() {
        let a = a.map_err(|error| XmlError::Attribute { element: name.clone(), offset, error })?;
        let k = String::from_utf8_lossy(a.key.as_ref()).into_owned();
        let v = a
            .unescape_value()
            .map_err(|error| XmlError::AttributeValue { element: name.clone(), offset, error })?
            .into_owned();
        attrs.push((k, v));
    }
    Ok(Element { name, attrs, children: vec![], text: String::new(), offset })
}

#[cfg(test)]
mod tests {
    #[test]
    fn parses_and_rejects() {
        let e = super::parse("<?xml version=\"1.0\"?><a><b V=\"1.5\"/><c> x &amp; y </c></a>").unwrap();
        assert_eq!(e.name, "a");
        assert_eq!(e.child("b").unwrap().attr("V"), Some("1.5"));
        assert_eq!(e.child_text("c"), Some(" x & y "));
        assert!(super::parse("<a><b></a>").is_err());
        assert!(super::parse("<a>").is_err());
        assert_eq!(super::parse("").unwrap_err().to_string(), "empty XML document");
        assert_eq!(
            super::parse("<a><b></c></a>").unwrap_err().to_string(),
            "malformed XML at byte 6 (in a/b): ill-formed document: expected `</b>`, but `</c>` was found"
        );
        assert_eq!(super::parse("<a><b>").unwrap_err().to_string(), "malformed XML: <b> is never closed");
    }

    #[test]
    fn deep_nesting_is_an_error_not_a_stack_overflow() {
        let n = 1_000_000;
        let src = format!("{}{}", "<a>".repeat(n), "</a>".repeat(n));
        let e = super::parse(&src).unwrap_err().to_string();
        let at = 3 * (super::MAX_DEPTH);
        assert!(e.contains("nested more than 128 deep") && e.contains(&format!("at byte {at}")), "{e}");
        assert!(e.contains("a/a/a/a/.../a/a"), "{e}");
        let ok = format!("{}{}", "<a>".repeat(super::MAX_DEPTH), "</a>".repeat(super::MAX_DEPTH));
        assert!(super::parse(&ok).is_ok());
    }
}
