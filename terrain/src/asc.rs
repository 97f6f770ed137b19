//! ESRI ASCII grid files (`.asc`): a header (`ncols`, `nrows`, `xllcorner` or `xllcenter`,
//! `yllcorner` or `yllcenter`, `cellsize`, optional `NODATA_value`) then `nrows` rows of values
//! from north (largest y) to south. Each value is the height of its cell's centre.

use std::fmt::Write as _;

use thiserror::Error;

use crate::{HeightField, TerrainError};

/// A malformed `.asc` file, with the 1-based line of the problem.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("line {line}: {message}")]
pub struct AscError {
    pub line: usize,
    pub message: String,
}

/// How large a grid a reader accepts: the header is checked against it, and against what the
/// file's text can hold, before anything is allocated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AscLimits {
    /// The most cells (`ncols` x `nrows`) a grid may have.
    pub max_cells: usize,
    /// Where the cap is configured, named in the error that enforces it.
    pub source: &'static str,
}

/// The cap when none is configured: 4096 x 4096 cells (128 MiB of heights), a 41 m square at
/// the suite's 1 cm cells.
pub const DEFAULT_MAX_CELLS: usize = 4096 * 4096;

impl Default for AscLimits {
    fn default() -> Self {
        Self {
            max_cells: DEFAULT_MAX_CELLS,
            source: "the built-in default",
        }
    }
}

impl AscLimits {
    /// The cap sim.toml's `[terrain] max_cells` sets.
    pub fn configured(max_cells: usize) -> Self {
        Self {
            max_cells,
            source: "sim.toml [terrain] max_cells",
        }
    }

    /// The most bytes a file within these limits is read from: every value written out in
    /// full (`f64`'s longest, with its separator) and a generous header.
    pub fn max_file_bytes(&self) -> u64 {
        const VALUE_BYTES: u64 = 32;
        const HEADER_BYTES: u64 = 64 * 1024;
        (self.max_cells as u64)
            .saturating_mul(VALUE_BYTES)
            .saturating_add(HEADER_BYTES)
    }
}

fn err(line: usize, message: impl Into<String>) -> AscError {
    AscError {
        line,
        message: message.into(),
    }
}

impl HeightField {
    /// Parse an ESRI ASCII grid within the default [`AscLimits`].
    pub fn from_asc(text: &str) -> Result<Self, AscError> {
        Self::from_asc_within(text, &AscLimits::default())
    }

    /// Parse an ESRI ASCII grid of at most `limits.max_cells` cells.
    pub fn from_asc_within(text: &str, limits: &AscLimits) -> Result<Self, AscError> {
        let mut lines = text.lines().enumerate().map(|(i, l)| (i + 1, l)).peekable();
        let mut header: Vec<(String, f64, usize)> = Vec::new();
        // Header lines start with a letter; data starts at the first line that does not.
        while let Some(&(number, line)) = lines.peek() {
            let trimmed = line.trim();
            if trimmed.is_empty() {
                lines.next();
                continue;
            }
            if !trimmed.starts_with(|c: char| c.is_ascii_alphabetic()) {
                break;
            }
            let mut parts = trimmed.split_whitespace();
            let key = parts.next().unwrap_or_default().to_ascii_lowercase();
            let value = parts
                .next()
                .ok_or_else(|| err(number, format!("header `{key}` has no value")))?;
            let value: f64 = value
                .parse()
                .map_err(|_| err(number, format!("header `{key}`: `{value}` is not a number")))?;
            if parts.next().is_some() {
                return Err(err(
                    number,
                    format!("header `{key}` has more than one value"),
                ));
            }
            if header.iter().any(|(k, _, _)| *k == key) {
                return Err(err(number, format!("header `{key}` given twice")));
            }
            header.push((key, value, number));
            lines.next();
        }
        let last_header_line = header.last().map(|h| h.2).unwrap_or(1);
        let get = |key: &str| header.iter().find(|(k, _, _)| k == key).map(|h| (h.1, h.2));
        let count = |key: &str| -> Result<usize, AscError> {
            let (v, line) =
                get(key).ok_or_else(|| err(last_header_line, format!("header `{key}` missing")))?;
            if v < 2.0 || v.fract() != 0.0 || v > 1e8 {
                return Err(err(
                    line,
                    format!("`{key}` must be a whole number >= 2, got {v}"),
                ));
            }
            Ok(v as usize)
        };
        for (key, _, line) in &header {
            const KNOWN: [&str; 8] = [
                "ncols",
                "nrows",
                "xllcorner",
                "yllcorner",
                "xllcenter",
                "yllcenter",
                "cellsize",
                "nodata_value",
            ];
            if !KNOWN.contains(&key.as_str()) {
                return Err(err(*line, format!("unknown header `{key}`")));
            }
        }
        let cols = count("ncols")?;
        let rows = count("nrows")?;
        let (cell, cell_line) =
            get("cellsize").ok_or_else(|| err(last_header_line, "header `cellsize` missing"))?;
        if !(cell.is_finite() && cell > 0.0) {
            return Err(err(
                cell_line,
                format!("`cellsize` must be positive, got {cell}"),
            ));
        }
        let origin = |corner: &str, center: &str| -> Result<f64, AscError> {
            match (get(corner), get(center)) {
                (Some((v, _)), None) => Ok(v + cell / 2.0),
                (None, Some((v, _))) => Ok(v),
                (Some(_), Some((_, line))) => {
                    Err(err(line, format!("both `{corner}` and `{center}` given")))
                }
                (None, None) => Err(err(
                    last_header_line,
                    format!("header `{corner}` (or `{center}`) missing"),
                )),
            }
        };
        let x0 = origin("xllcorner", "xllcenter")?;
        let y0 = origin("yllcorner", "yllcenter")?;
        let nodata = get("nodata_value").map(|h| h.0);

        // The header is a claim: held against the cap before anything is allocated, and the
        // values are stored as they are read (a value takes two bytes at least), so that a
        // header claiming more than its text holds allocates no more than the text.
        let claimed_at = get("ncols")
            .map_or(0, |h| h.1)
            .max(get("nrows").map_or(0, |h| h.1));
        let cells = cols
            .checked_mul(rows)
            .filter(|&n| n <= limits.max_cells)
            .ok_or_else(|| {
                err(
                    claimed_at,
                    format!(
                        "ncols {cols} x nrows {rows} is more than the {} cells allowed ({})",
                        limits.max_cells, limits.source
                    ),
                )
            })?;
        // Values: exactly `cols` per row line, `rows` row lines, north first.
        let mut north_first: Vec<f64> = Vec::with_capacity(cells.min(text.len() / 2 + 1));
        let mut row_lines = 0usize;
        let mut last_line = last_header_line;
        for (number, line) in lines {
            last_line = number;
            if line.trim().is_empty() {
                continue;
            }
            if row_lines == rows {
                return Err(err(number, format!("more than the {rows} rows of `nrows`")));
            }
            let values: Vec<&str> = line.split_whitespace().collect();
            if values.len() != cols {
                return Err(err(
                    number,
                    format!("expected {cols} values (ncols), found {}", values.len()),
                ));
            }
            for token in values {
                let v: f64 = token
                    .parse()
                    .map_err(|_| err(number, format!("`{token}` is not a number")))?;
                if Some(v) == nodata {
                    north_first.push(f64::NAN);
                    continue;
                }
                if v.is_nan() || v.abs() > MAX_HEIGHT_M {
                    return Err(err(
                        number,
                        format!("`{token}` is not a terrain height (within {MAX_HEIGHT_M} m of 0)"),
                    ));
                }
                north_first.push(v);
            }
            row_lines += 1;
        }
        if row_lines != rows {
            return Err(err(
                last_line,
                format!("expected {rows} rows (nrows), found {row_lines}"),
            ));
        }
        // File rows run north to south; our row 0 is the south row.
        let heights: Vec<f64> = north_first.chunks(cols).rev().flatten().copied().collect();
        HeightField::new(x0, y0, cell, cols, rows, heights)
            .map_err(|e: TerrainError| err(last_header_line, e.to_string()))
    }

    /// Write as an ESRI ASCII grid, heights to the micrometre, NaN cells as the
    /// `NODATA_value`: -9999 unless that is a height of the grid, then a whole number below
    /// every height.
    pub fn to_asc(&self) -> String {
        let written = |h: f64| (h * 1e6).round() / 1e6;
        // One pass: the lowest height written, and whether one is written as -9999.
        let (lowest, taken) = self
            .heights_m
            .iter()
            .filter(|h| !h.is_nan())
            .map(|&h| written(h))
            .fold((f64::INFINITY, false), |(lo, taken), h| {
                (lo.min(h), taken || h == NODATA)
            });
        let nodata = if taken {
            (lowest - 1.0).floor()
        } else {
            NODATA
        };
        let mut out = String::with_capacity(self.cols * self.rows * 8 + 200);
        let _ = writeln!(out, "ncols {}", self.cols);
        let _ = writeln!(out, "nrows {}", self.rows);
        let _ = writeln!(out, "xllcorner {}", self.x0_m - self.cell_m / 2.0);
        let _ = writeln!(out, "yllcorner {}", self.y0_m - self.cell_m / 2.0);
        let _ = writeln!(out, "cellsize {}", self.cell_m);
        let _ = writeln!(out, "NODATA_value {nodata}");
        for row in (0..self.rows).rev() {
            for col in 0..self.cols {
                if col > 0 {
                    out.push(' ');
                }
                let h = self.cell_height_m(col, row);
                let _ = write!(out, "{}", if h.is_nan() { nodata } else { written(h) });
            }
            out.push('\n');
        }
        out
    }
}

/// The `NODATA_value` the writer uses where it can.
const NODATA: f64 = -9999.0;

/// The largest height magnitude a file may give: beyond it a value is not a terrain's (the
/// deepest trench and the highest mountain are within 11 km), and its squares and sums in the
/// planner's geometry would lose every digit a centimetre needs.
pub const MAX_HEIGHT_M: f64 = 1.0e5;

#[cfg(test)]
mod tests {
    use super::*;

    const SMALL: &str = "ncols 3\nnrows 2\nxllcorner 10.0\nyllcorner -1.0\ncellsize 0.5\nNODATA_value -9999\n1 2 3\n4 -9999 6\n";

    #[test]
    fn rows_run_north_to_south_and_corners_are_half_a_cell_out() {
        let t = HeightField::from_asc(SMALL).unwrap();
        assert_eq!((t.cols(), t.rows()), (3, 2));
        assert_eq!(t.origin_m(), (10.25, -0.75));
        // The last file line is the south row (row 0).
        assert_eq!(t.cell_height_m(0, 0), 4.0);
        assert!(t.cell_height_m(1, 0).is_nan());
        assert_eq!(t.cell_height_m(2, 1), 3.0);
    }

    #[test]
    fn writing_then_reading_gives_the_same_field() {
        let t = HeightField::from_asc(SMALL).unwrap();
        let back = HeightField::from_asc(&t.to_asc()).unwrap();
        assert_eq!(back.origin_m(), t.origin_m());
        for (a, b) in t.heights_m().iter().zip(back.heights_m()) {
            assert!((a.is_nan() && b.is_nan()) || a == b);
        }
    }

    #[test]
    fn centre_headers_are_accepted() {
        let text = SMALL
            .replace("xllcorner 10.0", "xllcenter 10.25")
            .replace("yllcorner", "yllcenter");
        let t = HeightField::from_asc(&text).unwrap();
        assert_eq!(t.origin_m(), (10.25, -1.0));
    }

    #[test]
    fn a_height_of_the_usual_nodata_value_reads_back_as_a_height() {
        // Its own NODATA is 7: -9999 is a height here, and the writer must not write it as
        // its NODATA value.
        let text = SMALL.replace("NODATA_value -9999", "NODATA_value 7");
        let t = HeightField::from_asc(&text.replace("1 2 3", "1 7 3")).unwrap();
        assert_eq!(t.cell_height_m(1, 0), -9999.0);
        assert!(t.cell_height_m(1, 1).is_nan());
        let back = HeightField::from_asc(&t.to_asc()).unwrap();
        assert_eq!(back.cell_height_m(1, 0), -9999.0);
        assert!(back.cell_height_m(1, 1).is_nan());
        assert!(
            t.to_asc().contains("NODATA_value -10000\n"),
            "{}",
            t.to_asc()
        );
    }

    #[test]
    fn a_header_is_held_to_the_cap_before_anything_is_allocated() {
        let limits = AscLimits {
            max_cells: 6,
            source: "a test's cap",
        };
        assert!(HeightField::from_asc_within(SMALL, &limits).is_ok());
        let limits = AscLimits {
            max_cells: 5,
            ..limits
        };
        let e = HeightField::from_asc_within(SMALL, &limits).unwrap_err();
        assert_eq!(e.line, 2);
        assert_eq!(
            e.message,
            "ncols 3 x nrows 2 is more than the 5 cells allowed (a test's cap)"
        );
        // A product past usize is over any cap, not a wrapped small number.
        let huge = SMALL
            .replace("ncols 3", "ncols 100000000")
            .replace("nrows 2", "nrows 100000000");
        let e = HeightField::from_asc(&huge).unwrap_err();
        assert!(e.message.contains("16777216 cells allowed"), "{e}");
    }

    #[test]
    fn a_file_longer_than_any_grid_within_the_cap_is_not_read() {
        let dir = std::env::temp_dir().join(format!("hexapod-asc-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("long.asc");
        let limits = AscLimits {
            max_cells: 4,
            source: "a test's cap",
        };
        // Within 4 x 32 bytes and the header allowance: read (and refused for its shape).
        std::fs::write(&path, SMALL).unwrap();
        let e = crate::read_asc_file(&path, &limits)
            .unwrap_err()
            .to_string();
        assert!(e.contains("more than the 4 cells allowed"), "{e}");
        let long = format!("{SMALL}{}", " ".repeat(limits.max_file_bytes() as usize));
        std::fs::write(&path, long).unwrap();
        let e = crate::read_asc_file(&path, &limits)
            .unwrap_err()
            .to_string();
        assert!(
            e.ends_with(&format!(
                "bytes is longer than a grid of the 4 cells allowed (a test's cap) can be ({} bytes)",
                limits.max_file_bytes()
            )),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn malformed_files_name_their_line() {
        let cases = [
            (SMALL.replace("4 -9999 6", "4 5"), 8, "expected 3 values"),
            (
                SMALL.replace("4 -9999 6", "4 x 6"),
                8,
                "`x` is not a number",
            ),
            (
                SMALL.replace("cellsize 0.5", "cellsize -0.5"),
                5,
                "positive",
            ),
            (SMALL.replace("nrows 2", "nrows 3"), 8, "expected 3 rows"),
            (SMALL.replace("ncols 3\n", ""), 5, "`ncols` missing"),
            (
                SMALL.replace("cellsize 0.5", "cellsize 0.5\nfoo 1"),
                6,
                "unknown header `foo`",
            ),
            (format!("{SMALL}7 8 9\n"), 9, "more than the 2 rows"),
        ];
        for (text, line, message) in cases {
            let e = HeightField::from_asc(&text).unwrap_err();
            assert_eq!(e.line, line, "{e} for {message}");
            assert!(e.message.contains(message), "{e} lacks {message}");
        }
    }
}
