//! A small reader for the nodes' trace CSVs.
//!
//! The traces are written by hand by every node (numbers, fixed keywords, empty cells for "not
//! known this tick"; no quoting), so a full CSV parser would only add ways to accept what they
//! never write. What matters here is the error: a bad cell is reported with its file, line and
//! column name. Columns are found by name, never by position, so a node may add columns without
//! breaking the report.

use std::path::{Path, PathBuf};

use super::error::ReportError;

/// A trace file held in memory: its header and its data lines.
#[derive(Debug, Clone)]
pub(crate) struct Table {
    file: PathBuf,
    columns: Vec<String>,
    /// Data lines with their 1-based line numbers (the header is line 1).
    lines: Vec<(usize, String)>,
}

impl Table {
    /// Reads `path`; `Ok(None)` when it does not exist.
    pub(crate) fn read_optional(path: &Path) -> Result<Option<Table>, ReportError> {
        match std::fs::read_to_string(path) {
            Ok(text) => Table::parse(path, &text).map(Some),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(source) => Err(ReportError::Read {
                file: path.to_owned(),
                source,
            }),
        }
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
}
