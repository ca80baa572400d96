//! A small, portable, seedable generator (SplitMix64), so that a seed gives the same
//! candidates and medoids on every platform and every version of the dependencies.

/// SplitMix64 (Steele, Lea, Flood 2014): 64-bit state, passes BigCrush, trivially seedable.
#[derive(Debug, Clone)]
pub struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    /// A generator seeded with `seed`, or from the process's random hasher keys when `None`.
    pub fn new(seed: Option<u64>) -> Self {
        let state = seed.unwrap_or_else(entropy);
        SplitMix64 { state }
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// A uniform integer in `0..n` (`n > 0`), without modulo bias (Lemire's method).
    pub fn below(&mut self, n: usize) -> usize {
        debug_assert!(n > 0);
        let n = n as u64;
        loop {
            let m = (self.next_u64() as u128) * (n as u128);
            let low = m as u64;
            if low >= n.wrapping_neg() % n {
                return (m >> 64) as usize;
            }
        }
    }

    /// Picks `k` distinct positions of `0..len` uniformly, in draw order: a partial
    /// Fisher-Yates shuffle of the identity, storing only the displaced positions, so that a
    /// draw from a large range costs `O(k)` and never materialises the range.
    pub fn sample_indices(&mut self, len: usize, k: usize) -> Vec<usize> {
        let k = k.min(len);
        let mut displaced = std::collections::HashMap::with_capacity(2 * k);
        let mut picked = Vec::with_capacity(k);
        for i in 0..k {
            let j = i + self.below(len - i);
            let at_j = *displaced.get(&j).unwrap_or(&j);
            let at_i = *displaced.get(&i).unwrap_or(&i);
            displaced.insert(j, at_i);
            picked.push(at_j);
        }
        picked
    }
}

fn entropy() -> u64 {
    use std::collections::hash_map::RandomState;
    use std::hash::{BuildHasher, Hasher};
    let mut hasher = RandomState::new().build_hasher();
    hasher.write_u64(
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos() as u64)
            .unwrap_or(0),
    );
    hasher.finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_stream() {
        let mut a = SplitMix64::new(Some(7));
        let mut b = SplitMix64::new(Some(7));
        for _ in 0..100 {
            assert_eq!(a.next_u64(), b.next_u64());
        }
    }

    #[test]
    fn below_stays_in_range_and_sample_is_distinct() {
        let mut rng = SplitMix64::new(Some(1));
        for n in 1..50 {
            assert!(rng.below(n) < n);
        }
        let mut picked = rng.sample_indices(20, 10);
        assert!(picked.iter().all(|&i| i < 20));
        picked.sort_unstable();
        picked.dedup();
        assert_eq!(picked.len(), 10);
        assert_eq!(rng.sample_indices(3, 10).len(), 3);
    }

    #[test]
    fn sparse_sample_is_the_partial_fisher_yates_shuffle() {
        let (mut a, mut b) = (SplitMix64::new(Some(9)), SplitMix64::new(Some(9)));
        let mut items: Vec<usize> = (0..1000).collect();
        for i in 0..40 {
            let j = i + a.below(items.len() - i);
            items.swap(i, j);
        }
        assert_eq!(b.sample_indices(1000, 40), items[..40]);
    }
}
