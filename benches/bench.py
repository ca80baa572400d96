"""Side-by-side benchmark of eal's Rust kernels against the baselines a user would reach for.

Run: ``python benches/bench.py [--quick] [--out results.json]``. Every comparison runs in this
one process on the same inputs; medians of repeated runs and their ratios are printed, and
written as JSON. The figures in docs/benchmarks.md come from this script.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

import eal

# The plain-Python discrepancy the tests check the kernel against: one reference for both.
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from reference import discrepancy as reference_discrepancy


def median_time(fn: Callable[[], object], repeat: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def house_grid(n: int = 80, room: int = 20) -> np.ndarray:
    """Rooms split by walls with doorways and a furniture block per room (benches/kernels.rs)."""
    i, j = np.mgrid[0:n, 0:n]
    wall_i = (i % room == 0) & (i > 0)
    wall_j = (j % room == 0) & (j > 0)
    door_i = (j % room >= 8) & (j % room < 12)
    door_j = (i % room >= 8) & (i % room < 12)
    blocked = (wall_i & ~door_i) | (wall_j & ~door_j)
    blocked |= (i % room >= 4) & (i % room < 7) & (j % room >= 13) & (j % room < 17)
    return ~blocked


# ---------------------------------------------------------------- planner baselines


def lattice_edges(lattice: eal.Lattice) -> tuple[np.ndarray, np.ndarray]:
    """Every legal transition (src, dst) of the lattice; static, so built once."""
    src, dst = [], []
    for s in lattice.reachable_states():
        for _, nxt in lattice.transitions(int(s)):
            src.append(int(s))
            dst.append(nxt)
    return np.asarray(src), np.asarray(dst)


def weights(lattice: eal.Lattice, ucb: np.ndarray, visited: np.ndarray) -> np.ndarray:
    reach = np.broadcast_to(lattice.reachable[:, :, None, None], ucb.shape)
    lo, hi = ucb[reach].min(), ucb[reach].max()
    u = (ucb - lo) / (hi - lo) if hi > lo else np.zeros_like(ucb)
    w = (1.0 - u) / 2.0
    w[np.broadcast_to(visited[:, :, None, None], ucb.shape)] = 1.0
    return w.reshape(-1)


def scipy_decision(lattice, edges, ucb, visited, start, candidates):
    """(a) scipy.sparse.csgraph.dijkstra from the start, then Python path traces."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import dijkstra

    w = weights(lattice, ucb, visited)
    src, dst = edges
    n = lattice.n_states
    graph = csr_matrix((w[dst], (src, dst)), shape=(n, n))
    _, pred = dijkstra(graph, indices=start, return_predecessors=True)
    flat_ucb = ucb.reshape(-1)
    best, best_alpha = None, -np.inf
    for c in candidates:
        path, s = [], int(c)
        while s != start and s >= 0:
            path.append(s)
            s = int(pred[s])
        if s != start or not path:
            continue
        alpha = float(np.mean(flat_ucb[path]))
        if alpha > best_alpha:
            best, best_alpha = path[::-1], alpha
    return best


def networkx_decision(graph, lattice, ucb, visited, start, candidates):
    """(b) one networkx A* query per candidate."""
    import networkx as nx

    w = weights(lattice, ucb, visited)
    flat_ucb = ucb.reshape(-1)
    best, best_alpha = None, -np.inf
    for c in candidates:
        try:
            path = nx.astar_path(graph, start, int(c), weight=lambda u, v, d: w[v])[1:]
        except nx.NetworkXNoPath:
            continue
        alpha = float(np.mean(flat_ucb[path]))
        if alpha > best_alpha:
            best, best_alpha = path, alpha
    return best


def bench_planner(results: dict, quick: bool) -> None:
    import networkx as nx

    lattice = eal.Lattice(house_grid(80), 8, 4)
    rng = np.random.default_rng(0)
    ucb = rng.random(lattice.shape)
    visited = np.zeros((80, 80), bool)
    visited[:10, :10] = True
    start = lattice.index((2, 2, 0, 1))
    plan50 = eal.plan(lattice, ucb, visited, start, candidates=50, seed=1)
    candidates = lattice.indices_of(plan50.candidates)
    repeat = 5 if quick else 20
    t50 = median_time(lambda: eal.plan(lattice, ucb, visited, start, candidates=50, seed=1),
                      repeat)
    tall = median_time(lambda: eal.plan(lattice, ucb, visited, start, candidates="all"), repeat)
    edges = lattice_edges(lattice)
    tscipy = median_time(
        lambda: scipy_decision(lattice, edges, ucb, visited, start, candidates), repeat)
    graph = nx.DiGraph()
    graph.add_edges_from(zip(edges[0].tolist(), edges[1].tolist(), strict=True))
    n_nx = 5 if quick else 50
    t0 = time.perf_counter()
    networkx_decision(graph, lattice, ucb, visited, start, candidates[:n_nx])
    tnx = (time.perf_counter() - t0) * (50 / n_nx)
    results["planner"] = {
        "lattice": "80 x 80 house, 8 yaws, 4 pitches "
                   f"({int(lattice.reachable.sum()) * 32} reachable states)",
        "eal_plan_50_s": t50,
        "eal_plan_all_s": tall,
        "scipy_dijkstra_traces_s": tscipy,
        "networkx_astar_50_s": tnx,
        "networkx_queries_timed": n_nx,
        "ratio_scipy_over_eal": tscipy / t50,
        "ratio_networkx_over_eal": tnx / t50,
        "ratio_all_over_50": tall / t50,
    }


# ---------------------------------------------------------------- discrepancy baseline


def python_pair(ba, ca, bb, cb, ra, rb, min_size=24.0, border=16.0):
    """The plain-Python discrepancy, at the paper's thresholds."""
    return reference_discrepancy(ba, ca, bb, cb, ra, rb, min_size, border)


def bench_discrepancy(results: dict, quick: bool) -> None:
    rng = np.random.default_rng(2)
    frames, per = 10_000, 10
    xy = rng.integers(0, 560, (frames * per, 2)).astype(float)
    size = rng.integers(16, 80, (frames * per, 1)).astype(float)
    boxes = np.hstack([xy, xy + size])
    classes = rng.integers(0, 30, frames * per)
    offsets = np.arange(0, frames * per + 1, per)
    pairs = np.stack([np.arange(frames), (np.arange(frames) + 1) % frames], 1)
    ra = np.tile([0.0, 0.0, 320.0, 640.0], (frames, 1))
    rb = np.tile([320.0, 0.0, 640.0, 640.0], (frames, 1))
    repeat = 5 if quick else 20
    teal = median_time(lambda: eal.discrepancy_batch(boxes, classes, offsets, pairs, ra, rb),
                       repeat)
    box_list, cls_list = boxes.tolist(), classes.tolist()

    def plain():
        return [python_pair(box_list[i * per:(i + 1) * per], cls_list[i * per:(i + 1) * per],
                            box_list[j * per:(j + 1) * per], cls_list[j * per:(j + 1) * per],
                            ra[0], rb[0]) for i, j in pairs.tolist()]

    values, _ = eal.discrepancy_batch(boxes, classes, offsets, pairs, ra, rb)
    assert values.tolist() == plain()
    tpy = median_time(plain, 1 if quick else 3)
    results["discrepancy"] = {
        "pairs": frames, "boxes_per_frame": per,
        "eal_batch_s": teal, "plain_python_s": tpy, "ratio_python_over_eal": tpy / teal,
    }


# ---------------------------------------------------------------- CCMS baselines


def make_objects(m, per, dim, seed):
    rng = np.random.default_rng(seed)
    n = m * per
    return (rng.integers(0, 30, n), rng.uniform(0.2, 1.0, n).astype(np.float32),
            rng.uniform(-1, 1, (n, dim)).astype(np.float32),
            np.arange(0, n + 1, per, dtype=np.int64))


def ccms_numpy(classes, scores, features, offsets, min_score=0.05):
    """Vectorised numpy CCMS for images of equal object count, in blocks of rows."""
    m = len(offsets) - 1
    per = int(offsets[1] - offsets[0])
    f = features / np.maximum(np.linalg.norm(features, axis=1, keepdims=True), 1e-12)
    valid = (scores > min_score).reshape(m, per)
    s = scores.reshape(m, per) * valid
    fv, cv = f.reshape(m, per, -1), classes.reshape(m, per)
    out = np.empty((m, m), np.float32)
    block = max(1, 4_000_000 // (per * per * m))
    for i0 in range(0, m, block):
        i1 = min(m, i0 + block)
        cos = np.einsum("ipd,jqd->ijpq", fv[i0:i1], fv)  # (b, m, per, per)
        same = (cv[i0:i1, None, :, None] == cv[None, :, None, :]) & valid[None, :, None, :]
        same &= valid[i0:i1, None, :, None]
        masked = np.where(same, cos, -np.inf)
        best_ij = np.maximum(masked.max(axis=3), -1.0)
        best_ji = np.maximum(masked.max(axis=2), -1.0)
        s_ij = (best_ij * s[i0:i1, None, :]).sum(-1) / s[i0:i1, None, :].sum(-1)
        s_ji = (best_ji * s[None, :, :]).sum(-1) / s[None, :, :].sum(-1)
        out[i0:i1] = 0.5 * (s_ij + s_ji)
    return out


def ccms_torch(classes, scores, features, offsets, min_score=0.05):
    """The same vectorised CCMS with torch on the CPU."""
    import torch

    m = len(offsets) - 1
    per = int(offsets[1] - offsets[0])
    f = torch.nn.functional.normalize(torch.as_tensor(features), dim=1)
    sc = torch.as_tensor(scores)
    valid = (sc > min_score).reshape(m, per)
    s = sc.reshape(m, per) * valid
    fv, cv = f.reshape(m, per, -1), torch.as_tensor(classes).reshape(m, per)
    out = torch.empty((m, m))
    block = max(1, 4_000_000 // (per * per * m))
    for i0 in range(0, m, block):
        i1 = min(m, i0 + block)
        cos = torch.einsum("ipd,jqd->ijpq", fv[i0:i1], fv)
        same = (cv[i0:i1, None, :, None] == cv[None, :, None, :]) & valid[None, :, None, :]
        same &= valid[i0:i1, None, :, None]
        masked = cos.masked_fill(~same, float("-inf"))
        best_ij = masked.amax(dim=3).clamp(min=-1.0)
        best_ji = masked.amax(dim=2).clamp(min=-1.0)
        s_ij = (best_ij * s[i0:i1, None, :]).sum(-1) / s[i0:i1, None, :].sum(-1)
        s_ji = (best_ji * s[None, :, :]).sum(-1) / s[None, :, :].sum(-1)
        out[i0:i1] = 0.5 * (s_ij + s_ji)
    return out.numpy()


def bench_ccms(results: dict, quick: bool) -> None:
    results["ccms"] = {}
    try:
        import torch
    except ImportError:
        torch = None
    for m, per in [(260, 10), (2000, 20)]:
        data = make_objects(m, per, 256, 3)
        repeat = 3 if (quick or m > 1000) else 10
        teal = median_time(lambda d=data: eal.ccms(*d), repeat)
        got = eal.ccms(*data)
        np.testing.assert_allclose(ccms_numpy(*data), got, atol=1e-4)
        tnp = median_time(lambda d=data: ccms_numpy(*d), 1 if m > 1000 else repeat)
        entry = {"eal_s": teal, "numpy_s": tnp, "ratio_numpy_over_eal": tnp / teal}
        if torch is not None:
            np.testing.assert_allclose(ccms_torch(*data), got, atol=1e-4)
            ttorch = median_time(lambda d=data: ccms_torch(*d), 1 if m > 1000 else repeat)
            entry |= {"torch_cpu_s": ttorch, "ratio_torch_over_eal": ttorch / teal}
        results["ccms"][f"{m} images x {per} objects x 256"] = entry


# ---------------------------------------------------------------- simulator


def bench_simulator(results: dict, quick: bool) -> None:
    """Frames per second of the MuJoCo house on one core (Mesa's llvmpipe with one thread)."""
    import os

    os.environ.setdefault("LP_NUM_THREADS", "1")
    os.environ.setdefault("MUJOCO_GL", "egl")
    from eal.envs.suite import ADAPTATION_HOUSES, suite_env

    results["simulator"] = {"llvmpipe_threads": os.environ["LP_NUM_THREADS"]}
    n = 30 if quick else 100
    for size in (640, 320):
        with suite_env(ADAPTATION_HOUSES[0], image_size=size) as env:
            states = env.lattice.reachable_states()
            rng = np.random.default_rng(0)
            picks = [int(states[rng.integers(len(states))]) for _ in range(n)]
            env.teleport(picks[0])
            t0 = time.perf_counter()
            for s in picks:
                env.teleport(s)
            rgb = n / (time.perf_counter() - t0)
            t0 = time.perf_counter()
            for s in picks:
                env.teleport(s)
                env.ground_truth()
            both = n / (time.perf_counter() - t0)
        results["simulator"][f"{size}px"] = {"rgb_fps": rgb, "rgb_and_ground_truth_fps": both}


# ---------------------------------------------------------------- full decision, step, retrain


def bench_decision(results: dict, quick: bool) -> None:
    """One Adaptive-agent decision on one core: refit the forest surrogate, score UCB over
    every state, plan with 50 candidates; with scikit-learn's forest (the baseline) and with
    eal's Rust forest, on the same samples. Then the two forests' held-out R^2 on recorded
    discrepancy scores (benches/data, written by benches/record_scores.py)."""
    from eal.surrogate import ForestSurrogate

    lattice = eal.Lattice(house_grid(80), 8, 4)
    rng = np.random.default_rng(5)
    states = lattice.reachable_states()
    visited = np.zeros((80, 80), bool)
    start = lattice.index((2, 2, 0, 1))
    results["decision"] = {}
    for n in (400, 2000, 4000):
        picks = rng.choice(states, size=n, replace=False)
        values = rng.poisson(1.0, size=n).astype(float)
        row: dict = {}
        for backend in ("sklearn", "rust"):
            sur = ForestSurrogate(lattice, seed=0, backend=backend)
            repeat = 1 if quick and backend == "sklearn" else 3 if quick else 5
            fit = median_time(lambda s=sur, p=picks, v=values: s.fit(p, v), repeat)
            ucb_t = median_time(sur.ucb, repeat)
            ucb = sur.ucb()
            plan_t = median_time(lambda u=ucb: eal.plan(lattice, u, visited, start, seed=0),
                                 repeat)
            row[backend] = {"fit_s": fit, "ucb_all_states_s": ucb_t, "plan_s": plan_t,
                            "decision_s": fit + ucb_t + plan_t}
        row["rust_speedup"] = row["sklearn"]["decision_s"] / row["rust"]["decision_s"]
        results["decision"][f"{n} samples"] = row
    results["surrogate_quality"] = surrogate_quality()


def surrogate_quality(path: str = "benches/data/discrepancy-h1000.npz",
                      splits: int = 5) -> dict:
    """Held-out R^2 of both forests on recorded scores: ``splits`` random 80/20 splits; the
    mean and standard deviation over splits, per score vector in the file."""
    from pathlib import Path

    from sklearn.metrics import r2_score

    from eal.surrogate import ForestSurrogate

    if not Path(path).exists():
        return {"skipped": f"{path} not found (python benches/record_scores.py writes it)"}
    data = np.load(path)
    lattice = eal.Lattice(data["reachable"], int(data["shape"][2]), int(data["shape"][3]))
    # One sample per state (a walk revisits states, and a held-out revisit is no test).
    _, first = np.unique(data["states"], return_index=True)
    states = data["states"][np.sort(first)]
    out: dict = {"samples": len(states)}
    for key in sorted(k for k in data.files if k.startswith("scores")):
        scores = data[key][np.sort(first)]
        r2: dict[str, list[float]] = {"sklearn": [], "rust": []}
        for split in range(splits):
            order = np.random.default_rng(split).permutation(len(states))
            cut = int(0.8 * len(states))
            train, test = order[:cut], order[cut:]
            for backend in r2:
                sur = ForestSurrogate(lattice, seed=split, backend=backend)
                sur.fit(states[train], scores[train])
                mu, _ = sur.mean_std()
                at = {int(s): k for k, s in enumerate(lattice.reachable_states())}
                pred = mu[[at[int(s)] for s in states[test]]]
                r2[backend].append(float(r2_score(scores[test], pred)))
        out[key] = {b: {"r2_mean": float(np.mean(v)), "r2_std": float(np.std(v))}
                    for b, v in r2.items()}
        out[key]["nonzero_fraction"] = float(np.mean(scores > 0))
    return out


def bench_step_and_retrain(results: dict, quick: bool) -> None:
    """An environment step (render 640 px + detect with yolov5nu) and one retrain (yolov5nu,
    20 annotated frames at 320 px, 5 epochs; 1 with --quick), on the CPU."""
    import os
    import tempfile
    from pathlib import Path

    os.environ.setdefault("MUJOCO_GL", "egl")
    from eal.detector import Detector, DetectorConfig, write_yolo_dataset
    from eal.envs.suite import ADAPTATION_HOUSES, suite_class_names, suite_env

    with tempfile.TemporaryDirectory() as tmp:
        os.environ["EAL_CACHE"] = tmp
        names = suite_class_names()
        for size in (640, 320):
            det = Detector(DetectorConfig(image_size=size, pretrain_epochs=0,
                                          retrain_epochs=1 if quick else 5, batch=8), names,
                           Path(tmp) / f"d{size}")
            det.pretrain(lambda root: root)
            with suite_env(ADAPTATION_HOUSES[0], image_size=size) as env:
                env.reset(seed=0)
                legal = [a for a, _ in env.lattice.transitions(env.state)]

                def step(env=env, det=det, legal=legal):
                    obs = env.step(legal[0]).observation
                    det.predict([obs.rgb])

                results[f"step_{size}px"] = {"render_and_detect_s": median_time(step, 10)}
                if size == 320:
                    states = env.lattice.reachable_states()
                    frames, truths = [], []
                    for k in range(20):
                        obs = env.teleport(int(states[(k * 97) % len(states)]))
                        frames.append(obs.rgb)
                        truths.append(env.ground_truth())
                    data = write_yolo_dataset(Path(tmp) / "ds", frames, truths, names)
                    t0 = time.perf_counter()
                    det.retrain(data, "bench")
                    results["retrain_320px_20_frames"] = {
                        "epochs": det.config.retrain_epochs,
                        "seconds": time.perf_counter() - t0}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions")
    parser.add_argument("--out", default=None, help="write the results as JSON here")
    parser.add_argument("--only", default=None,
                        choices=["planner", "discrepancy", "ccms", "simulator", "decision",
                                 "training"])
    args = parser.parse_args()
    results: dict = {"machine": f"{platform.processor() or platform.machine()}, "
                                f"{__import__('os').cpu_count()} cores",
                     "eal": eal.__version__}
    for name, fn in [("planner", bench_planner), ("discrepancy", bench_discrepancy),
                     ("ccms", bench_ccms), ("simulator", bench_simulator),
                     ("decision", bench_decision), ("training", bench_step_and_retrain)]:
        if args.only in (None, name):
            before = set(results)
            fn(results, args.quick)
            print(json.dumps({k: results[k] for k in results if k not in before}, indent=2),
                  flush=True)
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(results, fh, indent=2)


if __name__ == "__main__":
    main()
