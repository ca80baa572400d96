//! Criterion benchmarks of the eal_core kernels at the sizes the paper's runs use.
//!
//! `cargo bench` runs them; `benches/bench.py` times the same work from Python beside the
//! baselines a user would otherwise reach for.

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use eal_core::ccms::{ccms, Objects};
use eal_core::discrepancy::{batch, Buffer, Ignore, Rect};
use eal_core::forest::{Forest, ForestParams, GridFeature};
use eal_core::kmedoids::kmedoids;
use eal_core::lattice::Lattice;
use eal_core::planner::{plan, Candidates};
use eal_core::rng::SplitMix64;

/// An 80 x 80 house: 4 x 4 rooms of 20 x 20 cells split by walls with doorways, and some
/// furniture blocks; the same layout as `house_grid` in benches/bench.py.
fn house(n: usize) -> Vec<bool> {
    let mut cells = vec![true; n * n];
    let room = 20;
    for i in 0..n {
        for j in 0..n {
            let wall_i = i % room == 0 && i > 0;
            let wall_j = j % room == 0 && j > 0;
            let door_i = (j % room) >= 8 && (j % room) < 12;
            let door_j = (i % room) >= 8 && (i % room) < 12;
            if (wall_i && !door_i) || (wall_j && !door_j) {
                cells[i * n + j] = false;
            }
            // A 3 x 4 furniture block in each room.
            if (i % room) >= 4 && (i % room) < 7 && (j % room) >= 13 && (j % room) < 17 {
                cells[i * n + j] = false;
            }
        }
    }
    cells
}

fn bench_plan(c: &mut Criterion) {
    let n = 80;
    let lattice = Lattice::new(house(n), n, n, 8, 4).unwrap();
    let mut rng = SplitMix64::new(Some(0));
    let ucb: Vec<f64> = (0..lattice.n_states())
        .map(|_| (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64)
        .collect();
    let visited: Vec<bool> = (0..n * n).map(|k| (k / n) < 10 && (k % n) < 10).collect();
    let start = lattice.index(eal_core::lattice::State {
        i: 2,
        j: 2,
        yaw: 0,
        pitch: 1,
    });
    c.bench_function("plan/80x80x8x4/50 candidates", |b| {
        b.iter(|| {
            plan(
                &lattice,
                &ucb,
                &visited,
                start,
                Candidates::Random {
                    n: 50,
                    seed: Some(1),
                },
            )
            .unwrap()
        })
    });
    c.bench_function("plan/80x80x8x4/all", |b| {
        b.iter(|| plan(&lattice, &ucb, &visited, start, Candidates::All).unwrap())
    });
    // Equal costs everywhere (every state costs 1/2): the tie-heaviest input.
    let constant = vec![1.0; lattice.n_states()];
    c.bench_function("plan/80x80x8x4/constant ucb", |b| {
        b.iter(|| plan(&lattice, &constant, &visited, start, Candidates::All).unwrap())
    });
}

fn bench_discrepancy(c: &mut Criterion) {
    let frames = 10_000;
    let per_frame = 10;
    let mut rng = SplitMix64::new(Some(2));
    let mut boxes: Vec<Rect> = Vec::new();
    let mut classes = Vec::new();
    let mut offsets = vec![0i64];
    for _ in 0..frames {
        for _ in 0..per_frame {
            let x = rng.below(560) as f64;
            let y = rng.below(560) as f64;
            let s = 16.0 + rng.below(64) as f64;
            boxes.push([x, y, x + s, y + s]);
            classes.push(rng.below(30) as i64);
        }
        offsets.push(boxes.len() as i64);
    }
    let pairs: Vec<[i64; 2]> = (0..frames as i64)
        .map(|f| [f, (f + 1) % frames as i64])
        .collect();
    let ra: Vec<Rect> = vec![[0.0, 0.0, 320.0, 640.0]; frames];
    let rb: Vec<Rect> = vec![[320.0, 0.0, 640.0, 640.0]; frames];
    let buffer = Buffer {
        boxes: &boxes,
        classes: &classes,
        offsets: &offsets,
    };
    c.bench_function("discrepancy_batch/10000 pairs x 10 boxes", |b| {
        b.iter(|| {
            batch(
                &buffer,
                black_box(&pairs),
                &ra,
                &rb,
                Ignore::default(),
                None,
            )
            .unwrap()
        })
    });
}

fn objects(
    m: usize,
    per_image: usize,
    dim: usize,
    seed: u64,
) -> (Vec<i64>, Vec<f32>, Vec<f32>, Vec<i64>) {
    let mut rng = SplitMix64::new(Some(seed));
    let n = m * per_image;
    let classes = (0..n).map(|_| rng.below(30) as i64).collect();
    let scores = (0..n)
        .map(|_| 0.2 + 0.8 * (rng.below(1000) as f32 / 1000.0))
        .collect();
    let features = (0..n * dim)
        .map(|_| rng.below(2001) as f32 / 1000.0 - 1.0)
        .collect();
    let offsets = (0..=m).map(|k| (k * per_image) as i64).collect();
    (classes, scores, features, offsets)
}

fn bench_ccms(c: &mut Criterion) {
    let mut group = c.benchmark_group("ccms");
    group.sample_size(10);
    for (m, per_image) in [(260usize, 10usize), (2000, 20)] {
        let (classes, scores, features, offsets) = objects(m, per_image, 256, 3);
        let objs = Objects {
            classes: &classes,
            scores: &scores,
            features: &features,
            dim: 256,
            offsets: &offsets,
        };
        group.bench_function(format!("{m} images x {per_image} objects x 256"), |b| {
            b.iter(|| ccms(&objs, 0.05).unwrap())
        });
        if m == 260 {
            let sim = ccms(&objs, 0.05).unwrap();
            let fixed: Vec<usize> = (0..200).collect();
            group.bench_function("kmedoids 260 points, 200 fixed, k = 20", |b| {
                b.iter(|| kmedoids(&sim, m, 20, &fixed, Some(0), 100).unwrap())
            });
        }
    }
    group.finish();
}

/// The Adaptive agent's surrogate at 4,000 visited states of the 80 x 80 x 8 x 4 lattice:
/// refit (100 trees, one thread) and mean/std over every state.
fn bench_forest(c: &mut Criterion) {
    let (h, w, n_yaw, n_pitch) = (80usize, 80usize, 8usize, 4usize);
    let rows: Vec<f64> = (0..h).map(|i| i as f64 / (h - 1) as f64).collect();
    let cols: Vec<f64> = (0..w).map(|j| j as f64 / (w - 1) as f64).collect();
    let angle = |k: usize| 2.0 * std::f64::consts::PI * k as f64 / n_yaw as f64;
    let sin: Vec<f64> = (0..n_yaw).map(|k| angle(k).sin()).collect();
    let cos: Vec<f64> = (0..n_yaw).map(|k| angle(k).cos()).collect();
    let pitch: Vec<f64> = (0..n_pitch)
        .map(|p| p as f64 / (n_pitch - 1) as f64)
        .collect();
    let mut rng = SplitMix64::new(Some(5));
    let (mut x, mut y) = (Vec::new(), Vec::new());
    for _ in 0..4000 {
        let (i, j, k, p) = (
            rng.below(h),
            rng.below(w),
            rng.below(n_yaw),
            rng.below(n_pitch),
        );
        x.extend([rows[i], cols[j], sin[k], cos[k], pitch[p]]);
        // Poisson-like counts: a few objects disagree here and there.
        y.push((rng.below(1000) as f64 / 1000.0).powi(3) * 4.0);
    }
    let params = ForestParams {
        seed: Some(0),
        ..ForestParams::default()
    };
    c.bench_function("forest/fit 4000 x 5, 100 trees", |b| {
        b.iter(|| Forest::fit(black_box(&x), 5, black_box(&y), &params).unwrap())
    });
    let forest = Forest::fit(&x, 5, &y, &params).unwrap();
    let features = [
        GridFeature {
            axis: 0,
            values: &rows,
        },
        GridFeature {
            axis: 1,
            values: &cols,
        },
        GridFeature {
            axis: 2,
            values: &sin,
        },
        GridFeature {
            axis: 2,
            values: &cos,
        },
        GridFeature {
            axis: 3,
            values: &pitch,
        },
    ];
    c.bench_function("forest/predict_grid 80x80x8x4", |b| {
        b.iter(|| {
            forest
                .predict_grid(black_box(&[h, w, n_yaw, n_pitch]), &features)
                .unwrap()
        })
    });
}

criterion_group!(
    benches,
    bench_plan,
    bench_discrepancy,
    bench_ccms,
    bench_forest
);
criterion_main!(benches);
