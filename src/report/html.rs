//! HTML building blocks for the report: escaping, tables, the page shell (inline CSS and
//! the small load check that headless tests read back).

/// Escapes text for HTML element content and double-quoted attributes.
pub fn esc(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&#39;"),
            c => o.push(c),
        }
    }
    o
}

/// A table; `rows` hold HTML (escape text with [`esc`] first). `id` names it for tests.
pub fn table(id: &str, headers: &[&str], rows: &[Vec<String>]) -> String {
    let mut s = format!("<table id=\"{}\"><thead><tr>", esc(id));
    for h in headers {
        s.push_str(&format!("<th>{}</th>", esc(h)));
    }
    s.push_str("</tr></thead><tbody>");
    for r in rows {
        s.push_str("<tr>");
        for c in r {
            s.push_str(&format!("<td>{c}</td>"));
        }
        s.push_str("</tr>");
    }
    s.push_str("</tbody></table>");
    s
}

/// A number for a table cell: fractions with 4 digits, integers as they are.
pub fn num(v: &serde_json::Value) -> String {
    match (v.as_i64(), v.as_f64()) {
        (Some(i), _) => i.to_string(),
        (None, Some(f)) => format!("{f:.4}"),
        _ => esc(&v.to_string()),
    }
}

pub fn pct(v: f64) -> String {
    format!("{:.2} %", v * 100.0)
}

const STYLE: &str = "
body{font:14px/1.45 system-ui,sans-serif;margin:0 auto;max-width:1180px;padding:0 20px 60px;color:#222}
h1{font-size:24px;margin:24px 0 4px}h2{font-size:19px;margin:32px 0 8px;border-bottom:1px solid #ddd}
h3{font-size:15px;margin:18px 0 6px}.meta{color:#555}.note{color:#8a5a00}
table{border-collapse:collapse;margin:6px 0 12px}th,td{border:1px solid #ccc;padding:3px 8px;text-align:right}
th{background:#f3f3f3}td:first-child,th:first-child{text-align:left}
#stages td:nth-child(2),#stages td:last-child,#metrics td:nth-child(2){text-align:left}
figure{display:inline-block;margin:6px 12px 6px 0;vertical-align:top}figcaption{color:#555;font-size:12px}
img.render{width:560px;max-width:100%;border:1px solid #ddd}svg{max-width:100%;height:auto}
.timeline{display:block;margin:6px 0}details{margin:6px 0}pre{background:#f7f7f7;padding:8px;overflow:auto}
.chart text,.dag text{font:11px system-ui,sans-serif;fill:#333}.chart .ct{font-size:13px;font-weight:600}
.axis{stroke:#444;fill:none}.grid{stroke:#e5e5e5}.marker{stroke:#999;stroke-dasharray:4 3}
.edge{stroke:#888;fill:none;stroke-width:1.5}.node rect{stroke:#555;stroke-width:1}
.node.ran rect{fill:#ffe3b8}.node.cached rect{fill:#d6f0d6}.node.failed rect{fill:#f8c9c9}.node.idle rect{fill:#eee}
.nn{font-weight:600}.dagwrap{overflow-x:auto}ul.files{columns:3;font-size:12px}
";

/// Marks `<body data-report>` `ok` once every image has loaded and nothing is wider than the
/// window, or lists what failed, so a headless browser's DOM dump tells whether the page
/// works.
const CHECK: &str = "
window.__errors=[];window.addEventListener('error',function(e){window.__errors.push(String(e.message||e.target&&e.target.src||'error'))},true);
window.addEventListener('load',function(){var bad=[];for(var i=0;i<document.images.length;i++){var m=document.images[i];if(!m.complete||m.naturalWidth===0)bad.push(m.getAttribute('src'))}
if(document.documentElement.scrollWidth>window.innerWidth+1)window.__errors.push('the page is wider than the window ('+document.documentElement.scrollWidth+' px)');
var errs=window.__errors.concat(bad.map(function(b){return 'image failed: '+b}));document.body.setAttribute('data-report',errs.length?'errors':'ok');document.body.setAttribute('data-errors',errs.join(' | '))});
";

/// The whole page.
pub fn page(title: &str, body: &str) -> String {
    format!(
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{}</title><style>{STYLE}</style><script>{CHECK}</script></head>\n<body data-report=\"loading\">\n{body}\n</body></html>\n",
        esc(title)
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn escaping_and_tables() {
        assert_eq!(esc("<a href=\"x\">&'"), "&lt;a href=&quot;x&quot;&gt;&amp;&#39;");
        let t = table("t", &["a<b", "c"], &[vec!["1".into(), "<i>2</i>".into()]]);
        assert!(t.starts_with("<table id=\"t\">") && t.contains("<th>a&lt;b</th>") && t.contains("<td><i>2</i></td>"));
        assert_eq!(num(&serde_json::json!(3)), "3");
        assert_eq!(num(&serde_json::json!(0.123456)), "0.1235");
    }
}
