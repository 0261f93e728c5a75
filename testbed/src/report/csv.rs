//! A small reader for the nodes' trace CSVs.
//!
//! The traces are written by hand by every node (numbers, fixed keywords, empty cells for "not
//! known this tick"; no quoting), so a full CSV parser would only add ways to accept what they
//! never write. What matters here is the error: a bad cell is reported with its file, line and
//! column name. Columns are found by name, never by position, so a node may add columns without
//! breaking the report.

use std::path::{Path, PathBuf};

use super::error::ReportError;

/// What a trace file that exists held less of than its writer meant to, in words for the
/// summary's `missing-data` (the file is then read as far as it is whole, or not at all).
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum Damage {
    /// No complete header line: the node died before its first flush.
    Empty,
    /// A header and no complete row.
    NoRows,
    /// The last line (this 1-based line number) was cut mid-write (no newline after it); it
    /// is dropped and the rows before it are read.
    CutLastLine {
        /// Its line number.
        line: usize,
        /// Complete rows read before it.
        rows: usize,
    },
}

impl Damage {
    /// Whether the file's rows are used at all.
    pub(crate) fn rows_used(&self) -> bool {
        matches!(self, Damage::CutLastLine { .. })
    }

    /// In words.
    pub(crate) fn describe(&self) -> String {
        match self {
            Damage::Empty => {
                "empty: no complete header line (the node died before its first flush?); treated as missing".into()
            }
            Damage::NoRows => "a header and no complete row; treated as missing".into(),
            Damage::CutLastLine { line, rows } => format!(
                "line {line} cut mid-write (the node died while writing?): dropped, the {rows} rows before it read"
            ),
        }
    }
}

/// A trace file held in memory: its header and its data lines.
#[derive(Debug, Clone)]
pub(crate) struct Table {
    file: PathBuf,
    columns: Vec<String>,
    /// Data lines with their 1-based line numbers (the header is line 1).
    lines: Vec<(usize, String)>,
}

impl Table {
    /// Reads a node's trace `path` the way a killed node leaves it: `Ok((None, None))` when it
    /// does not exist; an empty or header-only file is `(None, Some(damage))` (missing data,
    /// not an error); a file whose last line was cut mid-write is read without that line
    /// (`(Some(table), Some(damage))`). Damage anywhere else is still an error: only the end
    /// of a file can be cut by a writer's death.
    pub(crate) fn read_trace(path: &Path) -> Result<(Option<Table>, Option<Damage>), ReportError> {
        match std::fs::read_to_string(path) {
            Ok(text) => Table::parse_trace(path, &text),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok((None, None)),
            Err(source) => Err(ReportError::Read {
                file: path.to_owned(),
                source,
            }),
        }
    }

    /// [`Table::read_trace`] on the text of `path`.
    pub(crate) fn parse_trace(
        path: &Path,
        text: &str,
    ) -> Result<(Option<Table>, Option<Damage>), ReportError> {
        // Everything up to the last newline is whole; what follows it was cut.
        let whole = match text.rfind('\n') {
            Some(end) => &text[..=end],
            None => "",
        };
        if whole.lines().next().is_none_or(|h| h.trim().is_empty()) {
            return Ok((None, Some(Damage::Empty)));
        }
        let table = Table::parse(path, whole)?;
        if table.len() == 0 {
            return Ok((None, Some(Damage::NoRows)));
        }
        let cut = !text[whole.len()..].trim().is_empty();
        let damage = cut.then(|| Damage::CutLastLine {
            line: whole.lines().count() + 1,
            rows: table.len(),
        });
        Ok((Some(table), damage))
    }

    /// Parses the text of `path`.
    pub(crate) fn parse(path: &Path, text: &str) -> Result<Table, ReportError> {
        let mut numbered = text.lines().enumerate().map(|(i, l)| (i + 1, l));
        let header = match numbered.next() {
            Some((_, h)) if !h.trim().is_empty() => h,
            _ => {
                return Err(ReportError::malformed(
                    path,
                    1,
                    "empty file: no header line",
                ));
            }
        };
        let columns: Vec<String> = header.split(',').map(|c| c.trim().to_owned()).collect();
        let mut lines = Vec::new();
        for (n, line) in numbered {
            if line.trim().is_empty() {
                continue;
            }
            let cells = line.split(',').count();
            if cells != columns.len() {
                return Err(ReportError::malformed(
                    path,
                    n,
                    format!(
                        "{cells} cells, the header has {} columns (a truncated or mixed file?)",
                        columns.len()
                    ),
                ));
            }
            lines.push((n, line.to_owned()));
        }
        Ok(Table {
            file: path.to_owned(),
            columns,
            lines,
        })
    }

    /// The file it was read from.
    pub(crate) fn file(&self) -> &Path {
        &self.file
    }

    /// Number of data rows.
    pub(crate) fn len(&self) -> usize {
        self.lines.len()
    }

    /// Index of column `name`, if present.
    pub(crate) fn index(&self, name: &str) -> Option<usize> {
        self.columns.iter().position(|c| c == name)
    }

    /// Whether column `name` exists.
    pub(crate) fn has(&self, name: &str) -> bool {
        self.index(name).is_some()
    }

    /// How many columns `{prefix}0`, `{prefix}1`, ... there are (consecutive from 0).
    pub(crate) fn indexed_count(&self, prefix: &str) -> usize {
        (0..)
            .take_while(|i| self.has(&format!("{prefix}{i}")))
            .count()
    }

    fn required(&self, name: &str) -> Result<usize, ReportError> {
        self.index(name).ok_or_else(|| {
            ReportError::malformed(&self.file, 1, format!("no column `{name}` in the header"))
        })
    }

    /// Column `name` as numbers, `None` for empty cells. Errors name the line of a bad cell.
    pub(crate) fn f64s(&self, name: &str) -> Result<Vec<Option<f64>>, ReportError> {
        let index = self.required(name)?;
        self.lines
            .iter()
            .map(|(n, line)| {
                let cell = line.split(',').nth(index).unwrap_or("").trim();
                if cell.is_empty() {
                    return Ok(None);
                }
                cell.parse::<f64>().map(Some).map_err(|_| {
                    ReportError::malformed(
                        &self.file,
                        *n,
                        format!("column `{name}`: {cell:?} is not a number"),
                    )
                })
            })
            .collect()
    }

    /// Column `name` as integers, `None` for empty cells.
    pub(crate) fn i64s(&self, name: &str) -> Result<Vec<Option<i64>>, ReportError> {
        let index = self.required(name)?;
        self.lines
            .iter()
            .map(|(n, line)| {
                let cell = line.split(',').nth(index).unwrap_or("").trim();
                if cell.is_empty() {
                    return Ok(None);
                }
                cell.parse::<i64>().map(Some).map_err(|_| {
                    ReportError::malformed(
                        &self.file,
                        *n,
                        format!("column `{name}`: {cell:?} is not an integer"),
                    )
                })
            })
            .collect()
    }

    /// Column `name` as integers that must be present in every row.
    pub(crate) fn i64s_required(&self, name: &str) -> Result<Vec<i64>, ReportError> {
        let values = self.i64s(name)?;
        values
            .into_iter()
            .zip(&self.lines)
            .map(|(v, (n, _))| {
                v.ok_or_else(|| {
                    ReportError::malformed(&self.file, *n, format!("column `{name}` is empty"))
                })
            })
            .collect()
    }

    /// Column `name` as text.
    pub(crate) fn strings(&self, name: &str) -> Result<Vec<&str>, ReportError> {
        let index = self.required(name)?;
        Ok(self
            .lines
            .iter()
            .map(|(_, line)| line.split(',').nth(index).unwrap_or("").trim())
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn columns_by_name_with_empty_cells() {
        let t = Table::parse(Path::new("t.csv"), "k,a,y0,y1\n0,,1.5,2\n1,3,-1e-3,4\n").unwrap();
        assert_eq!(t.len(), 2);
        assert_eq!(t.indexed_count("y"), 2);
        assert_eq!(t.f64s("a").unwrap(), vec![None, Some(3.0)]);
        assert_eq!(t.i64s_required("k").unwrap(), vec![0, 1]);
        assert_eq!(t.f64s("y0").unwrap(), vec![Some(1.5), Some(-1e-3)]);
    }

    #[test]
    fn bad_cells_name_file_line_and_column() {
        let t = Table::parse(Path::new("x.csv"), "k,a\n0,1\n1,oops\n").unwrap();
        let e = t.f64s("a").unwrap_err().to_string();
        assert_eq!(e, "x.csv:3: column `a`: \"oops\" is not a number");
        let e = t.f64s("b").unwrap_err().to_string();
        assert!(e.contains("x.csv:1: no column `b`"), "{e}");
        let e = Table::parse(Path::new("x.csv"), "k,a\n0,1,2\n")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("x.csv:2: 3 cells"), "{e}");
        let e = Table::parse(Path::new("x.csv"), "")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("x.csv:1: empty file"), "{e}");
    }

    #[test]
    fn a_killed_writers_trace_is_read_as_far_as_it_is_whole() {
        let path = Path::new("t.csv");
        // Nothing flushed, or only part of the header.
        for text in ["", "k,a", "\n"] {
            let (table, damage) = Table::parse_trace(path, text).unwrap();
            assert!(table.is_none(), "{text:?}");
            assert_eq!(damage, Some(Damage::Empty), "{text:?}");
        }
        // The header, and a row cut before its newline.
        let (table, damage) = Table::parse_trace(path, "k,a\n0,1").unwrap();
        assert!(table.is_none());
        assert_eq!(damage, Some(Damage::NoRows));
        // Rows, the last one half written (a number cut short is still a number: the line is
        // dropped for having no newline, not for failing to parse).
        let (table, damage) = Table::parse_trace(path, "k,a\n0,1\n1,2\n2,2.5").unwrap();
        let table = table.unwrap();
        assert_eq!(table.i64s_required("k").unwrap(), vec![0, 1]);
        assert_eq!(damage, Some(Damage::CutLastLine { line: 4, rows: 2 }));
        assert!(damage.unwrap().describe().contains("line 4 cut"));
        // A whole file is not damaged.
        let (table, damage) = Table::parse_trace(path, "k,a\n0,1\n").unwrap();
        assert_eq!(table.unwrap().len(), 1);
        assert_eq!(damage, None);
        // Damage before the end is not a killed writer's: still an error.
        let e = Table::parse_trace(path, "k,a\n0\n1,2\n")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("t.csv:2: 1 cells"), "{e}");
    }
}
