//! The text layout of a results record: pretty JSON, except that an array nested in another
//! array is written on one line. A test curve's (step, value) points then take one line each
//! instead of four, which keeps a record of three full curves under 20 KB while a diff still
//! shows one point per line.

use serde::Serialize;
use serde_json::ser::{Formatter, PrettyFormatter};
use std::io;

/// `value` as record text, ending in a newline.
pub fn to_record_text<T: Serialize>(value: &T) -> String {
    let mut out = Vec::new();
    let mut ser = serde_json::Serializer::with_formatter(&mut out, RecordFormatter::default());
    value.serialize(&mut ser).expect("a record serialises");
    let mut text = String::from_utf8(out).expect("serde_json writes UTF-8");
    text.push('\n');
    text
}

/// [`PrettyFormatter`] outside nested arrays; inside one, compact JSON with a space after
/// each comma and colon.
#[derive(Default)]
struct RecordFormatter {
    pretty: PrettyFormatter<'static>,
    /// Arrays open around the current value.
    open_arrays: usize,
    /// Containers open since the outermost one-line array began (0: not on one line).
    inline_depth: usize,
}

impl RecordFormatter {
    fn inline(&self) -> bool {
        self.inline_depth > 0
    }

    /// `one_line` when on one line, else what [`PrettyFormatter`] writes.
    fn either<W: ?Sized + io::Write>(
        &mut self,
        w: &mut W,
        one_line: &[u8],
        pretty: impl FnOnce(&mut PrettyFormatter<'static>, &mut W) -> io::Result<()>,
    ) -> io::Result<()> {
        if self.inline() {
            w.write_all(one_line)
        } else {
            pretty(&mut self.pretty, w)
        }
    }
}

/// The separator before a value on one line.
fn comma(first: bool) -> &'static [u8] {
    if first {
        b""
    } else {
        b", "
    }
}

impl Formatter for RecordFormatter {
    fn begin_array<W: ?Sized + io::Write>(&mut self, w: &mut W) -> io::Result<()> {
        self.open_arrays += 1;
        if self.inline() || self.open_arrays > 1 {
            self.inline_depth += 1;
            return w.write_all(b"[");
        }
        self.pretty.begin_array(w)
    }

    fn end_array<W: ?Sized + io::Write>(&mut self, w: &mut W) -> io::Result<()> {
        self.open_arrays -= 1;
        if self.inline() {
            self.inline_depth -= 1;
            return w.write_all(b"]");
        }
        self.pretty.end_array(w)
    }

    fn begin_array_value<W: ?Sized + io::Write>(
        &mut self,
        w: &mut W,
        first: bool,
    ) -> io::Result<()> {
        self.either(w, comma(first), |p, w| p.begin_array_value(w, first))
    }

    fn end_array_value<W: ?Sized + io::Write>(&mut self, w: &mut W) -> io::Result<()> {
        self.either(w, b"", |p, w| p.end_array_value(w))
    }

    fn begin_object<W: ?Sized + io::Write>(&mut self, w: &mut W) -> io::Result<()> {
        if self.inline() {
            self.inline_depth += 1;
            return w.write_all(b"{");
        }
        self.pretty.begin_object(w)
    }

    fn end_object<W: ?Sized + io::Write>(&mut self, w: &mut W) -> io::Result<()> {
        if self.inline() {
            self.inline_depth -= 1;
            return w.write_all(b"}");
        }
        self.pretty.end_object(w)
    }

    fn begin_object_key<W: ?Sized + io::Write>(
        &mut self,
        w: &mut W,
        first: bool,
    ) -> io::Result<()> {
        self.either(w, comma(first), |p, w| p.begin_object_key(w, first))
    }

    fn begin_object_value<W: ?Sized + io::Write>(&mut self, w: &mut W) -> io::Result<()> {
        self.either(w, b": ", |p, w| p.begin_object_value(w))
    }

    fn end_object_value<W: ?Sized + io::Write>(&mut self, w: &mut W) -> io::Result<()> {
        self.either(w, b"", |p, w| p.end_object_value(w))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn nested_arrays_go_on_one_line_and_the_rest_is_pretty() {
        let value = json!({
            "curve": [[10, 0.5], [20, 1.0]],
            "rows": [{"row": "a", "reached": [3, 4], "inner": {"x": [1]}}],
            "flat": [1, 2],
            "empty": [],
        });
        let expected = r#"{
  "curve": [
    [10, 0.5],
    [20, 1.0]
  ],
  "empty": [],
  "flat": [
    1,
    2
  ],
  "rows": [
    {
      "inner": {
        "x": [1]
      },
      "reached": [3, 4],
      "row": "a"
    }
  ]
}
"#;
        assert_eq!(to_record_text(&value), expected);
    }

    #[test]
    fn the_text_reads_back_as_the_same_value() {
        let value = json!({"a": [[1, [2, {"b": [3.25, -1e-7]}]], []], "c": {"d": [[]]}});
        let text = to_record_text(&value);
        assert_eq!(
            serde_json::from_str::<serde_json::Value>(&text).unwrap(),
            value
        );
    }
}
