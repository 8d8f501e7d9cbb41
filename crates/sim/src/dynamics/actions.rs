//! The action CSV of `flyby sim rollout`: one `T,tx,ty,tz` row per step.

use crate::error::SimError;

/// Most action rows of one file (one rollout step each).
pub(super) const MAX_ACTION_ROWS: usize = 1_000_000;

const NAMES: [&str; 4] = ["T", "tx", "ty", "tz"];

/// Parses an action CSV (`origin` names it in errors): one row of 4 finite numbers
/// `T,tx,ty,tz` per step, blank lines and `#` comments skipped, an optional header as the
/// first line, at most [`MAX_ACTION_ROWS`] rows. Every error names the 1-based line and says
/// what was wrong with the value found there.
pub fn parse_actions(text: &str, origin: &str) -> Result<Vec<[f32; 4]>, SimError> {
    let err = |line: usize, message: String| SimError::Parse {
        origin: origin.to_string(),
        line: Some(line),
        message,
    };
    let mut rows = Vec::new();
    for (k, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        let parsed: Result<Vec<f32>, usize> = fields
            .iter()
            .enumerate()
            .map(|(j, f)| f.parse::<f32>().map_err(|_| j))
            .collect();
        let r = match parsed {
            Ok(r) => r,
            Err(_) if k == 0 => continue, // header
            Err(j) => {
                return Err(err(
                    k + 1,
                    format!(
                        "field {} (`{}`) is not a number (expected T,tx,ty,tz)",
                        j + 1,
                        clip(fields[j])
                    ),
                ));
            }
        };
        if r.len() != 4 {
            return Err(err(
                k + 1,
                format!("expected 4 values T,tx,ty,tz, got {}", r.len()),
            ));
        }
        if let Some(c) = r.iter().position(|x| !x.is_finite()) {
            return Err(err(
                k + 1,
                format!(
                    "{} = `{}` is not a finite number (NaN, infinite or beyond the f32 range)",
                    NAMES[c],
                    clip(fields[c])
                ),
            ));
        }
        if rows.len() == MAX_ACTION_ROWS {
            return Err(err(k + 1, format!("more than {MAX_ACTION_ROWS} action rows")));
        }
        rows.push([r[0], r[1], r[2], r[3]]);
    }
    if rows.is_empty() {
        return Err(SimError::Parse {
            origin: origin.to_string(),
            line: None,
            message: "no action rows".into(),
        });
    }
    Ok(rows)
}

/// At most 40 characters of a field, for messages.
fn clip(f: &str) -> String {
    if f.chars().count() > 40 {
        format!("{}...", f.chars().take(37).collect::<String>())
    } else {
        f.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_headers_and_errors() {
        let ok = parse_actions("T,tx,ty,tz\n# c\n0.5,0,0,0\n\n0.6, 0.1 ,0,0\n", "a.csv").unwrap();
        assert_eq!(ok, vec![[0.5, 0.0, 0.0, 0.0], [0.6, 0.1, 0.0, 0.0]]);
        let e = parse_actions("0.5,0,0,0\n0.5,NaN,0,0\n", "a.csv")
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("a.csv:2:") && e.contains("tx = `NaN` is not a finite"),
            "{e}"
        );
        let e = parse_actions("0.5,0,0\n", "a.csv").unwrap_err().to_string();
        assert!(e.contains("a.csv:1:") && e.contains("got 3"), "{e}");
        let e = parse_actions("0.5,0,0,0\n0.5,x,0,0\n", "a.csv")
            .unwrap_err()
            .to_string();
        assert!(e.contains("a.csv:2:") && e.contains("field 2 (`x`)"), "{e}");
        let e = parse_actions("", "a.csv").unwrap_err().to_string();
        assert_eq!(e, "a.csv: no action rows");
    }
}
