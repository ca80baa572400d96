//! k-medoids on a precomputed similarity, with fixed medoids.
//!
//! The fixed points (the frames already annotated) are medoids that never move; `k` free
//! medoids are seeded farthest-first (the first one at random with the seed when nothing is
//! fixed). Each iteration assigns every point to its nearest medoid (ties: the lower medoid
//! position, fixed ones first), moves each free medoid to the member with the smallest summed
//! distance to its cluster (ties: stay, else the lowest point index), and re-seeds an empty
//! free cluster with the point farthest from every medoid. Distance is `1 - similarity`.

use crate::error::{EalError, Result};
use crate::rng::SplitMix64;

/// The clustering's answer.
#[derive(Debug, Clone, PartialEq)]
pub struct Clustering {
    /// The `k` free medoids (point indices), never a fixed point.
    pub medoids: Vec<usize>,
    /// Per point, the point index of the medoid it belongs to.
    pub labels: Vec<usize>,
    /// Iterations run.
    pub iterations: usize,
}

struct Distances<'a> {
    similarity: &'a [f32],
    m: usize,
}

impl Distances<'_> {
    #[inline]
    fn get(&self, a: usize, b: usize) -> f64 {
        1.0 - self.similarity[a * self.m + b] as f64
    }

    /// Per point, the position (in `medoids`) of its nearest medoid; ties to the lower position.
    fn assign(&self, medoids: &[usize], positions: &mut [usize]) {
        for (p, pos) in positions.iter_mut().enumerate() {
            let mut best = 0;
            let mut best_d = f64::INFINITY;
            for (q, &med) in medoids.iter().enumerate() {
                let d = self.get(p, med);
                if d < best_d {
                    best_d = d;
                    best = q;
                }
            }
            *pos = best;
        }
    }

    /// The non-medoid point farthest from its nearest medoid (ties: lowest index).
    fn farthest(&self, medoids: &[usize], is_medoid: &[bool]) -> Option<usize> {
        let mut best: Option<(usize, f64)> = None;
        for p in (0..self.m).filter(|&p| !is_medoid[p]) {
            let nearest = medoids
                .iter()
                .map(|&med| self.get(p, med))
                .fold(f64::INFINITY, f64::min);
            if best.is_none_or(|(_, d)| nearest > d) {
                best = Some((p, nearest));
            }
        }
        best.map(|(p, _)| p)
    }
}

fn validate(similarity: &[f32], m: usize, k: usize, fixed: &[usize]) -> Result<()> {
    if m == 0 {
        return Err(EalError::invalid("similarity", "has no points"));
    }
    if similarity.len() != m * m {
        return Err(EalError::invalid(
            "similarity",
            format!("has {} values, expected {m} x {m}", similarity.len()),
        ));
    }
    if let Some(pos) = similarity.iter().position(|v| !v.is_finite()) {
        return Err(EalError::invalid(
            "similarity",
            format!("value at ({}, {}) is not finite", pos / m, pos % m),
        ));
    }
    let mut seen = vec![false; m];
    for &f in fixed {
        if f >= m {
            return Err(EalError::invalid(
                "fixed",
                format!("point {f} is outside 0..{m}"),
            ));
        }
        if seen[f] {
            return Err(EalError::invalid(
                "fixed",
                format!("point {f} is listed twice"),
            ));
        }
        seen[f] = true;
    }
    if k + fixed.len() > m {
        return Err(EalError::invalid(
            "k",
            format!(
                "{k} free medoids and {} fixed ones exceed the {m} points",
                fixed.len()
            ),
        ));
    }
    if k == 0 && fixed.is_empty() {
        return Err(EalError::invalid("k", "0 free medoids and none fixed"));
    }
    Ok(())
}

/// Clusters the `m` points of the row-major `(m, m)` `similarity`.
pub fn kmedoids(
    similarity: &[f32],
    m: usize,
    k: usize,
    fixed: &[usize],
    seed: Option<u64>,
    max_iter: usize,
) -> Result<Clustering> {
    validate(similarity, m, k, fixed)?;
    let dist = Distances { similarity, m };
    let n_fixed = fixed.len();
    let mut medoids: Vec<usize> = fixed.to_vec();
    let mut is_medoid = vec![false; m];
    for &f in fixed {
        is_medoid[f] = true;
    }
    let mut rng = SplitMix64::new(seed);
    while medoids.len() < n_fixed + k {
        let next = if medoids.is_empty() {
            rng.below(m)
        } else {
            // validate() guarantees a non-medoid point remains.
            dist.farthest(&medoids, &is_medoid).unwrap_or(0)
        };
        medoids.push(next);
        is_medoid[next] = true;
    }

    let mut positions = vec![0usize; m];
    let mut iterations = 0;
    while iterations < max_iter {
        iterations += 1;
        dist.assign(&medoids, &mut positions);
        let mut changed = false;
        for q in n_fixed..medoids.len() {
            let members: Vec<usize> = (0..m).filter(|&p| positions[p] == q).collect();
            let current = medoids[q];
            let next = if members.is_empty() {
                dist.farthest(&medoids, &is_medoid).unwrap_or(current)
            } else {
                let total = |c: usize| members.iter().map(|&p| dist.get(c, p)).sum::<f64>();
                let mut best = current;
                let mut best_total = if positions[current] == q {
                    total(current)
                } else {
                    f64::INFINITY
                };
                for &c in &members {
                    let t = total(c);
                    if t < best_total {
                        best = c;
                        best_total = t;
                    }
                }
                best
            };
            if next != current {
                is_medoid[current] = false;
                is_medoid[next] = true;
                medoids[q] = next;
                changed = true;
            }
        }
        if !changed {
            break;
        }
    }
    dist.assign(&medoids, &mut positions);
    Ok(Clustering {
        labels: positions.iter().map(|&q| medoids[q]).collect(),
        medoids: medoids[n_fixed..].to_vec(),
        iterations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Points on a line at the given coordinates; similarity 1 - |x - y|.
    fn line(xs: &[f32]) -> Vec<f32> {
        xs.iter()
            .flat_map(|&a| xs.iter().map(move |&b| 1.0 - (a - b).abs()))
            .collect()
    }

    #[test]
    fn two_groups_with_one_fixed() {
        let xs = [0.0, 0.1, 0.2, 5.0, 5.1, 5.2];
        let s = line(&xs);
        let c = kmedoids(&s, 6, 1, &[0], Some(0), 100).unwrap();
        assert_eq!(c.medoids, vec![4]);
        assert_eq!(c.labels, vec![0, 0, 0, 4, 4, 4]);
    }

    #[test]
    fn seeded_and_never_a_fixed_point() {
        let xs: Vec<f32> = (0..40).map(|k| ((k * 37) % 17) as f32 * 0.3).collect();
        let s = line(&xs);
        let a = kmedoids(&s, 40, 5, &[3, 9], Some(11), 100).unwrap();
        let b = kmedoids(&s, 40, 5, &[3, 9], Some(11), 100).unwrap();
        assert_eq!(a, b);
        assert!(a.medoids.iter().all(|m| *m != 3 && *m != 9));
        let free = kmedoids(&s, 40, 3, &[], Some(5), 100).unwrap();
        assert_eq!(free.medoids.len(), 3);
    }

    #[test]
    fn bad_input() {
        let s = line(&[0.0, 1.0]);
        assert!(kmedoids(&s, 2, 3, &[], None, 10).is_err());
        assert!(kmedoids(&s, 2, 1, &[2], None, 10).is_err());
        assert!(kmedoids(&s, 2, 0, &[1, 1], None, 10).is_err());
        assert!(kmedoids(&s, 3, 1, &[], None, 10).is_err());
        assert!(kmedoids(&[f32::NAN; 4], 2, 1, &[], None, 10).is_err());
    }
}
