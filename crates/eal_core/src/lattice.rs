//! The agent's state lattice: grid row `i`, column `j`, `yaw`, `pitch`.
//!
//! States are numbered in C order over `(H, W, n_yaw, n_pitch)`. Yaw `k` faces the heading
//! `k * 360 / n_yaw` degrees, clockwise seen from above, yaw 0 facing +i (row + 1). Pitch 0 is
//! the most upward view. The 8 action ids are fixed (see [`Action`]).

use crate::error::{EalError, Result};

/// The 8 actions of the lattice, with their fixed ids.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Action {
    MoveAhead = 0,
    MoveBack = 1,
    MoveLeft = 2,
    MoveRight = 3,
    RotateLeft = 4,
    RotateRight = 5,
    LookUp = 6,
    LookDown = 7,
}

impl Action {
    /// All actions in id order.
    pub const ALL: [Action; 8] = [
        Action::MoveAhead,
        Action::MoveBack,
        Action::MoveLeft,
        Action::MoveRight,
        Action::RotateLeft,
        Action::RotateRight,
        Action::LookUp,
        Action::LookDown,
    ];

    /// The action with id `id`, or an error naming it.
    pub fn from_id(id: i64) -> Result<Action> {
        usize::try_from(id)
            .ok()
            .and_then(|i| Action::ALL.get(i).copied())
            .ok_or_else(|| EalError::invalid("action", format!("{id} is not an action id 0..=7")))
    }

    /// The action's id.
    pub fn id(self) -> u8 {
        self as u8
    }

    /// The action that undoes this one (every legal action of the lattice is reversible).
    pub fn inverse(self) -> Action {
        match self {
            Action::MoveAhead => Action::MoveBack,
            Action::MoveBack => Action::MoveAhead,
            Action::MoveLeft => Action::MoveRight,
            Action::MoveRight => Action::MoveLeft,
            Action::RotateLeft => Action::RotateRight,
            Action::RotateRight => Action::RotateLeft,
            Action::LookUp => Action::LookDown,
            Action::LookDown => Action::LookUp,
        }
    }

    /// For moves, the heading offset in eighths of a turn (Ahead 0, Right +2, Back +4, Left -2).
    pub fn move_offset_eighths(self) -> Option<usize> {
        match self {
            Action::MoveAhead => Some(0),
            Action::MoveRight => Some(2),
            Action::MoveBack => Some(4),
            Action::MoveLeft => Some(6),
            _ => None,
        }
    }
}

/// Cell steps `(di, dj)` of the 8 headings, in eighths of a turn clockwise from +i.
const HEADINGS: [(isize, isize); 8] = [
    (1, 0),
    (1, 1),
    (0, 1),
    (-1, 1),
    (-1, 0),
    (-1, -1),
    (0, -1),
    (1, -1),
];

/// A state as its four coordinates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct State {
    pub i: usize,
    pub j: usize,
    pub yaw: usize,
    pub pitch: usize,
}

/// The state lattice of one house: which cells are reachable, and the yaw and pitch counts.
#[derive(Debug, Clone, PartialEq)]
pub struct Lattice {
    height: usize,
    width: usize,
    n_yaw: usize,
    n_pitch: usize,
    reachable: Vec<bool>,
}

impl Lattice {
    /// A lattice from a row-major `height x width` mask of reachable cells.
    ///
    /// `n_yaw` must be 4 or 8 and `n_pitch` at least 1.
    pub fn new(
        reachable: Vec<bool>,
        height: usize,
        width: usize,
        n_yaw: usize,
        n_pitch: usize,
    ) -> Result<Lattice> {
        if height == 0 || width == 0 {
            return Err(EalError::invalid(
                "reachable",
                format!("the grid must not be empty, got {height} x {width}"),
            ));
        }
        if reachable.len() != height * width {
            return Err(EalError::invalid(
                "reachable",
                format!(
                    "mask has {} cells, expected {height} x {width}",
                    reachable.len()
                ),
            ));
        }
        if n_yaw != 4 && n_yaw != 8 {
            return Err(EalError::invalid(
                "n_yaw",
                format!("must be 4 or 8, got {n_yaw}"),
            ));
        }
        if n_pitch == 0 {
            return Err(EalError::invalid("n_pitch", "must be at least 1, got 0"));
        }
        if height
            .checked_mul(width)
            .and_then(|c| c.checked_mul(n_yaw * n_pitch))
            .is_none_or(|n| n > u32::MAX as usize)
        {
            return Err(EalError::invalid(
                "reachable",
                "the lattice has more than 2^32 states",
            ));
        }
        Ok(Lattice {
            height,
            width,
            n_yaw,
            n_pitch,
            reachable,
        })
    }

    pub fn height(&self) -> usize {
        self.height
    }
    pub fn width(&self) -> usize {
        self.width
    }
    pub fn n_yaw(&self) -> usize {
        self.n_yaw
    }
    pub fn n_pitch(&self) -> usize {
        self.n_pitch
    }
    /// The number of states, reachable or not: `H * W * n_yaw * n_pitch`.
    pub fn n_states(&self) -> usize {
        self.height * self.width * self.n_yaw * self.n_pitch
    }
    /// The number of states per cell: `n_yaw * n_pitch`.
    pub fn states_per_cell(&self) -> usize {
        self.n_yaw * self.n_pitch
    }
    /// The row-major reachable mask.
    pub fn reachable_mask(&self) -> &[bool] {
        &self.reachable
    }

    /// Whether cell `(i, j)` is inside the grid and reachable.
    pub fn cell_reachable(&self, i: isize, j: isize) -> bool {
        i >= 0
            && j >= 0
            && (i as usize) < self.height
            && (j as usize) < self.width
            && self.reachable[i as usize * self.width + j as usize]
    }

    /// Whether the flat state index lies on a reachable cell.
    pub fn state_reachable(&self, index: usize) -> bool {
        index < self.n_states() && self.reachable[index / self.states_per_cell()]
    }

    /// Flat index of a state (no range check beyond debug builds; see [`Self::checked_index`]).
    pub fn index(&self, s: State) -> usize {
        ((s.i * self.width + s.j) * self.n_yaw + s.yaw) * self.n_pitch + s.pitch
    }

    /// Flat index of a state given as signed coordinates, or an error naming the bad one.
    pub fn checked_index(&self, coords: [i64; 4]) -> Result<usize> {
        let limits = [self.height, self.width, self.n_yaw, self.n_pitch];
        let names = ["i", "j", "yaw", "pitch"];
        for k in 0..4 {
            if coords[k] < 0 || coords[k] as u64 >= limits[k] as u64 {
                return Err(EalError::invalid(
                    "state",
                    format!(
                        "{:?}: {} = {} is outside 0..{}",
                        coords, names[k], coords[k], limits[k]
                    ),
                ));
            }
        }
        Ok(self.index(State {
            i: coords[0] as usize,
            j: coords[1] as usize,
            yaw: coords[2] as usize,
            pitch: coords[3] as usize,
        }))
    }

    /// The flat index `index` checked against the number of states.
    pub fn checked_flat(&self, index: i64) -> Result<usize> {
        if index < 0 || index as u64 >= self.n_states() as u64 {
            return Err(EalError::invalid(
                "state",
                format!("flat index {index} is outside 0..{}", self.n_states()),
            ));
        }
        Ok(index as usize)
    }

    /// The four coordinates of a flat index.
    pub fn state(&self, index: usize) -> State {
        let pitch = index % self.n_pitch;
        let rest = index / self.n_pitch;
        let yaw = rest % self.n_yaw;
        let cell = rest / self.n_yaw;
        State {
            i: cell / self.width,
            j: cell % self.width,
            yaw,
            pitch,
        }
    }

    /// The state reached from `index` by `action`, or `None` when the action is illegal.
    ///
    /// Moves go one cell along the heading (Back +180°, Left -90°, Right +90°) into a
    /// reachable cell; a diagonal move also needs both orthogonal neighbours reachable.
    /// Rotations wrap around; LookUp/LookDown stay inside `0..n_pitch`.
    pub fn step(&self, index: usize, action: Action) -> Option<usize> {
        self.step_from(self.state(index), index, action)
    }

    /// [`Self::step`] with the state already decomposed (`s == self.state(index)`), so that a
    /// search that expands all 8 actions of one state decomposes its index once.
    pub fn step_from(&self, s: State, index: usize, action: Action) -> Option<usize> {
        match action {
            Action::RotateLeft => Some(self.index(State {
                yaw: (s.yaw + self.n_yaw - 1) % self.n_yaw,
                ..s
            })),
            Action::RotateRight => Some(self.index(State {
                yaw: (s.yaw + 1) % self.n_yaw,
                ..s
            })),
            Action::LookUp => (s.pitch > 0).then(|| index - 1),
            Action::LookDown => (s.pitch + 1 < self.n_pitch).then(|| index + 1),
            _ => {
                let heading = self.move_heading(s.yaw, action)?;
                let (di, dj) = HEADINGS[heading];
                let (i, j) = (s.i as isize, s.j as isize);
                let (ni, nj) = (i + di, j + dj);
                if !self.cell_reachable(ni, nj) {
                    return None;
                }
                if di != 0 && dj != 0 && !(self.cell_reachable(ni, j) && self.cell_reachable(i, nj))
                {
                    return None;
                }
                Some(self.index(State {
                    i: ni as usize,
                    j: nj as usize,
                    ..s
                }))
            }
        }
    }

    /// The heading (eighths of a turn clockwise from +i) of `action` taken at `yaw`, or `None`
    /// when the action is not a move.
    pub fn move_heading(&self, yaw: usize, action: Action) -> Option<usize> {
        let offset = action.move_offset_eighths()?;
        Some((yaw * (8 / self.n_yaw) + offset) % 8)
    }

    /// Per cell, a bitmask of the headings (eighths of a turn) a move may take from it,
    /// and the flat-index offset of a move along each heading: the planner's fast path.
    pub fn move_tables(&self) -> (Vec<u8>, [isize; 8]) {
        let mut masks = vec![0u8; self.height * self.width];
        for i in 0..self.height {
            for j in 0..self.width {
                if !self.reachable[i * self.width + j] {
                    continue;
                }
                let (ii, jj) = (i as isize, j as isize);
                for (h, &(di, dj)) in HEADINGS.iter().enumerate() {
                    let (ni, nj) = (ii + di, jj + dj);
                    let legal = self.cell_reachable(ni, nj)
                        && (di == 0
                            || dj == 0
                            || (self.cell_reachable(ni, jj) && self.cell_reachable(ii, nj)));
                    if legal {
                        masks[i * self.width + j] |= 1 << h;
                    }
                }
            }
        }
        let per_cell = self.states_per_cell() as isize;
        let w = self.width as isize;
        let deltas = HEADINGS.map(|(di, dj)| (di * w + dj) * per_cell);
        (masks, deltas)
    }

    /// The legal `(action, next_state)` pairs of a state, in action-id order.
    pub fn transitions(&self, index: usize) -> impl Iterator<Item = (Action, usize)> + '_ {
        let s = self.state(index);
        Action::ALL
            .iter()
            .filter_map(move |&a| self.step_from(s, index, a).map(|n| (a, n)))
    }

    /// Breadth-first search from `start`: per state, the fewest actions to reach it (`-1` when
    /// it cannot be reached) and the action that enters it on a shortest path (the
    /// lowest action id among the first found, so the tree is deterministic).
    pub fn breadth_first(&self, start: usize) -> (Vec<i32>, Vec<u8>) {
        let n = self.n_states();
        let mut dist = vec![-1i32; n];
        let mut via = vec![u8::MAX; n];
        if !self.state_reachable(start) {
            return (dist, via);
        }
        let mut queue = std::collections::VecDeque::new();
        dist[start] = 0;
        queue.push_back(start);
        while let Some(s) = queue.pop_front() {
            for (action, next) in self.transitions(s) {
                if dist[next] < 0 {
                    dist[next] = dist[s] + 1;
                    via[next] = action.id();
                    queue.push_back(next);
                }
            }
        }
        (dist, via)
    }

    /// The actions of a shortest path (fewest actions) from `start` to `goal`, or `None`
    /// when `goal` cannot be reached.
    pub fn shortest_path(&self, start: usize, goal: usize) -> Option<Vec<u8>> {
        let (dist, via) = self.breadth_first(start);
        if goal >= dist.len() || dist[goal] < 0 {
            return None;
        }
        let mut actions = Vec::with_capacity(dist[goal] as usize);
        let mut s = goal;
        while s != start {
            let a = Action::ALL[via[s] as usize];
            actions.push(a.id());
            // Every action is undone by its inverse, so the predecessor is one step back.
            s = self.step(s, a.inverse())?;
        }
        actions.reverse();
        Some(actions)
    }

    /// Every state on a reachable cell, in index order.
    pub fn reachable_states(&self) -> Vec<usize> {
        let per_cell = self.states_per_cell();
        self.reachable
            .iter()
            .enumerate()
            .filter(|(_, &r)| r)
            .flat_map(|(c, _)| c * per_cell..(c + 1) * per_cell)
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn open(h: usize, w: usize, n_yaw: usize, n_pitch: usize) -> Lattice {
        Lattice::new(vec![true; h * w], h, w, n_yaw, n_pitch).unwrap()
    }

    #[test]
    fn index_round_trips() {
        let l = open(3, 5, 8, 4);
        for idx in 0..l.n_states() {
            assert_eq!(l.index(l.state(idx)), idx);
        }
    }

    #[test]
    fn headings_follow_the_convention() {
        let l = open(5, 5, 8, 1);
        let at = |yaw| {
            l.index(State {
                i: 2,
                j: 2,
                yaw,
                pitch: 0,
            })
        };
        let cell = |idx: usize| (l.state(idx).i, l.state(idx).j);
        assert_eq!(cell(l.step(at(0), Action::MoveAhead).unwrap()), (3, 2));
        assert_eq!(cell(l.step(at(1), Action::MoveAhead).unwrap()), (3, 3));
        assert_eq!(cell(l.step(at(2), Action::MoveAhead).unwrap()), (2, 3));
        assert_eq!(cell(l.step(at(0), Action::MoveBack).unwrap()), (1, 2));
        assert_eq!(cell(l.step(at(0), Action::MoveRight).unwrap()), (2, 3));
        assert_eq!(cell(l.step(at(0), Action::MoveLeft).unwrap()), (2, 1));
        let l4 = open(5, 5, 4, 1);
        let s = l4.index(State {
            i: 2,
            j: 2,
            yaw: 1,
            pitch: 0,
        });
        assert_eq!(l4.state(l4.step(s, Action::MoveAhead).unwrap()).j, 3);
    }

    #[test]
    fn rotations_wrap_and_pitch_does_not() {
        let l = open(1, 1, 4, 3);
        let s = l.index(State {
            i: 0,
            j: 0,
            yaw: 0,
            pitch: 0,
        });
        assert_eq!(l.state(l.step(s, Action::RotateLeft).unwrap()).yaw, 3);
        assert_eq!(l.step(s, Action::LookUp), None);
        let down = l.step(s, Action::LookDown).unwrap();
        assert_eq!(l.state(down).pitch, 1);
        let bottom = l.step(down, Action::LookDown).unwrap();
        assert_eq!(l.step(bottom, Action::LookDown), None);
        assert_eq!(l.step(s, Action::MoveAhead), None);
    }

    #[test]
    fn no_corner_cutting() {
        // . #
        // . .   yaw 1 from (0,0) heads to (1,1); (0,1) is a wall.
        let l = Lattice::new(vec![true, false, true, true], 2, 2, 8, 1).unwrap();
        let s = l.index(State {
            i: 0,
            j: 0,
            yaw: 1,
            pitch: 0,
        });
        assert_eq!(l.step(s, Action::MoveAhead), None);
    }

    #[test]
    fn every_legal_action_is_undone_by_its_inverse() {
        let mask: Vec<bool> = (0..30).map(|k| k % 7 != 3).collect();
        let l = Lattice::new(mask, 5, 6, 8, 3).unwrap();
        for s in l.reachable_states() {
            for (a, n) in l.transitions(s) {
                assert_eq!(l.step(n, a.inverse()), Some(s));
            }
        }
    }

    #[test]
    fn breadth_first_paths_are_shortest_and_legal() {
        let mask: Vec<bool> = (0..30).map(|k| k % 7 != 3).collect();
        let l = Lattice::new(mask, 5, 6, 8, 2).unwrap();
        let start = l.reachable_states()[0];
        let (dist, _) = l.breadth_first(start);
        for goal in l.reachable_states() {
            if dist[goal] < 0 {
                assert!(l.shortest_path(start, goal).is_none());
                continue;
            }
            let actions = l.shortest_path(start, goal).unwrap();
            assert_eq!(actions.len() as i32, dist[goal]);
            let mut s = start;
            for a in actions {
                s = l.step(s, Action::ALL[a as usize]).unwrap();
            }
            assert_eq!(s, goal);
        }
    }

    #[test]
    fn bad_construction_is_an_error() {
        assert!(Lattice::new(vec![true; 4], 2, 2, 6, 1).is_err());
        assert!(Lattice::new(vec![true; 4], 2, 2, 4, 0).is_err());
        assert!(Lattice::new(vec![true; 3], 2, 2, 4, 1).is_err());
        assert!(Lattice::new(vec![], 0, 2, 4, 1).is_err());
        let l = open(2, 2, 4, 1);
        assert!(l.checked_index([0, 2, 0, 0]).is_err());
        assert!(l.checked_index([-1, 0, 0, 0]).is_err());
        assert!(l.checked_flat(16).is_err());
    }
}
