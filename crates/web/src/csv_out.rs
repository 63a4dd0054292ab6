//! The CSV exports of both apps (`/api/ratings.csv`, the study's `rankings.csv`), written with
//! the `csv` crate (RFC 4180 quoting) and with every cell of text that came from a person —
//! a rater's name, a participant's comment — neutralised against formula injection as OWASP
//! advises: a cell that would begin with `=`, `+`, `-`, `@`, a tab or a carriage return is
//! prefixed with `'`, so a spreadsheet shows it as text instead of running it. NUL bytes,
//! which some spreadsheets cut a file at, are dropped from such cells.

/// A CSV document being written: a header, then rows.
pub struct CsvDoc {
    w: csv::Writer<Vec<u8>>,
}

/// A cell: a number or a name the program made (written as it is), or text a person typed
/// (neutralised).
pub enum Cell<'a> {
    /// Written as it is.
    Plain(String),
    /// Neutralised (see the module doc).
    Typed(&'a str),
}

/// A plain cell of anything displayable.
pub fn plain(x: impl std::fmt::Display) -> Cell<'static> {
    Cell::Plain(x.to_string())
}

/// Text a person typed, made safe to open in a spreadsheet.
pub fn neutralised(s: &str) -> String {
    let s: String = s.chars().filter(|&c| c != '\0').collect();
    if s.starts_with(['=', '+', '-', '@', '\t', '\r']) { format!("'{s}") } else { s }
}

impl CsvDoc {
    /// A document with this header row.
    pub fn new(header: &[&str]) -> CsvDoc {
        let mut w = csv::WriterBuilder::new().terminator(csv::Terminator::Any(b'\n')).from_writer(vec![]);
        // Writing into memory cannot fail.
        w.write_record(header).expect("CSV into memory");
        CsvDoc { w }
    }

    /// Appends a row.
    pub fn row(&mut self, cells: &[Cell]) {
        let fields: Vec<String> = cells
            .iter()
            .map(|c| match c {
                Cell::Plain(s) => s.clone(),
                Cell::Typed(s) => neutralised(s),
            })
            .collect();
        self.w.write_record(&fields).expect("CSV into memory");
    }

    /// The document's text.
    pub fn finish(self) -> String {
        let bytes = self.w.into_inner().expect("CSV into memory");
        // Every cell came from a `&str`, so the bytes are UTF-8.
        String::from_utf8(bytes).expect("CSV of UTF-8 cells")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn typed_text_that_a_spreadsheet_would_run_is_neutralised() {
        let mut d = CsvDoc::new(&["who", "reward", "comment"]);
        d.row(&[Cell::Typed("=1+1"), plain(-0.5), Cell::Typed("=HYPERLINK(\"http://x\",\"y\")")]);
        d.row(&[Cell::Typed("@SUM(A1)"), plain(1), Cell::Typed("+cmd|' /C calc'!A0")]);
        d.row(&[Cell::Typed("-2"), plain(0.25), Cell::Typed("\tx")]);
        d.row(&[Cell::Typed("a\0b"), plain(2), Cell::Typed("c, \"quoted\"\nline")]);
        assert_eq!(d.finish(), "who,reward,comment\n'=1+1,-0.5,\"'=HYPERLINK(\"\"http://x\"\",\"\"y\"\")\"\n'@SUM(A1),1,'+cmd|' /C calc'!A0\n'-2,0.25,'\tx\nab,2,\"c, \"\"quoted\"\"\nline\"\n");
    }

    #[test]
    fn ordinary_text_is_left_alone() {
        for s in ["ana", "Zoë", "a=b", "1+1", "x@y"] {
            assert_eq!(neutralised(s), s);
        }
    }
}
