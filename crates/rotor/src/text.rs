//! Reading whitespace-separated numeric tables with header lines, shared by the
//! geometry, polar and measurement parsers. Errors name the file, line and column.

use crate::error::RotorError;

/// Numeric rows with their 1-based line numbers, and the header lines before them.
pub(crate) struct Rows {
    pub rows: Vec<(usize, Vec<f64>)>,
    pub header: Vec<(usize, String)>,
}

fn parse_num(tok: &str) -> Option<f64> {
    let v: f64 = tok.parse().ok()?;
    v.is_finite().then_some(v)
}

/// Splits `text` into header lines (before the first all-numeric line with at
/// least `min_cols` tokens) and data rows. After the data starts, every
/// non-blank line must be numeric with at least `min_cols` columns.
/// `names` label the columns in error messages. With `strict_header`, a header
/// line may hold no number at all (UIUC files: `r/R c/R beta`), so a damaged
/// first data row is reported rather than taken for a header.
pub(crate) fn parse_numeric_rows(
    text: &str,
    source: &str,
    min_cols: usize,
    names: &[&str],
    strict_header: bool,
) -> Result<Rows, RotorError> {
    let mut rows = Vec::new();
    let mut header = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = i + 1;
        let t = raw.trim();
        if t.is_empty() {
            continue;
        }
        let toks: Vec<&str> = t.split_whitespace().collect();
        let nums: Vec<Option<f64>> = toks.iter().map(|s| parse_num(s)).collect();
        let all_numeric = nums.iter().all(Option::is_some);
        if rows.is_empty() {
            if all_numeric && toks.len() >= min_cols {
                rows.push((line, nums.into_iter().map(Option::unwrap_or_default).collect()));
            } else {
                if strict_header && let Some(col) = nums.iter().position(Option::is_some) {
                    let bad = nums.iter().position(Option::is_none).unwrap_or(col);
                    let name = names.get(bad).copied().unwrap_or("column");
                    return Err(RotorError::parse(
                        source,
                        line,
                        format!("column {} ({name})", bad + 1),
                        format!(
                            "'{}' is not a finite number (or the row has fewer than {min_cols} columns)",
                            toks[bad]
                        ),
                    ));
                }
                header.push((line, t.to_string()));
            }
            continue;
        }
        if let Some(col) = nums.iter().position(Option::is_none) {
            let name = names.get(col).copied().unwrap_or("column");
            return Err(RotorError::parse(
                source,
                line,
                format!("column {} ({name})", col + 1),
                format!("'{}' is not a finite number", toks[col]),
            ));
        }
        if toks.len() < min_cols {
            return Err(RotorError::parse(
                source,
                line,
                "row",
                format!(
                    "expected at least {min_cols} columns ({}), found {}",
                    names.join(", "),
                    toks.len()
                ),
            ));
        }
        rows.push((line, nums.into_iter().map(Option::unwrap_or_default).collect()));
    }
    if rows.is_empty() {
        return Err(RotorError::parse(
            source,
            0,
            "data",
            format!(
                "no numeric rows with {min_cols} columns ({}) found",
                names.join(", ")
            ),
        ));
    }
    Ok(Rows { rows, header })
}
