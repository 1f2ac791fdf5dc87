//! Datasets (`docs/dataset.md`): `p0..pN-1,linear,angular[,extra...]`, one row per frame; the one
//! reader of them, for labelled rows ([`read`]) and for grids alone ([`read_grids`]).
//!
//! An extra column named `bad` marks rows as soft-deleted (`trajguide record` sets it to 1
//! for the seconds before its "bad" key): such rows are skipped and counted in
//! [`Rows::soft_deleted`], never used.
//!
//! Rows are read whole into memory (1 byte per pixel), with their targets normalised to unit
//! length as the networks are trained on. Splitting and mirroring are deterministic for a seed.

use std::path::Path;

use anyhow::{Context, Result, bail};
use trajguide_core::preprocess::Grid;

/// Rows of a dataset: binary grids and their unit-length `(linear, angular)` targets.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Rows {
    /// Pixels per row.
    pub inputs: usize,
    /// Grid width (for mirroring); `inputs` is `width * height`.
    pub width: usize,
    /// `rows * inputs` values, each 0 or 1.
    pub pixels: Vec<u8>,
    /// One `(linear, angular)` per row, unit length.
    pub targets: Vec<[f32; 2]>,
    /// Rows dropped while reading because their target was (0, 0) and has no direction.
    pub dropped: usize,
    /// Rows skipped because their `bad` column is 1.
    pub soft_deleted: usize,
}

impl Rows {
    /// Number of rows.
    pub fn len(&self) -> usize {
        self.targets.len()
    }

    /// No rows.
    pub fn is_empty(&self) -> bool {
        self.targets.is_empty()
    }

    /// Row `i`'s pixels.
    pub fn row(&self, i: usize) -> &[u8] {
        &self.pixels[i * self.inputs..(i + 1) * self.inputs]
    }

    /// The rows whose grid has a line cell, and how many were left out.
    pub fn without_empty(&self) -> (Rows, usize) {
        let keep: Vec<usize> = (0..self.len())
            .filter(|&i| self.row(i).contains(&1))
            .collect();
        let kept = Rows {
            dropped: self.dropped,
            soft_deleted: self.soft_deleted,
            ..self.select(&keep)
        };
        (kept, self.len() - keep.len())
    }

    /// The rows at `indices`, in that order.
    pub fn select(&self, indices: &[usize]) -> Rows {
        let mut out = Rows {
            inputs: self.inputs,
            width: self.width,
            ..Rows::default()
        };
        for &i in indices {
            out.pixels.extend_from_slice(self.row(i));
            out.targets.push(self.targets[i]);
        }
        out
    }

    /// These rows followed by each one mirrored left-right with its angular velocity negated
    /// (the paper's augmentation).
    pub fn with_mirrored(&self) -> Rows {
        let mut out = self.clone();
        for i in 0..self.len() {
            for line in self.row(i).chunks_exact(self.width) {
                out.pixels.extend(line.iter().rev());
            }
            let [l, a] = self.targets[i];
            out.targets.push([l, -a]);
        }
        out
    }

    /// Splits into (train, test, validation) by the percentages `split` (summing to 100), after a
    /// seeded shuffle of the row order.
    pub fn split(&self, split: [u32; 3], seed: u64) -> Result<(Rows, Rows, Rows)> {
        if split.iter().sum::<u32>() != 100 {
            bail!(
                "split {}/{}/{} does not add up to 100",
                split[0],
                split[1],
                split[2]
            );
        }
        let mut order: Vec<usize> = (0..self.len()).collect();
        shuffle(&mut order, seed);
        let n = self.len();
        let a = n * split[0] as usize / 100;
        let b = a + n * split[1] as usize / 100;
        Ok((
            self.select(&order[..a]),
            self.select(&order[a..b]),
            self.select(&order[b..]),
        ))
    }
}

/// A small, fast, seedable generator (SplitMix64), so that runs repeat for a seed.
#[derive(Clone, Debug)]
pub struct Rng(u64);

impl Rng {
    /// A generator for `seed`.
    pub fn new(seed: u64) -> Rng {
        Rng(seed ^ 0x5851_F42D_4C95_7F2D)
    }

    /// The generator's state, to save it.
    pub fn state(&self) -> u64 {
        self.0
    }

    /// A generator resumed from [`Rng::state`].
    pub fn from_state(state: u64) -> Rng {
        Rng(state)
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }

    /// Uniform in [0, n).
    pub fn below(&mut self, n: usize) -> usize {
        (((self.next_u64() >> 32) * n as u64) >> 32) as usize
    }
}

/// Fisher–Yates shuffle with [`Rng`].
pub fn shuffle<T>(items: &mut [T], seed: u64) {
    let mut rng = Rng::new(seed);
    for i in (1..items.len()).rev() {
        items.swap(i, rng.below(i + 1));
    }
}

/// Reads a dataset CSV with `inputs` pixel columns. Errors name the row and the column.
pub fn read(path: &Path, inputs: usize) -> Result<Rows> {
    parse_at(path, &crate::paths::read_to_string(path)?, inputs)
}

/// Parses the `text` already read from `path`; errors name the file, the row and the column.
pub fn parse_at(path: &Path, text: &str, inputs: usize) -> Result<Rows> {
    parse(text, inputs).with_context(|| path.display().to_string())
}

/// Parses dataset CSV text (see [`read`]).
pub fn parse(text: &str, inputs: usize) -> Result<Rows> {
    let mut lines = text.lines();
    let header = lines.next().context("empty file")?;
    let cols: Vec<&str> = header.split(',').map(str::trim).collect();
    // `trajguide preprocess` writes a `frame` column right after the pixels; it is skipped.
    let frame_column = cols.get(inputs) == Some(&"frame");
    let labels = inputs + usize::from(frame_column);
    if cols.len() < labels + 2
        || !pixel_header(&cols, inputs)
        || cols[labels] != "linear"
        || cols[labels + 1] != "angular"
    {
        bail!(
            "header must be p0,...,p{}[,frame],linear,angular[,...]",
            inputs - 1
        );
    }
    let bad_column = cols.iter().position(|&c| c == "bad");
    let side = (inputs as f64).sqrt() as usize;
    let width = if side * side == inputs { side } else { inputs };
    let mut rows = Rows {
        inputs,
        width,
        ..Rows::default()
    };
    for (row, line) in data_rows(lines) {
        if let Some(b) = bad_column {
            match line.split(',').nth(b).map(str::trim) {
                Some("1") => {
                    rows.soft_deleted += 1;
                    continue;
                }
                Some("0") => {}
                other => bail!("row {row}: `bad` is {other:?}, expected 0 or 1"),
            }
        }
        let mut fields = line.split(',');
        pixels(&mut fields, inputs, row, |_, on| {
            rows.pixels.push(u8::from(on))
        })?;
        if frame_column {
            fields.next();
        }
        let mut number = |name: &str| -> Result<f32> {
            let v = fields
                .next()
                .with_context(|| format!("row {row}: `{name}` is missing"))?;
            let x: f32 = v
                .trim()
                .parse()
                .with_context(|| format!("row {row}: `{name}` is `{v}`, not a number"))?;
            if !x.is_finite() {
                bail!("row {row}: `{name}` is not finite");
            }
            Ok(x)
        };
        let (l, a) = (number("linear")?, number("angular")?);
        let norm = l.hypot(a);
        if norm < 1e-6 {
            rows.pixels.truncate(rows.pixels.len() - inputs);
            rows.dropped += 1;
            continue;
        }
        rows.targets.push([l / norm, a / norm]);
    }
    if rows.is_empty() {
        bail!("no labelled rows");
    }
    Ok(rows)
}

/// The data rows after the header, numbered from 1 as errors name them (by line, so a blank
/// line, which is skipped, still counts).
fn data_rows(lines: std::str::Lines<'_>) -> impl Iterator<Item = (usize, &str)> {
    lines
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(r, l)| (r + 1, l))
}

/// Whether a header starts with the pixel columns `p0..p{inputs-1}`.
fn pixel_header(cols: &[&str], inputs: usize) -> bool {
    cols.len() >= inputs && (0..inputs).all(|i| cols[i] == format!("p{i}"))
}

/// Reads the `inputs` pixel fields of data row `row` from `fields`, handing each to `put`.
fn pixels<'a>(
    fields: &mut impl Iterator<Item = &'a str>,
    inputs: usize,
    row: usize,
    mut put: impl FnMut(usize, bool),
) -> Result<()> {
    for i in 0..inputs {
        match fields.next().map(str::trim) {
            Some("0") => put(i, false),
            Some("1") => put(i, true),
            Some(other) => bail!("row {row}: p{i} is `{other}`, expected 0 or 1"),
            None => bail!("row {row}: only {i} of {inputs} pixel columns"),
        }
    }
    Ok(())
}

/// The grids of a dataset CSV with `inputs` pixel columns, labelled or not (`trajguide
/// model infer`, int8 calibration): extra columns are ignored, and the `frame` column's values
/// come back too when the file has one. Errors name the file, the row and the column.
pub fn read_grids(path: &Path, inputs: usize) -> Result<(Vec<Grid>, Option<Vec<String>>)> {
    let text = crate::paths::read_to_string(path)?;
    parse_grids(&text, inputs).with_context(|| path.display().to_string())
}

/// Parses the text of [`read_grids`].
pub fn parse_grids(text: &str, inputs: usize) -> Result<(Vec<Grid>, Option<Vec<String>>)> {
    let mut lines = text.lines();
    let header = lines.next().context("empty file")?;
    let cols: Vec<&str> = header.split(',').map(str::trim).collect();
    if !pixel_header(&cols, inputs) {
        bail!("header must start with p0,...,p{}", inputs - 1);
    }
    let side = (inputs as f64).sqrt() as usize;
    let (gw, gh) = if side * side == inputs {
        (side, side)
    } else {
        (inputs.min(64), inputs.div_ceil(64))
    };
    let frame_column = cols.iter().position(|&c| c == "frame");
    let (mut grids, mut frames) = (Vec::new(), Vec::new());
    for (row, line) in data_rows(lines) {
        if let Some(c) = frame_column {
            frames.push(line.split(',').nth(c).unwrap_or("").trim().to_owned());
        }
        let mut grid = Grid::new(gw, gh);
        pixels(&mut line.split(','), inputs, row, |i, on| {
            grid.set_bit(i, on)
        })?;
        grids.push(grid);
    }
    if grids.is_empty() {
        bail!("no data rows");
    }
    Ok((grids, frame_column.map(|_| frames)))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn csv(rows: &[(&[u8], f32, f32)]) -> String {
        let n = rows[0].0.len();
        let mut s = (0..n).map(|i| format!("p{i},")).collect::<String>();
        s.push_str("linear,angular,run\n");
        for (px, l, a) in rows {
            for p in *px {
                s.push_str(&format!("{p},"));
            }
            s.push_str(&format!("{l},{a},7\n"));
        }
        s
    }

    #[test]
    fn rows_marked_bad_are_skipped_and_counted() {
        let mut text = String::from("p0,p1,linear,angular,t,bad\n");
        text.push_str("1,0,1,0,0.0,0\n0,1,0,1,0.1,1\n1,1,0.6,0.8,0.2,0\n");
        let rows = parse(&text, 2).unwrap();
        assert_eq!((rows.len(), rows.soft_deleted), (2, 1));
        assert_eq!(rows.row(1), &[1, 1]);
        let e = parse("p0,p1,linear,angular,bad\n1,0,1,0,yes\n", 2).unwrap_err();
        assert!(e.to_string().contains("`bad`"), "{e}");
        let e = parse("p0,p1,linear,angular,bad\n0,1,0,1,1\n", 2).unwrap_err();
        assert!(e.to_string().contains("no labelled rows"), "{e}");
    }

    #[test]
    fn targets_are_normalised_and_zero_rows_dropped() {
        let text = csv(&[(&[1, 0, 0, 1], 3.0, 4.0), (&[0, 0, 0, 0], 0.0, 0.0)]);
        let rows = parse(&text, 4).unwrap();
        assert_eq!(rows.len(), 1);
        assert_eq!(rows.dropped, 1);
        assert_eq!(rows.targets[0], [0.6, 0.8]);
        assert_eq!(rows.row(0), &[1, 0, 0, 1]);
        assert_eq!(rows.soft_deleted, 0);
    }

    #[test]
    fn mirroring_reverses_each_grid_row_and_negates_angular() {
        let text = csv(&[(&[1, 0, 0, 0], 0.6, 0.8)]);
        let rows = parse(&text, 4).unwrap().with_mirrored();
        assert_eq!(rows.len(), 2);
        assert_eq!(rows.row(1), &[0, 1, 0, 0]);
        assert_eq!(rows.targets[1], [0.6, -0.8]);
    }

    #[test]
    fn split_is_a_seeded_partition() {
        let px: Vec<[u8; 4]> = (0..50u8).map(|i| [i & 1, i >> 1 & 1, 0, 1]).collect();
        let list: Vec<(&[u8], f32, f32)> = px
            .iter()
            .enumerate()
            .map(|(i, p)| (&p[..], 1.0, i as f32))
            .collect();
        let rows = parse(&csv(&list), 4).unwrap();
        let (a, b, c) = rows.split([72, 20, 8], 3).unwrap();
        assert_eq!((a.len(), b.len(), c.len()), (36, 10, 4));
        let mut all: Vec<u32> = [&a, &b, &c]
            .iter()
            .flat_map(|r| r.targets.iter().map(|t| (t[1] / t[0]).round() as u32))
            .collect();
        all.sort_unstable();
        assert_eq!(all, (0..50).collect::<Vec<_>>());
        assert_eq!(rows.split([72, 20, 8], 3).unwrap().0, a);
        assert_ne!(rows.split([72, 20, 8], 4).unwrap().0, a);
        assert!(rows.split([70, 20, 8], 3).is_err());
    }

    #[test]
    fn errors_name_row_and_column() {
        let e = parse("p0,p1,linear,angular\n0,2,1,0\n", 2).unwrap_err();
        assert_eq!(e.to_string(), "row 1: p1 is `2`, expected 0 or 1");
        let e = parse("p0,p1,linear,angular\n0,1,x,0\n", 2).unwrap_err();
        assert_eq!(e.to_string(), "row 1: `linear` is `x`, not a number");
        let e = parse("p0,p1,linear\n", 2).unwrap_err();
        assert!(e.to_string().contains("header"));
    }
}
