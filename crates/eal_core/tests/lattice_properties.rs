//! Property tests of the lattice's graph search against its own one-step transitions: on
//! random floor plans, every shortest path replays action by action to its goal in exactly
//! the breadth-first distance, each step is one of the lattice's transitions, and a state
//! is reachable exactly when breadth-first search says so.

use eal_core::lattice::{Action, Lattice};
use proptest::prelude::*;

fn floor_plan() -> impl Strategy<Value = (usize, usize, Vec<bool>, usize)> {
    (1usize..6, 1usize..6).prop_flat_map(|(h, w)| {
        (
            Just(h),
            Just(w),
            prop::collection::vec(prop::bool::weighted(0.75), h * w),
            1usize..3,
        )
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn shortest_paths_replay_in_their_distance((h, w, cells, n_pitch) in floor_plan(),
                                               start_pick in 0usize..10_000,
                                               n_yaw in prop::sample::select(vec![4usize, 8])) {
        let lattice = Lattice::new(cells, h, w, n_yaw, n_pitch).unwrap();
        let reachable: Vec<usize> =
            (0..lattice.n_states()).filter(|&s| lattice.state_reachable(s)).collect();
        prop_assume!(!reachable.is_empty());
        let start = reachable[start_pick % reachable.len()];
        let (dist, _) = lattice.breadth_first(start);
        for (goal, &distance) in dist.iter().enumerate() {
            match lattice.shortest_path(start, goal) {
                None => prop_assert!(distance < 0),
                Some(actions) => {
                    prop_assert_eq!(actions.len() as i32, distance);
                    let mut at = start;
                    for id in actions {
                        let action = Action::from_id(id as i64).unwrap();
                        let next = lattice.step(at, action);
                        prop_assert!(next.is_some(), "action {id} is not legal at {at}");
                        let next = next.unwrap();
                        prop_assert!(lattice.transitions(at).any(|(a, n)| a == action && n == next));
                        at = next;
                    }
                    prop_assert_eq!(at, goal);
                }
            }
        }
    }
}
