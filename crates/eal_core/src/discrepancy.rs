//! Prediction Discrepancy between two overlapping frames.
//!
//! Both frames' predicted boxes are restricted to the overlap region (a box belongs to it when
//! its centre lies inside, inclusive). Per class, the boxes of the two frames are matched as
//! multisets; the unmatched remainder counts, except that unmatched boxes are taken first from
//! the *ignorable* ones: smaller than `min_size` on a side, or closer than `border` pixels to an
//! edge of the region. The discrepancy is the sum over classes.

use std::collections::HashMap;

use crate::error::{EalError, Result};

/// An axis-aligned rectangle `x0, y0, x1, y1` in pixels.
pub type Rect = [f64; 4];

/// Thresholds of the ignorable boxes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ignore {
    /// A box whose smaller side is below this (pixels) is ignorable.
    pub min_size: f64,
    /// A box closer than this (pixels) to an edge of its region is ignorable.
    pub border: f64,
}

impl Default for Ignore {
    fn default() -> Self {
        Ignore {
            min_size: 24.0,
            border: 16.0,
        }
    }
}

impl Ignore {
    /// Checks both thresholds are finite and non-negative.
    pub fn validate(&self) -> Result<()> {
        for (name, v) in [("min_size", self.min_size), ("border", self.border)] {
            if !v.is_finite() || v < 0.0 {
                return Err(EalError::invalid(
                    name,
                    format!("must be finite and >= 0, got {v}"),
                ));
            }
        }
        Ok(())
    }
}

/// One frame's predictions: boxes and their classes, the same length.
#[derive(Debug, Clone, Copy)]
pub struct Detections<'a> {
    pub boxes: &'a [Rect],
    pub classes: &'a [i64],
}

/// Checks that boxes are finite with `x0 <= x1`, `y0 <= y1`, and match the classes in length.
pub fn validate_detections(d: &Detections, argument: &str) -> Result<()> {
    if d.boxes.len() != d.classes.len() {
        return Err(EalError::invalid(
            argument,
            format!("{} boxes but {} classes", d.boxes.len(), d.classes.len()),
        ));
    }
    for (k, b) in d.boxes.iter().enumerate() {
        validate_rect(b, argument, &format!("box {k}"))?;
    }
    Ok(())
}

/// Checks a rectangle is finite and ordered.
pub fn validate_rect(r: &Rect, argument: &str, what: &str) -> Result<()> {
    if r.iter().any(|v| !v.is_finite()) {
        return Err(EalError::invalid(
            argument,
            format!("{what} {r:?} is not finite"),
        ));
    }
    if r[2] < r[0] || r[3] < r[1] {
        return Err(EalError::invalid(
            argument,
            format!("{what} {r:?} has x1 < x0 or y1 < y0"),
        ));
    }
    Ok(())
}

/// Checks a region is a valid rectangle with non-negative coordinates and, when the frame
/// size `(width, height)` is known, inside the frame.
pub fn validate_region(r: &Rect, argument: &str, frame: Option<(f64, f64)>) -> Result<()> {
    validate_rect(r, argument, "region")?;
    if r[0] < 0.0 || r[1] < 0.0 {
        return Err(EalError::invalid(
            argument,
            format!("region {r:?} starts outside the frame"),
        ));
    }
    if let Some((w, h)) = frame {
        if r[2] > w || r[3] > h {
            return Err(EalError::invalid(
                argument,
                format!("region {r:?} leaves the {w} x {h} frame"),
            ));
        }
    }
    Ok(())
}

/// Per class: (restricted boxes, of which ignorable).
fn restricted_counts(
    d: &Detections,
    region: &Rect,
    ignore: Ignore,
    counts: &mut HashMap<i64, [u32; 4]>,
    side: usize,
) {
    for (b, &c) in d.boxes.iter().zip(d.classes) {
        let cx = 0.5 * (b[0] + b[2]);
        let cy = 0.5 * (b[1] + b[3]);
        if cx < region[0] || cx > region[2] || cy < region[1] || cy > region[3] {
            continue;
        }
        let small = (b[2] - b[0]).min(b[3] - b[1]) < ignore.min_size;
        let near_edge = b[0] - region[0] < ignore.border
            || region[2] - b[2] < ignore.border
            || b[1] - region[1] < ignore.border
            || region[3] - b[3] < ignore.border;
        let entry = counts.entry(c).or_insert([0; 4]);
        entry[2 * side] += 1;
        if small || near_edge {
            entry[2 * side + 1] += 1;
        }
    }
}

/// The discrepancy of one pair, without input checks (the batch checks once up front).
fn pair_unchecked(
    a: &Detections,
    b: &Detections,
    region_a: &Rect,
    region_b: &Rect,
    ignore: Ignore,
    counts: &mut HashMap<i64, [u32; 4]>,
) -> u32 {
    counts.clear();
    restricted_counts(a, region_a, ignore, counts, 0);
    restricted_counts(b, region_b, ignore, counts, 1);
    counts
        .values()
        .map(|&[na, ka, nb, kb]| {
            if na >= nb {
                (na - nb).saturating_sub(ka)
            } else {
                (nb - na).saturating_sub(kb)
            }
        })
        .sum()
}

/// The Prediction Discrepancy of one pair of frames. `region_a` and `region_b` are the overlap
/// region in each frame's own pixel coordinates.
pub fn pair(
    a: &Detections,
    b: &Detections,
    region_a: &Rect,
    region_b: &Rect,
    ignore: Ignore,
) -> Result<u32> {
    validate_detections(a, "boxes_a")?;
    validate_detections(b, "boxes_b")?;
    validate_region(region_a, "region_a", None)?;
    validate_region(region_b, "region_b", None)?;
    ignore.validate()?;
    Ok(pair_unchecked(
        a,
        b,
        region_a,
        region_b,
        ignore,
        &mut HashMap::new(),
    ))
}

/// The predictions of a whole collection buffer in flat arrays: frame `m` owns rows
/// `offsets[m]..offsets[m + 1]` of `boxes` and `classes`.
#[derive(Debug, Clone, Copy)]
pub struct Buffer<'a> {
    pub boxes: &'a [Rect],
    pub classes: &'a [i64],
    pub offsets: &'a [i64],
}

impl<'a> Buffer<'a> {
    /// The number of frames.
    pub fn len(&self) -> usize {
        self.offsets.len().saturating_sub(1)
    }

    /// Whether the buffer holds no frame.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Checks the offsets and every box.
    pub fn validate(&self) -> Result<()> {
        validate_offsets(self.offsets, self.boxes.len())?;
        validate_detections(
            &Detections {
                boxes: self.boxes,
                classes: self.classes,
            },
            "boxes",
        )
    }

    /// Frame `m`'s predictions (offsets already validated).
    pub fn frame(&self, m: usize) -> Detections<'a> {
        let (lo, hi) = (self.offsets[m] as usize, self.offsets[m + 1] as usize);
        Detections {
            boxes: &self.boxes[lo..hi],
            classes: &self.classes[lo..hi],
        }
    }
}

/// Checks `offsets` is non-empty, starts at 0, never decreases and ends at `rows`.
pub fn validate_offsets(offsets: &[i64], rows: usize) -> Result<()> {
    if offsets.is_empty() {
        return Err(EalError::invalid(
            "offsets",
            "must hold M + 1 values, got none",
        ));
    }
    if offsets[0] != 0 {
        return Err(EalError::invalid(
            "offsets",
            format!("must start at 0, starts at {}", offsets[0]),
        ));
    }
    if let Some(w) = offsets.windows(2).position(|w| w[1] < w[0]) {
        return Err(EalError::invalid(
            "offsets",
            format!(
                "decrease at position {}: {} then {}",
                w + 1,
                offsets[w],
                offsets[w + 1]
            ),
        ));
    }
    let last = *offsets.last().unwrap_or(&0);
    if last != rows as i64 {
        return Err(EalError::invalid(
            "offsets",
            format!("end at {last}, but there are {rows} rows"),
        ));
    }
    Ok(())
}

/// Per-pair discrepancies and per-frame means of a batch.
#[derive(Debug, Clone, PartialEq)]
pub struct BatchDiscrepancy {
    /// One value per pair.
    pub pairs: Vec<u32>,
    /// Per frame, the mean over the pairs it takes part in (either side); 0 when none.
    pub frames: Vec<f64>,
}

/// The discrepancy of every listed pair of frames of `buffer`, and each frame's mean over its
/// pairs. Each unordered neighbour pair should be listed once: it counts for both frames.
/// `frame_size` `(width, height)`, when known, bounds the regions.
pub fn batch(
    buffer: &Buffer,
    pairs: &[[i64; 2]],
    regions_a: &[Rect],
    regions_b: &[Rect],
    ignore: Ignore,
    frame_size: Option<(f64, f64)>,
) -> Result<BatchDiscrepancy> {
    use rayon::prelude::*;

    buffer.validate()?;
    ignore.validate()?;
    if let Some((w, h)) = frame_size {
        // A NaN size would make every bound check below false, so pass silently.
        if !(w.is_finite() && h.is_finite() && w > 0.0 && h > 0.0) {
            return Err(EalError::invalid(
                "frame_size",
                format!("({w}, {h}) is not a finite positive (width, height)"),
            ));
        }
    }
    let m = buffer.len();
    if regions_a.len() != pairs.len() || regions_b.len() != pairs.len() {
        return Err(EalError::invalid(
            "regions",
            format!(
                "{} pairs but {} and {} regions",
                pairs.len(),
                regions_a.len(),
                regions_b.len()
            ),
        ));
    }
    for (k, p) in pairs.iter().enumerate() {
        if p.iter().any(|&f| f < 0 || f as u64 >= m as u64) {
            return Err(EalError::invalid(
                "pairs",
                format!("pair {k} {p:?} names a frame outside 0..{m}"),
            ));
        }
        validate_region(&regions_a[k], "regions_a", frame_size)?;
        validate_region(&regions_b[k], "regions_b", frame_size)?;
    }
    let values: Vec<u32> = pairs
        .par_iter()
        .zip(regions_a.par_iter().zip(regions_b.par_iter()))
        .map_init(HashMap::new, |counts, (p, (ra, rb))| {
            let a = buffer.frame(p[0] as usize);
            let b = buffer.frame(p[1] as usize);
            pair_unchecked(&a, &b, ra, rb, ignore, counts)
        })
        .collect();
    let mut sums = vec![0.0f64; m];
    let mut counts = vec![0u32; m];
    for (p, &v) in pairs.iter().zip(&values) {
        for &f in p {
            sums[f as usize] += v as f64;
            counts[f as usize] += 1;
        }
    }
    let frames = sums
        .iter()
        .zip(&counts)
        .map(|(&s, &c)| if c == 0 { 0.0 } else { s / c as f64 })
        .collect();
    Ok(BatchDiscrepancy {
        pairs: values,
        frames,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const FULL: Rect = [0.0, 0.0, 640.0, 640.0];

    fn d<'a>(boxes: &'a [Rect], classes: &'a [i64]) -> Detections<'a> {
        Detections { boxes, classes }
    }

    #[test]
    fn figure_two_left_apple_matched_pot_unmatched() {
        let apple_a = [100.0, 100.0, 200.0, 200.0];
        let pot_a = [300.0, 300.0, 400.0, 400.0];
        let apple_b = [120.0, 110.0, 220.0, 210.0];
        let a = [apple_a, pot_a];
        let b = [apple_b];
        let v = pair(
            &d(&a, &[0, 1]),
            &d(&b, &[0]),
            &FULL,
            &FULL,
            Ignore::default(),
        )
        .unwrap();
        assert_eq!(v, 1);
    }

    #[test]
    fn figure_two_right_mug_and_book_unmatched() {
        let a = [[100.0, 100.0, 200.0, 200.0]];
        let b = [[110.0, 100.0, 210.0, 200.0]];
        let v = pair(&d(&a, &[2]), &d(&b, &[3]), &FULL, &FULL, Ignore::default()).unwrap();
        assert_eq!(v, 2);
    }

    #[test]
    fn duplicates_and_ignorable_boxes() {
        let big = [100.0, 100.0, 200.0, 200.0];
        let small = [300.0, 300.0, 310.0, 310.0];
        // Three mugs in A (one small), one in B: 2 unmatched, 1 of them ignorable.
        let a = [big, big, small];
        let b = [big];
        let v = pair(
            &d(&a, &[2, 2, 2]),
            &d(&b, &[2]),
            &FULL,
            &FULL,
            Ignore::default(),
        )
        .unwrap();
        assert_eq!(v, 1);
        // A box outside the region does not count at all.
        let left_half = [0.0, 0.0, 320.0, 640.0];
        let right = [[500.0, 100.0, 600.0, 200.0]];
        let v = pair(
            &d(&right, &[1]),
            &d(&[], &[]),
            &left_half,
            &FULL,
            Ignore::default(),
        )
        .unwrap();
        assert_eq!(v, 0);
        // Near the region's edge: ignorable.
        let edge = [[0.0, 100.0, 100.0, 200.0]];
        let v = pair(
            &d(&edge, &[1]),
            &d(&[], &[]),
            &FULL,
            &FULL,
            Ignore::default(),
        )
        .unwrap();
        assert_eq!(v, 0);
    }

    #[test]
    fn bad_input_is_an_error() {
        let bad = [[10.0, 0.0, 5.0, 5.0]];
        assert!(pair(
            &d(&bad, &[0]),
            &d(&[], &[]),
            &FULL,
            &FULL,
            Ignore::default()
        )
        .is_err());
        let nan = [[f64::NAN, 0.0, 5.0, 5.0]];
        assert!(pair(
            &d(&nan, &[0]),
            &d(&[], &[]),
            &FULL,
            &FULL,
            Ignore::default()
        )
        .is_err());
        let ok = [[0.0, 0.0, 5.0, 5.0]];
        assert!(pair(
            &d(&ok, &[0, 1]),
            &d(&[], &[]),
            &FULL,
            &FULL,
            Ignore::default()
        )
        .is_err());
        let outside = [-5.0, 0.0, 5.0, 5.0];
        assert!(pair(
            &d(&[], &[]),
            &d(&[], &[]),
            &outside,
            &FULL,
            Ignore::default()
        )
        .is_err());
    }

    #[test]
    fn batch_means_over_pairs() {
        let boxes = [[100.0, 100.0, 200.0, 200.0], [100.0, 100.0, 200.0, 200.0]];
        let classes = [0, 1];
        let offsets = [0, 1, 2, 2];
        let buffer = Buffer {
            boxes: &boxes,
            classes: &classes,
            offsets: &offsets,
        };
        let out = batch(
            &buffer,
            &[[0, 1], [0, 2]],
            &[FULL, FULL],
            &[FULL, FULL],
            Ignore::default(),
            Some((640.0, 640.0)),
        )
        .unwrap();
        assert_eq!(out.pairs, vec![2, 1]);
        assert_eq!(out.frames, vec![1.5, 2.0, 1.0]);
        assert!(batch(
            &buffer,
            &[[0, 3]],
            &[FULL],
            &[FULL],
            Ignore::default(),
            None
        )
        .is_err());
        let too_big = [0.0, 0.0, 700.0, 640.0];
        assert!(batch(
            &buffer,
            &[[0, 1]],
            &[too_big],
            &[FULL],
            Ignore::default(),
            Some((640.0, 640.0))
        )
        .is_err());
        // A size that is not finite and positive would pass every bound: refused.
        for size in [
            (f64::NAN, 640.0),
            (f64::INFINITY, 640.0),
            (-640.0, 640.0),
            (640.0, 0.0),
        ] {
            let err = batch(
                &buffer,
                &[[0, 1]],
                &[too_big],
                &[FULL],
                Ignore::default(),
                Some(size),
            )
            .unwrap_err();
            assert!(err.to_string().contains("frame_size"), "{err}");
        }
    }
}
