//! Path-aware acquisition on the state lattice (the Adaptive agent's planner).
//!
//! One single-source Dijkstra from the start gives, for every candidate destination, the
//! path minimising `(cost, steps, -sum of ucb)` lexicographically, where entering state `s`
//! costs `w(s) = (1 - u(s)) / 2` on an unvisited cell and `1` on a visited one, `u` being
//! `ucb` min-max normalised over the reachable states. The acquisition value of a candidate is
//! the mean `ucb` along its path (start excluded, destination included), and the plan goes to
//! the candidate of highest value (ties: lowest candidate position).
//!
//! The search is exact Dijkstra: states settle in `(cost, steps, -sum ucb, index)` order, the
//! order of the plain-Python reference, so paths and values agree with it to the bit. What
//! makes it fast is specific to this graph:
//!
//! - Entering costs lie in `[0, 1]`, so a ring of cost buckets with only the current bucket
//!   ordered is a monotone priority queue whose pushes are two stores ([`Search`]).
//! - An entering cost depends on the entered state only, so the first label a state gets is
//!   almost always final: each state is queued about once, without decrease-key.
//! - A state's entering cost and whole label fit one 32-byte record ([`Label`]): relaxing an
//!   edge loads one cache line.
//! - Expanding a state is two table lookups by its cell and its yaw and pitch ([`Expansion`]).
//!
//! The per-state memory lives in a per-thread [`Workspace`] reused from plan to plan, so a
//! decision does not allocate and page-fault its few megabytes again.

use crate::error::{EalError, Result};
use crate::lattice::Lattice;
use crate::rng::SplitMix64;

mod expansion;
mod queue;

use expansion::Expansion;
use queue::{bit, set_bit, Label, Search, Workspace, WORKSPACE};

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

/// Plans one decision. `ucb` has one value per state (C order over `(H, W, n_yaw, n_pitch)`),
/// `visited` one flag per cell (row-major `(H, W)`), `start` is a flat state index.
pub fn plan(
    lattice: &Lattice,
    ucb: &[f64],
    visited: &[bool],
    start: usize,
    candidates: Candidates,
) -> Result<Plan> {
    let range = validate(lattice, ucb, visited, start)?;
    let every_state = candidates == Candidates::All;
    let candidates = resolve_candidates(lattice, start, candidates)?;
    WORKSPACE.with(|ws| {
        let ws = &mut *ws.borrow_mut();
        let wanted = (!every_state).then_some(candidates.as_slice());
        search(lattice, ucb, visited, start, range, wanted, ws);
        answer(lattice, ws, start, candidates)
    })
}

/// Runs Dijkstra from `start` until every wanted candidate is settled (with `None`, until
/// every reachable state is), leaving the labels in `ws`. `range` is the min and max of `ucb`
/// over the reachable states.
fn search(
    lattice: &Lattice,
    ucb: &[f64],
    visited: &[bool],
    start: usize,
    (lo, hi): (f64, f64),
    wanted: Option<&[usize]>,
    ws: &mut Workspace,
) {
    let scale = if hi > lo { 1.0 / (hi - lo) } else { 0.0 };
    let per_cell = lattice.states_per_cell();
    let n = lattice.n_states();
    ws.reset(n);
    for (cell, (&reachable, &seen)) in lattice.reachable_mask().iter().zip(visited).enumerate() {
        let first = cell * per_cell;
        ws.labels
            .extend(ucb[first..first + per_cell].iter().map(|&v| Label {
                // Unreachable states are never entered: their weight is never read.
                weight: if seen || !reachable {
                    1.0
                } else {
                    (1.0 - (v - lo) * scale) / 2.0
                },
                cost: f64::INFINITY,
                neg_ucb_sum: 0.0,
                steps: 0,
                predecessor: 0,
            }));
    }
    // Candidates not yet settled: the search stops once every one is.
    let mut remaining = 0usize;
    for &c in wanted.unwrap_or(&[]) {
        if c != start && lattice.state_reachable(c) && !bit(&ws.wanted, c) {
            set_bit(&mut ws.wanted, c);
            remaining += 1;
        }
    }
    if wanted.is_some() && remaining == 0 {
        return; // no candidate can be reached: nothing to search for
    }
    let expansion = Expansion::new(lattice);
    let mut search = Search {
        ws,
        ucb,
        current: 0,
    };
    // A state is queued whenever its label improves (in practice once: the first label found
    // is the best unless a later pop ties its cost to the last bit); an entry whose key is no
    // longer its state's label is stale and skipped when popped. A settled state is never
    // relabelled: every edge strictly increases the key (the step count grows), so no path
    // through a later state can beat it.
    let origin = &mut search.ws.labels[start];
    origin.cost = 0.0;
    origin.steps = 0;
    search.queue(search.entry(start), f64::INFINITY);
    while let Some(e) = search.pop() {
        if !search.is_current(&e) {
            continue;
        }
        let s = e.state as usize;
        if wanted.is_some() && bit(&search.ws.wanted, s) {
            remaining -= 1;
            if remaining == 0 {
                return;
            }
        }
        // In action-id order, as Lattice::step enumerates them: the order decides among
        // paths whose keys are equal.
        let (mut legal, offsets) = expansion.actions(e.state);
        while legal != 0 {
            let action = legal.trailing_zeros() as usize;
            legal &= legal - 1;
            search.relax(&e, (s as isize + offsets[action]) as usize);
        }
    }
}

/// The plan from the labels of a finished search.
fn answer(lattice: &Lattice, ws: &Workspace, start: usize, candidates: Vec<usize>) -> Result<Plan> {
    // Every candidate with a finite label is settled: the search ran until all were.
    let alpha: Vec<f64> = candidates
        .iter()
        .map(|&c| {
            let label = &ws.labels[c];
            if c == start || label.cost == f64::INFINITY {
                f64::NEG_INFINITY
            } else {
                -label.neg_ucb_sum / label.steps as f64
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
    let mut path = Vec::with_capacity(ws.labels[destination].steps as usize);
    let mut s = destination;
    while s != start {
        path.push(s);
        s = ws.labels[s].predecessor as usize;
    }
    path.reverse();
    // The action of each step: the one (there is exactly one) that leads there.
    let mut actions = Vec::with_capacity(path.len());
    let mut from = start;
    for &to in &path {
        let (action, _) = lattice
            .transitions(from)
            .find(|&(_, next)| next == to)
            .ok_or_else(|| EalError::Planning(format!("no action leads from {from} to {to}")))?;
        actions.push(action.id());
        from = to;
    }
    Ok(Plan {
        destination,
        path,
        actions,
        alpha,
        cost: ws.labels[destination].cost,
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
        let values = &ucb[cell * per_cell..(cell + 1) * per_cell];
        // `v * 0` is 0 for a finite value and NaN otherwise: one branch per cell.
        let check: f64 = values.iter().map(|&v| v * 0.0).sum();
        if check != 0.0 {
            let (offset, v) = values
                .iter()
                .enumerate()
                .find(|(_, v)| !v.is_finite())
                .map(|(k, &v)| (k, v))
                .unwrap_or((0, check));
            return Err(EalError::invalid(
                "ucb",
                format!(
                    "value {v} at reachable state {:?} is not finite",
                    lattice.state(cell * per_cell + offset)
                ),
            ));
        }
        for &v in values {
            lo = if v < lo { v } else { lo };
            hi = if v > hi { v } else { hi };
        }
    }
    // Normalising divides by the width: finite values whose width overflows (-1e308 and
    // 1e308) would turn every weight into NaN, and a search on NaN weights never settles.
    if !(hi - lo).is_finite() {
        return Err(EalError::invalid(
            "ucb",
            format!("ranges from {lo:e} to {hi:e}, a width too large to normalise"),
        ));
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
            // The pool is the reachable states in index order without the start; a draw
            // picks positions in it without building it.
            let per_cell = lattice.states_per_cell();
            let cells: Vec<usize> = lattice
                .reachable_mask()
                .iter()
                .enumerate()
                .filter_map(|(c, &r)| r.then_some(c))
                .collect();
            let start_rank =
                cells.partition_point(|&c| c < start / per_cell) * per_cell + start % per_cell;
            let pool_len = cells.len() * per_cell - 1;
            let state_at = |position: usize| {
                let rank = if position < start_rank {
                    position
                } else {
                    position + 1
                };
                cells[rank / per_cell] * per_cell + rank % per_cell
            };
            if n >= pool_len {
                return Ok((0..pool_len).map(state_at).collect());
            }
            let positions = SplitMix64::new(seed).sample_indices(pool_len, n);
            Ok(positions.into_iter().map(state_at).collect())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lattice::Action;
    use crate::lattice::State;
    use expansion::Divisor;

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
    fn a_ucb_range_too_wide_to_normalise_is_an_error_not_a_hang() {
        let l = Lattice::new(vec![true; 4], 2, 2, 8, 1).unwrap();
        let mut ucb = vec![0.0; l.n_states()];
        ucb[1] = -1e308;
        ucb[2] = 1e308;
        let err = plan(&l, &ucb, &[false; 4], 0, Candidates::All).unwrap_err();
        assert!(err.to_string().contains("too large to normalise"), "{err}");
    }

    #[test]
    fn random_candidates_are_seeded_distinct_and_exclude_start() {
        let l = Lattice::new(vec![true; 25], 5, 5, 8, 2).unwrap();
        let ucb: Vec<f64> = (0..l.n_states()).map(|k| (k % 13) as f64).collect();
        let visited = vec![false; 25];
        let seeded = || {
            let candidates = Candidates::Random {
                n: 50,
                seed: Some(3),
            };
            plan(&l, &ucb, &visited, 7, candidates).unwrap()
        };
        let (a, b) = (seeded(), seeded());
        assert_eq!(a, b);
        let mut c = a.candidates.clone();
        c.sort_unstable();
        c.dedup();
        assert_eq!(c.len(), 50);
        assert!(!c.contains(&7));
    }

    /// Drives the bucket queue like a search would (pushes never below the last pop, at most
    /// 1 above it; some labels improved while they wait, many equal costs) and checks that the
    /// current entries come out in exactly the order a scan for the smallest key gives.
    #[test]
    fn bucket_queue_pops_current_entries_in_key_order() {
        let n = 3000;
        let mut rng = SplitMix64::new(Some(11));
        let mut unit = || (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        let mut ws = Workspace::default();
        ws.reset(n);
        ws.labels.resize(
            n,
            Label {
                weight: 0.0,
                cost: f64::INFINITY,
                neg_ucb_sum: 0.0,
                steps: 0,
                predecessor: 0,
            },
        );
        let mut search = Search {
            ws: &mut ws,
            ucb: &[],
            current: 0,
        };
        let mut waiting: Vec<usize> = Vec::new(); // the reference: queued, unsettled states
        let mut fresh = 0..n;
        let mut settled = vec![false; n];
        let label_state = |search: &mut Search, s: usize, cost: f64, steps: u32| {
            let was = search.ws.labels[s].cost;
            let label = &mut search.ws.labels[s];
            label.cost = cost;
            label.steps = steps;
            label.neg_ucb_sum = -(steps as f64) / 4.0;
            search.queue(search.entry(s), was);
        };
        let s0 = fresh.next().unwrap();
        label_state(&mut search, s0, 0.0, 0);
        waiting.push(s0);
        let mut popped = 0;
        while let Some(e) = search.pop() {
            if !search.is_current(&e) {
                continue;
            }
            let best = *waiting
                .iter()
                .min_by(|&&a, &&b| {
                    if search.entry(a).precedes(&search.entry(b)) {
                        std::cmp::Ordering::Less
                    } else {
                        std::cmp::Ordering::Greater
                    }
                })
                .unwrap();
            assert_eq!(
                e.state as usize,
                best,
                "pop {popped}: {e:?} vs {:?} current {}",
                search.entry(best),
                search.current
            );
            waiting.retain(|&s| s != best);
            settled[best] = true;
            popped += 1;
            // New states, with dyadic steps so that equal costs are common, and zero steps.
            for _ in 0..2 {
                if let Some(s) = fresh.next() {
                    let w = (unit() * 8.0).floor() / 8.0;
                    label_state(&mut search, s, e.cost + w, e.steps + 1);
                    waiting.push(s);
                }
            }
            // Improve a waiting state: a lower cost (never below this pop), or fewer steps.
            if unit() < 0.3 && !waiting.is_empty() {
                let s = waiting[(unit() * waiting.len() as f64) as usize];
                let label = search.ws.labels[s];
                let cost = e.cost + (label.cost - e.cost) * (unit() * 4.0).floor() / 4.0;
                if unit() < 0.5 && cost < label.cost {
                    label_state(&mut search, s, cost, label.steps);
                } else if label.steps > 1 {
                    label_state(&mut search, s, label.cost, label.steps - 1);
                }
            }
        }
        assert!(waiting.is_empty());
        assert_eq!(popped, n);
        assert!(settled.iter().all(|&s| s));
    }

    #[test]
    fn divisor_is_exact_on_every_32_bit_numerator_tried() {
        let mut rng = SplitMix64::new(Some(5));
        for d in (2..=96).chain([1000, 65_537, u32::MAX]) {
            let div = Divisor::new(d);
            let edges = [0, 1, d - 1, d, d.wrapping_add(1), u32::MAX - 1, u32::MAX];
            for n in edges
                .into_iter()
                .chain((0..2000).map(|_| rng.next_u64() as u32))
            {
                assert_eq!(div.divide(n), n / d, "{n} / {d}");
            }
        }
    }
}
