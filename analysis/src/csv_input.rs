//! Plain time series from CSV files (`--csv FILE --column NAME --rate HZ`): data from other
//! setups or from particle tracking.
//!
//! The file has one header line naming the columns, then one row per sample. The delimiter is
//! taken from the header: a comma, else a tab, else a semicolon. Fields are trimmed; lines
//! starting with `#` and blank lines are skipped. Errors name the line (1-based, as an editor
//! shows it) and the column.

use std::io::Read;
use std::path::Path;

use thiserror::Error;

use crate::error::AnalysisError;
use crate::series::{Gamma, Run, UniformSeries};

/// Why a CSV file cannot be read as a series.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum CsvError {
    /// The file cannot be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The input is not valid UTF-8 or not valid CSV.
    #[error("line {line}: {message}")]
    Malformed {
        /// 1-based line number.
        line: u64,
        /// What the CSV parser says.
        message: String,
    },
    /// No header line.
    #[error("the CSV input is empty: a header line naming the columns is needed")]
    NoHeader,
    /// The requested column is not in the header.
    #[error("no column '{column}' in the header; the columns are: {available}")]
    MissingColumn {
        /// The name asked for.
        column: String,
        /// The header's names, comma-separated.
        available: String,
    },
    /// A row is too short to have the column.
    #[error("line {line}: {found} fields, column '{column}' is field {needed}")]
    MissingField {
        /// 1-based line number.
        line: u64,
        /// The column.
        column: String,
        /// Fields on the line.
        found: usize,
        /// The column's 1-based position.
        needed: usize,
    },
    /// A field is not a finite number.
    #[error("line {line}, column '{column}': '{text}' is not a finite number")]
    BadNumber {
        /// 1-based line number.
        line: u64,
        /// The column.
        column: String,
        /// The field's text.
        text: String,
    },
    /// A header but no data rows.
    #[error("the CSV input has a header but no data rows")]
    NoRows,
    /// The columns were read but do not make a valid series.
    #[error(transparent)]
    Series(#[from] AnalysisError),
}

/// Reads the named columns of CSV text; returns one vector per column, in the order asked.
///
/// # Errors
/// See [`CsvError`]; every error names the line and column where it applies.
pub fn read_columns<R: Read>(mut reader: R, columns: &[&str]) -> Result<Vec<Vec<f64>>, CsvError> {
    let mut bytes = Vec::new();
    reader
        .read_to_end(&mut bytes)
        .map_err(|source| CsvError::Io {
            path: "<input>".into(),
            source,
        })?;
    let text = String::from_utf8(bytes).map_err(|e| {
        let upto = &e.as_bytes()[..e.utf8_error().valid_up_to()];
        CsvError::Malformed {
            line: 1 + upto.iter().filter(|&&b| b == b'\n').count() as u64,
            message: "not valid UTF-8".into(),
        }
    })?;
    let header_line = text
        .lines()
        .find(|l| !l.trim().is_empty() && !l.trim_start().starts_with('#'))
        .ok_or(CsvError::NoHeader)?;
    let delimiter = [b',', b'\t', b';']
        .into_iter()
        .find(|d| header_line.as_bytes().contains(d))
        .unwrap_or(b',');
    let mut rdr = csv::ReaderBuilder::new()
        .delimiter(delimiter)
        .comment(Some(b'#'))
        .trim(csv::Trim::All)
        .flexible(true)
        .from_reader(text.as_bytes());
    let malformed = |e: csv::Error| CsvError::Malformed {
        line: e.position().map_or(0, |p| p.line()),
        message: e.to_string(),
    };
    let header = rdr.headers().map_err(malformed)?.clone();
    let index: Vec<usize> = columns
        .iter()
        .map(|c| {
            header
                .iter()
                .position(|h| h == *c)
                .ok_or_else(|| CsvError::MissingColumn {
                    column: (*c).to_string(),
                    available: header.iter().collect::<Vec<_>>().join(", "),
                })
        })
        .collect::<Result<_, _>>()?;
    let mut out = vec![Vec::new(); columns.len()];
    for record in rdr.records() {
        let record = record.map_err(malformed)?;
        let line = record.position().map_or(0, |p| p.line());
        if record.iter().all(|f| f.is_empty()) {
            continue;
        }
        for (k, &i) in index.iter().enumerate() {
            let field = record.get(i).ok_or_else(|| CsvError::MissingField {
                line,
                column: columns[k].to_string(),
                found: record.len(),
                needed: i + 1,
            })?;
            let v: f64 = field
                .parse()
                .ok()
                .filter(|v: &f64| v.is_finite())
                .ok_or_else(|| CsvError::BadNumber {
                    line,
                    column: columns[k].to_string(),
                    text: field.to_string(),
                })?;
            out[k].push(v);
        }
    }
    if out.first().is_some_and(|c| c.is_empty()) {
        return Err(CsvError::NoRows);
    }
    Ok(out)
}

/// Reads column `column` as a series sampled at `rate_hz` (Hz), starting at t = 0.
///
/// # Errors
/// See [`CsvError`]; a bad rate gives [`CsvError::Series`].
pub fn read_series<R: Read>(
    reader: R,
    column: &str,
    rate_hz: f64,
) -> Result<UniformSeries, CsvError> {
    let mut cols = read_columns(reader, &[column])?;
    let values = cols.pop().unwrap_or_default();
    Ok(UniformSeries::new(0.0, rate_hz, values)?)
}

/// [`read_series`] on a file.
///
/// # Errors
/// [`CsvError::Io`] naming the path, or as [`read_series`].
pub fn read_series_file(
    path: &Path,
    column: &str,
    rate_hz: f64,
) -> Result<UniformSeries, CsvError> {
    let file = std::fs::File::open(path).map_err(|source| CsvError::Io {
        path: path.display().to_string(),
        source,
    })?;
    read_series(std::io::BufReader::new(file), column, rate_hz)
}

/// Reads a run: column `k_column` as the kinetic-energy series sampled at `rate_hz` (Hz), and,
/// if given, column `gamma_column` as its Γ per sample ([`Gamma::Series`]).
///
/// # Errors
/// See [`CsvError`].
pub fn read_run<R: Read>(
    reader: R,
    label: &str,
    k_column: &str,
    gamma_column: Option<&str>,
    rate_hz: f64,
) -> Result<Run, CsvError> {
    let mut names = vec![k_column];
    names.extend(gamma_column);
    let mut cols = read_columns(reader, &names)?.into_iter();
    let k = UniformSeries::new(0.0, rate_hz, cols.next().unwrap_or_default())?;
    let gamma = cols.next().map_or(Gamma::Unknown, Gamma::Series);
    Ok(Run::new(label, k).with_gamma(gamma))
}
