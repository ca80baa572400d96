//! Class-Conditioned Matching Similarity (CCMS, from PPAL) between images.
//!
//! For images `i`, `j` with valid objects (score > `min_score`) of classes `c_k`, scores `s_k`
//! and L2-normalised features `f_k`:
//! `S(i -> j) = sum_k s_k m_k / sum_k s_k`, `m_k` the best cosine of `f_k` to a valid object
//! of the same class in `j`, or -1 if `j` has none; `CCMS(i, j) = (S(i -> j) + S(j -> i)) / 2`.
//! Two images without valid objects have similarity 1; exactly one without, -1.

use rayon::prelude::*;

use crate::discrepancy::validate_offsets;
use crate::error::{EalError, Result};

/// The objects of all images in flat arrays: image `m` owns rows `offsets[m]..offsets[m + 1]`.
#[derive(Debug, Clone, Copy)]
pub struct Objects<'a> {
    /// Class of each object, `(N,)`.
    pub classes: &'a [i64],
    /// Confidence of each object, `(N,)`.
    pub scores: &'a [f32],
    /// Feature rows, `(N, dim)` row-major.
    pub features: &'a [f32],
    /// Feature dimension `D`.
    pub dim: usize,
    /// `(M + 1,)` row offsets of the images.
    pub offsets: &'a [i64],
}

/// One image's valid objects, grouped by class (classes ascending).
struct Image {
    /// `(class, start, end)` ranges into the image's rows of `features` / `scores`.
    groups: Vec<(i64, usize, usize)>,
    features: Vec<f32>,
    scores: Vec<f32>,
    score_sum: f64,
}

fn validate(objects: &Objects, min_score: f32) -> Result<()> {
    let n = objects.classes.len();
    if objects.scores.len() != n {
        return Err(EalError::invalid(
            "scores",
            format!("{} scores for {n} objects", objects.scores.len()),
        ));
    }
    if objects.dim == 0 && n > 0 {
        return Err(EalError::invalid("features", "feature dimension is 0"));
    }
    if objects.features.len() != n * objects.dim {
        return Err(EalError::invalid(
            "features",
            format!(
                "{} values for {n} objects of dimension {}",
                objects.features.len(),
                objects.dim
            ),
        ));
    }
    validate_offsets(objects.offsets, n)?;
    let images = objects.offsets.len() - 1;
    if images > MAX_IMAGES {
        return Err(EalError::invalid(
            "offsets",
            format!("name {images} images; CCMS takes at most {MAX_IMAGES} (its output is M x M)"),
        ));
    }
    if !min_score.is_finite() || min_score < 0.0 {
        return Err(EalError::invalid(
            "min_score",
            format!("must be finite and >= 0, got {min_score}"),
        ));
    }
    if let Some(k) = objects.scores.iter().position(|s| !s.is_finite()) {
        return Err(EalError::invalid(
            "scores",
            format!("score {} of object {k} is not finite", objects.scores[k]),
        ));
    }
    if let Some(k) = objects.features.iter().position(|v| !v.is_finite()) {
        return Err(EalError::invalid(
            "features",
            format!("feature value of object {} is not finite", k / objects.dim),
        ));
    }
    Ok(())
}

fn prepare(objects: &Objects, m: usize, min_score: f32) -> Image {
    let dim = objects.dim;
    let (lo, hi) = (objects.offsets[m] as usize, objects.offsets[m + 1] as usize);
    let mut valid: Vec<usize> = (lo..hi)
        .filter(|&k| objects.scores[k] > min_score)
        .collect();
    valid.sort_by_key(|&k| (objects.classes[k], k));
    let mut features = Vec::with_capacity(valid.len() * dim);
    let mut scores = Vec::with_capacity(valid.len());
    let mut groups: Vec<(i64, usize, usize)> = Vec::new();
    for (row, &k) in valid.iter().enumerate() {
        let f = &objects.features[k * dim..(k + 1) * dim];
        let norm = f
            .iter()
            .map(|v| (*v as f64) * (*v as f64))
            .sum::<f64>()
            .sqrt();
        let inv = if norm > 0.0 { (1.0 / norm) as f32 } else { 0.0 };
        features.extend(f.iter().map(|v| v * inv));
        scores.push(objects.scores[k]);
        let c = objects.classes[k];
        match groups.last_mut() {
            Some(g) if g.0 == c => g.2 = row + 1,
            _ => groups.push((c, row, row + 1)),
        }
    }
    let score_sum = scores.iter().map(|&s| s as f64).sum();
    Image {
        groups,
        features,
        scores,
        score_sum,
    }
}

#[inline]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    // Eight independent accumulators let the compiler vectorise without reassociation flags.
    let mut acc = [0.0f32; 8];
    let chunks_a = a.chunks_exact(8);
    let chunks_b = b.chunks_exact(8);
    let (rest_a, rest_b) = (chunks_a.remainder(), chunks_b.remainder());
    for (x, y) in chunks_a.zip(chunks_b) {
        for l in 0..8 {
            acc[l] += x[l] * y[l];
        }
    }
    let mut total: f32 = acc.iter().sum();
    for (x, y) in rest_a.iter().zip(rest_b) {
        total += x * y;
    }
    total
}

/// Both directions of the pair's matching similarity, `(S(i -> j), S(j -> i))`.
fn directed(
    a: &Image,
    b: &Image,
    dim: usize,
    best_a: &mut Vec<f32>,
    best_b: &mut Vec<f32>,
) -> (f64, f64) {
    best_a.clear();
    best_a.resize(a.scores.len(), -1.0);
    best_b.clear();
    best_b.resize(b.scores.len(), -1.0);
    let (mut ga, mut gb) = (0, 0);
    while ga < a.groups.len() && gb < b.groups.len() {
        let (ca, sa, ea) = a.groups[ga];
        let (cb, sb, eb) = b.groups[gb];
        if ca < cb {
            ga += 1;
        } else if cb < ca {
            gb += 1;
        } else {
            let rows_b = &b.features[sb * dim..eb * dim];
            for (fa, best_p) in a.features[sa * dim..ea * dim]
                .chunks_exact(dim)
                .zip(&mut best_a[sa..ea])
            {
                for (fb, best_q) in rows_b.chunks_exact(dim).zip(&mut best_b[sb..eb]) {
                    let cos = dot(fa, fb);
                    *best_p = best_p.max(cos);
                    *best_q = best_q.max(cos);
                }
            }
            ga += 1;
            gb += 1;
        }
    }
    let weighted = |img: &Image, best: &[f32]| {
        img.scores
            .iter()
            .zip(best)
            .map(|(&s, &m)| s as f64 * m as f64)
            .sum::<f64>()
            / img.score_sum
    };
    (weighted(a, best_a), weighted(b, best_b))
}

/// The most images one CCMS call takes: its `(M, M)` `f32` output is then at most 1 GiB
/// (a selection compares a pool of 3A frames and the annotated ones: hundreds).
pub const MAX_IMAGES: usize = 16_384;

/// The `(M, M)` CCMS matrix, row-major, computed in parallel over rows.
pub fn ccms(objects: &Objects, min_score: f32) -> Result<Vec<f32>> {
    validate(objects, min_score)?;
    let m = objects.offsets.len() - 1;
    let dim = objects.dim;
    let images: Vec<Image> = (0..m)
        .into_par_iter()
        .map(|i| prepare(objects, i, min_score))
        .collect();
    // Upper triangle, row by row: row i holds CCMS(i, j) for j >= i.
    let rows: Vec<Vec<f32>> = (0..m)
        .into_par_iter()
        .map_init(
            || (Vec::new(), Vec::new()),
            |(best_a, best_b), i| {
                let a = &images[i];
                (i..m)
                    .map(|j| {
                        let b = &images[j];
                        match (a.scores.is_empty(), b.scores.is_empty()) {
                            (true, true) => 1.0,
                            (true, false) | (false, true) => -1.0,
                            _ => {
                                let (s_ab, s_ba) = directed(a, b, dim, best_a, best_b);
                                (0.5 * (s_ab + s_ba)) as f32
                            }
                        }
                    })
                    .collect()
            },
        )
        .collect();
    let mut out = vec![0.0f32; m * m];
    for (i, row) in rows.iter().enumerate() {
        for (offset, &v) in row.iter().enumerate() {
            let j = i + offset;
            out[i * m + j] = v;
            out[j * m + i] = v;
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The similarity of 2-d objects (`features` two numbers per object).
    fn similarity(classes: &[i64], scores: &[f32], features: &[f32], offsets: &[i64]) -> Vec<f32> {
        let objects = Objects {
            classes,
            scores,
            features,
            dim: 2,
            offsets,
        };
        ccms(&objects, 0.05).unwrap()
    }

    #[test]
    fn empty_images_and_class_mismatch() {
        // Image 0: one class-0 object; image 1: one class-1 object; images 2, 3: nothing valid.
        let s = similarity(
            &[0, 1, 0],
            &[0.9, 0.8, 0.01],
            &[1.0, 0.0, 0.0, 1.0, 1.0, 1.0],
            &[0, 1, 2, 3, 3],
        );
        assert_eq!(s[0], 1.0);
        assert_eq!(s[1], -1.0);
        assert_eq!(s[2], -1.0);
        assert_eq!(s[2 * 4 + 3], 1.0);
        assert_eq!(s[4], -1.0);
    }

    #[test]
    fn score_weighted_best_match() {
        // Image 0: two class-0 objects (scores 1 and 3); image 1: one class-0 object.
        let s = similarity(
            &[0, 0, 0],
            &[1.0, 3.0, 1.0],
            &[1.0, 0.0, 0.0, 2.0, 1.0, 0.0],
            &[0, 2, 3],
        );
        // S(0 -> 1) = (1 * 1 + 3 * 0) / 4 = 0.25; S(1 -> 0) = 1.
        assert!((s[1] - 0.625).abs() < 1e-6);
        assert_eq!(s[1], s[2]);
    }

    #[test]
    fn bad_input() {
        let objects = Objects {
            classes: &[0],
            scores: &[f32::NAN],
            features: &[1.0],
            dim: 1,
            offsets: &[0, 1],
        };
        assert!(ccms(&objects, 0.05).is_err());
        let objects = Objects {
            classes: &[0],
            scores: &[0.5],
            features: &[1.0],
            dim: 1,
            offsets: &[0, 2],
        };
        assert!(ccms(&objects, 0.05).is_err());
    }

    #[test]
    fn too_many_images_is_an_error_before_any_allocation() {
        // A million empty images: an M x M output of 4 TB, refused up front.
        let offsets = vec![0i64; 1_000_001];
        let objects = Objects {
            classes: &[],
            scores: &[],
            features: &[],
            dim: 1,
            offsets: &offsets,
        };
        let err = ccms(&objects, 0.05).unwrap_err();
        assert!(err.to_string().contains("at most 16384"), "{err}");
    }
}
