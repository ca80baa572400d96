//! Path-aware acquisition on the state lattice (the Adaptive agent's planner).
//!
//! One single-source Dijkstra from the start gives, for every candidate destination, the
//! path minimising `(cost, steps, -sum of ucb)` lexicographically, where entering state `s`
//! costs `w(s) = (1 - u(s)) / 2` on an unvisited cell and `1` on a visited one, `u` being
//! `ucb` min-max normalised over the reachable states. The acquisition value of a candidate is
//! the mean `ucb` along its path (start excluded, destination included), and the plan goes to
//! the candidate of highest value (ties: lowest candidate position).

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use crate::error::{EalError, Result};
use crate::lattice::{Action, Lattice};
use crate::rng::SplitMix64;

/// Which destinations the planner compares.
#[derive(Debug, Clone, PartialEq)]
pub enum Candidates {
    /// `n` distinct reachable states other than the start, drawn uniformly with the seed.
    /// When fewer exist, all of them (in index order).
    Random { n: usize, seed: Option<u64> },
    /// These flat state indices, in this order (unreachable ones get alpha = -inf).
    Given(Vec<usize>),
    /// Every reachable state, in index order (the start gets alpha = -inf).
    All,
}

/// The planner's answer.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// Flat index of the chosen destination.
    pub destination: usize,
    /// The states entered along the path, start excluded, destination included.
    pub path: Vec<usize>,
    /// The action id taken to enter each path state.
    pub actions: Vec<u8>,
    /// The acquisition value of each candidate, aligned with `candidates`.
    pub alpha: Vec<f64>,
    /// The flat indices of the candidates compared.
    pub candidates: Vec<usize>,
    /// The path's cost: the sum of `w` over its states.
    pub cost: f64,
}

/// A Dijkstra label: the lexicographic key of the best path found so far.
#[derive(Debug, Clone, Copy)]
struct Key {
    cost: f64,
    steps: u32,
    neg_ucb_sum: f64,
}

impl Key {
    /// Lexicographic order. Every value is finite (validated UCB, non-negative weights), so
    /// plain float comparisons are exact here and much cheaper than `total_cmp` in the heap.
    #[inline]
    fn cmp(&self, other: &Key) -> Ordering {
        if self.cost < other.cost {
            return Ordering::Less;
        }
        if self.cost > other.cost {
            return Ordering::Greater;
        }
        match self.steps.cmp(&other.steps) {
            Ordering::Equal => {}
            unequal => return unequal,
        }
        if self.neg_ucb_sum < other.neg_ucb_sum {
            Ordering::Less
        } else if self.neg_ucb_sum > other.neg_ucb_sum {
            Ordering::Greater
        } else {
            Ordering::Equal
        }
    }
}

/// A heap entry ordered so that `BinaryHeap` (a max-heap) pops the smallest key, then the
/// smallest state index: the search order, and so the path among equal keys, is deterministic.
struct Entry {
    key: Key,
    state: u32,
}

impl PartialEq for Entry {
    fn eq(&self, other: &Self) -> bool {
        self.cmp(other) == Ordering::Equal
    }
}
impl Eq for Entry {}
impl PartialOrd for Entry {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Entry {
    fn cmp(&self, other: &Self) -> Ordering {
        other
            .key
            .cmp(&self.key)
            .then_with(|| other.state.cmp(&self.state))
    }
}

const NO_PREDECESSOR: u32 = u32::MAX;

/// A monotone priority queue for Dijkstra: a radix heap on the bits of the path cost (for
/// non-negative finite doubles the bit pattern orders like the value), plus a binary heap for
/// the entries whose cost equals the last one popped, which it orders by the rest of the key
/// (steps, then UCB, then state). Pushes cost no comparison; each entry moves down the radix
/// buckets a few times at most. Entries must never cost less than the last one popped.
struct RadixQueue {
    buckets: Vec<Vec<(u64, Key, u32)>>,
    /// Bit `b` is set when bucket `b` holds entries (the first one is found in one step).
    occupied: u128,
    ties: BinaryHeap<Entry>,
    last: u64,
}

impl RadixQueue {
    fn new() -> Self {
        RadixQueue {
            buckets: (0..65).map(|_| Vec::new()).collect(),
            occupied: 0,
            ties: BinaryHeap::new(),
            last: 0,
        }
    }

    #[inline]
    fn push(&mut self, key: Key, state: u32) {
        let bits = key.cost.to_bits();
        if bits == self.last {
            self.ties.push(Entry { key, state });
        } else {
            let bucket = 64 - (bits ^ self.last).leading_zeros() as usize;
            self.buckets[bucket].push((bits, key, state));
            self.occupied |= 1 << bucket;
        }
    }

    fn pop(&mut self) -> Option<Entry> {
        if self.ties.is_empty() {
            if self.occupied == 0 {
                return None;
            }
            let index = self.occupied.trailing_zeros() as usize;
            self.occupied &= !(1 << index);
            let items = std::mem::take(&mut self.buckets[index]);
            self.last = items.iter().map(|item| item.0).min()?;
            // Against the new minimum every entry lands in a lower bucket or among the ties.
            for &(_, key, state) in &items {
                self.push(key, state);
            }
            // Give the emptied bucket its allocation back for the next round of pushes.
            let mut spare = items;
            spare.clear();
            if self.buckets[index].is_empty() {
                self.buckets[index] = spare;
            }
        }
        self.ties.pop()
    }
}

/// Plans one decision. `ucb` has one value per state (C order over `(H, W, n_yaw, n_pitch)`),
/// `visited` one flag per cell (row-major `(H, W)`), `start` is a flat state index.
pub fn plan(
    lattice: &Lattice,
    ucb: &[f64],
    visited: &[bool],
    start: usize,
    candidates: Candidates,
) -> Result<Plan> {
    let (lo, hi) = validate(lattice, ucb, visited, start)?;
    let candidates = resolve_candidates(lattice, start, candidates)?;
    let scale = if hi > lo { 1.0 / (hi - lo) } else { 0.0 };
    let per_cell = lattice.states_per_cell();
    let n = lattice.n_states();
    // Entering costs, precomputed once so that the search does no division per edge.
    let mut weight = vec![0.0f64; n];
    for (cell, _) in lattice
        .reachable_mask()
        .iter()
        .enumerate()
        .filter(|(_, &r)| r)
    {
        for s in cell * per_cell..(cell + 1) * per_cell {
            weight[s] = if visited[cell] {
                1.0
            } else {
                (1.0 - (ucb[s] - lo) * scale) / 2.0
            };
        }
    }
    let (move_masks, move_deltas) = lattice.move_tables();
    let (n_yaw, n_pitch) = (lattice.n_yaw(), lattice.n_pitch());
    let yaw_to_eighths = 8 / n_yaw;
    let moves = [
        Action::MoveAhead,
        Action::MoveBack,
        Action::MoveLeft,
        Action::MoveRight,
    ]
    .map(|a| (a, a.move_offset_eighths().unwrap_or(0)));

    // Labels in separate arrays: relaxing an edge reads only the neighbour's settled bit and
    // cost (the search is bound by these loads); steps and UCB sums are read on cost ties.
    let mut cost = vec![f64::INFINITY; n];
    let mut steps = vec![u32::MAX; n];
    let mut neg_ucb_sum = vec![0.0f64; n];
    let mut predecessor = vec![NO_PREDECESSOR; n];
    let mut via = vec![0u8; n];
    let mut settled = vec![0u64; n.div_ceil(64)];
    let is_settled = |settled: &[u64], s: usize| settled[s >> 6] & (1 << (s & 63)) != 0;
    // Candidates still unsettled: the search stops once every one is settled.
    let mut wanted = vec![false; n];
    let mut remaining = 0usize;
    for &c in &candidates {
        if c != start && lattice.state_reachable(c) && !wanted[c] {
            wanted[c] = true;
            remaining += 1;
        }
    }

    // A lazy queue: a state is pushed again when its label improves; stale entries are
    // skipped when popped.
    let mut heap = RadixQueue::new();
    cost[start] = 0.0;
    steps[start] = 0;
    heap.push(
        Key {
            cost: 0.0,
            steps: 0,
            neg_ucb_sum: 0.0,
        },
        start as u32,
    );
    while let Some(Entry { key: k, state }) = heap.pop() {
        let s = state as usize;
        if is_settled(&settled, s) {
            continue;
        }
        settled[s >> 6] |= 1 << (s & 63);
        if wanted[s] {
            remaining -= 1;
            if remaining == 0 {
                break;
            }
        }
        let cell = s / per_cell;
        let within = s - cell * per_cell;
        let yaw = within / n_pitch;
        let pitch = within - yaw * n_pitch;
        let mut relax = |next: usize, action: Action| {
            if is_settled(&settled, next) {
                return;
            }
            let entering = k.cost + weight[next];
            if entering > cost[next] {
                return; // the common case: decided by the cost alone, UCB not loaded
            }
            let candidate = Key {
                cost: entering,
                steps: k.steps + 1,
                neg_ucb_sum: k.neg_ucb_sum - ucb[next],
            };
            if entering == cost[next] {
                // Equal costs: the rest of the key (fewer steps, then more UCB) decides.
                let current = Key {
                    cost: entering,
                    steps: steps[next],
                    neg_ucb_sum: neg_ucb_sum[next],
                };
                if candidate.cmp(&current) != Ordering::Less {
                    return;
                }
            }
            cost[next] = candidate.cost;
            steps[next] = candidate.steps;
            neg_ucb_sum[next] = candidate.neg_ucb_sum;
            predecessor[next] = state;
            via[next] = action.id();
            heap.push(candidate, next as u32);
        };
        // In action-id order, as Lattice::step would enumerate them.
        let mask = move_masks[cell];
        for (action, offset) in moves {
            let heading = (yaw * yaw_to_eighths + offset) % 8;
            if mask & (1 << heading) != 0 {
                relax((s as isize + move_deltas[heading]) as usize, action);
            }
        }
        let left = if yaw == 0 {
            s + (n_yaw - 1) * n_pitch
        } else {
            s - n_pitch
        };
        relax(left, Action::RotateLeft);
        let right = if yaw + 1 == n_yaw {
            s - (n_yaw - 1) * n_pitch
        } else {
            s + n_pitch
        };
        relax(right, Action::RotateRight);
        if pitch > 0 {
            relax(s - 1, Action::LookUp);
        }
        if pitch + 1 < n_pitch {
            relax(s + 1, Action::LookDown);
        }
    }

    let alpha: Vec<f64> = candidates
        .iter()
        .map(|&c| {
            if c == start || !is_settled(&settled, c) {
                f64::NEG_INFINITY
            } else {
                -neg_ucb_sum[c] / steps[c] as f64
            }
        })
        .collect();
    let mut best: Option<usize> = None;
    for (position, &a) in alpha.iter().enumerate() {
        if a > f64::NEG_INFINITY && best.is_none_or(|b| a > alpha[b]) {
            best = Some(position);
        }
    }
    let Some(best) = best else {
        return Err(EalError::Planning(format!(
            "none of the {} candidates is reachable from state {start}",
            candidates.len()
        )));
    };
    let destination = candidates[best];
    let mut path = Vec::with_capacity(steps[destination] as usize);
    let mut actions = Vec::with_capacity(path.capacity());
    let mut s = destination;
    while s != start {
        path.push(s);
        actions.push(via[s]);
        s = predecessor[s] as usize;
    }
    path.reverse();
    actions.reverse();
    Ok(Plan {
        destination,
        path,
        actions,
        alpha,
        cost: cost[destination],
        candidates,
    })
}

/// Checks the inputs and returns the min and max of `ucb` over the reachable states.
fn validate(lattice: &Lattice, ucb: &[f64], visited: &[bool], start: usize) -> Result<(f64, f64)> {
    let n = lattice.n_states();
    if ucb.len() != n {
        return Err(EalError::invalid(
            "ucb",
            format!("has {} values, the lattice has {n} states", ucb.len()),
        ));
    }
    let cells = lattice.height() * lattice.width();
    if visited.len() != cells {
        return Err(EalError::invalid(
            "visited",
            format!("has {} cells, the lattice has {cells}", visited.len()),
        ));
    }
    if start >= n {
        return Err(EalError::invalid(
            "start",
            format!("flat index {start} is outside 0..{n}"),
        ));
    }
    if !lattice.state_reachable(start) {
        return Err(EalError::invalid(
            "start",
            format!("{:?} is on an unreachable cell", lattice.state(start)),
        ));
    }
    let per_cell = lattice.states_per_cell();
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for (cell, _) in lattice
        .reachable_mask()
        .iter()
        .enumerate()
        .filter(|(_, &r)| r)
    {
        let first = cell * per_cell;
        for (offset, &v) in ucb[first..first + per_cell].iter().enumerate() {
            let s = first + offset;
            if !v.is_finite() {
                return Err(EalError::invalid(
                    "ucb",
                    format!(
                        "value {v} at reachable state {:?} is not finite",
                        lattice.state(s)
                    ),
                ));
            }
            lo = lo.min(v);
            hi = hi.max(v);
        }
    }
    Ok((lo, hi))
}

fn resolve_candidates(
    lattice: &Lattice,
    start: usize,
    candidates: Candidates,
) -> Result<Vec<usize>> {
    match candidates {
        Candidates::All => Ok(lattice.reachable_states()),
        Candidates::Given(list) => {
            let n = lattice.n_states();
            if let Some(&bad) = list.iter().find(|&&c| c >= n) {
                return Err(EalError::invalid(
                    "candidates",
                    format!("flat index {bad} is outside 0..{n}"),
                ));
            }
            if list.is_empty() {
                return Err(EalError::invalid("candidates", "the list is empty"));
            }
            Ok(list)
        }
        Candidates::Random { n, seed } => {
            if n == 0 {
                return Err(EalError::invalid("candidates", "must be at least 1, got 0"));
            }
            let mut pool: Vec<usize> = lattice
                .reachable_states()
                .into_iter()
                .filter(|&s| s != start)
                .collect();
            if n >= pool.len() {
                return Ok(pool);
            }
            Ok(SplitMix64::new(seed).sample(&mut pool, n))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lattice::State;

    fn at(l: &Lattice, i: usize, j: usize, yaw: usize, pitch: usize) -> usize {
        l.index(State { i, j, yaw, pitch })
    }

    fn corridor() -> Lattice {
        // One row of 6 cells, wall at column 3 missing: two disconnected parts when masked.
        Lattice::new(vec![true; 6], 1, 6, 4, 1).unwrap()
    }

    #[test]
    fn walks_along_a_corridor() {
        let l = corridor();
        let ucb = vec![0.0; l.n_states()];
        let visited = vec![false; 6];
        let start = at(&l, 0, 0, 1, 0);
        let dest = at(&l, 0, 4, 1, 0);
        let p = plan(&l, &ucb, &visited, start, Candidates::Given(vec![dest])).unwrap();
        assert_eq!(p.path.len(), 4);
        assert!(p.actions.iter().all(|&a| a == Action::MoveAhead.id()));
        // max == min: u = 0, every state costs 1/2.
        assert_eq!(p.cost, 2.0);
        // Each path state is the named action's transition.
        let mut s = start;
        for (&a, &n) in p.actions.iter().zip(&p.path) {
            assert_eq!(l.step(s, Action::from_id(a as i64).unwrap()), Some(n));
            s = n;
        }
    }

    #[test]
    fn prefers_high_ucb_and_ties_go_to_the_first_candidate() {
        let l = corridor();
        let mut ucb = vec![0.0; l.n_states()];
        let far = at(&l, 0, 5, 1, 0);
        ucb[far] = 10.0;
        let near = at(&l, 0, 1, 1, 0);
        let start = at(&l, 0, 0, 1, 0);
        let p = plan(
            &l,
            &ucb,
            &[false; 6],
            start,
            Candidates::Given(vec![near, far]),
        )
        .unwrap();
        assert_eq!(p.destination, far);
        assert_eq!(p.alpha[0], 0.0);
        assert_eq!(p.alpha[1], 2.0);
        let flat = vec![1.0; l.n_states()];
        let p = plan(
            &l,
            &flat,
            &[false; 6],
            start,
            Candidates::Given(vec![far, near]),
        )
        .unwrap();
        assert_eq!(p.destination, far);
    }

    #[test]
    fn unreachable_candidates_and_start() {
        let l = Lattice::new(vec![true, false, true], 1, 3, 4, 1).unwrap();
        let ucb = vec![0.0; l.n_states()];
        let start = at(&l, 0, 0, 0, 0);
        let across = at(&l, 0, 2, 0, 0);
        let err = plan(
            &l,
            &ucb,
            &[false; 3],
            start,
            Candidates::Given(vec![across, start]),
        );
        assert!(matches!(err, Err(EalError::Planning(_))));
        let wall = at(&l, 0, 1, 0, 0);
        assert!(matches!(
            plan(&l, &ucb, &[false; 3], wall, Candidates::All),
            Err(EalError::InvalidInput { .. })
        ));
    }

    #[test]
    fn non_finite_ucb_is_rejected_only_on_reachable_states() {
        let l = Lattice::new(vec![true, false, true], 1, 3, 4, 1).unwrap();
        let mut ucb = vec![0.0; l.n_states()];
        ucb[at(&l, 0, 1, 2, 0)] = f64::NAN;
        assert!(plan(&l, &ucb, &[false; 3], 0, Candidates::All).is_ok());
        ucb[0] = f64::INFINITY;
        assert!(plan(&l, &ucb, &[false; 3], 0, Candidates::All).is_err());
    }

    #[test]
    fn random_candidates_are_seeded_distinct_and_exclude_start() {
        let l = Lattice::new(vec![true; 25], 5, 5, 8, 2).unwrap();
        let ucb: Vec<f64> = (0..l.n_states()).map(|k| (k % 13) as f64).collect();
        let visited = vec![false; 25];
        let a = plan(
            &l,
            &ucb,
            &visited,
            7,
            Candidates::Random {
                n: 50,
                seed: Some(3),
            },
        )
        .unwrap();
        let b = plan(
            &l,
            &ucb,
            &visited,
            7,
            Candidates::Random {
                n: 50,
                seed: Some(3),
            },
        )
        .unwrap();
        assert_eq!(a, b);
        let mut c = a.candidates.clone();
        c.sort_unstable();
        c.dedup();
        assert_eq!(c.len(), 50);
        assert!(!c.contains(&7));
    }
}
