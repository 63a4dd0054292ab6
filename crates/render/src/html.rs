//! Text for HTML and SVG documents: the one escaping function every report and page of the
//! workspace writes text with (the reproduce report, the study report, the web pages' SVG).

/// Escapes `s` for HTML or XML text and attribute values (`& < > " '`).
pub fn escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

#[cfg(test)]
mod tests {
    #[test]
    fn every_markup_character_is_escaped_and_nothing_else() {
        assert_eq!(super::escape(r#"<a href="x">Tom & 'Jerry'</a> – ok"#), "&lt;a href=&quot;x&quot;&gt;Tom &amp; &#39;Jerry&#39;&lt;/a&gt; – ok");
        assert_eq!(super::escape("&amp;"), "&amp;amp;");
    }
}
