"""IQM, the stratified bootstrap and the probability of improvement against hand-computed
cases; the report on a tiny synthetic results folder."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import eal
from eal.experiments import (
    interquartile_mean,
    probability_of_improvement,
    stratified_bootstrap_ci,
)
from eal.experiments.report import make_report
from eal.experiments.runs import find_runs


@settings(max_examples=80, deadline=None)
@given(st.lists(st.floats(-1e6, 1e6, allow_nan=False), min_size=1, max_size=40))
def test_iqm_is_scipys_trimmed_mean(values):
    from scipy.stats import trim_mean

    from eal.experiments.aggregate import interquartile_mean

    np.testing.assert_allclose(interquartile_mean(np.array(values)),
                               trim_mean(np.array(values), 0.25), rtol=1e-9, atol=1e-6)


def test_iqm_by_hand():
    # Sorted: -50, 1, 2, 3, 4, 5, 6, 100; trim 2 from each end -> mean of 2, 3, 4, 5.
    assert interquartile_mean(np.array([100.0, 1, 2, 3, 4, 5, 6, -50])) == 3.5
    # 5 values: trim 1 from each end.
    assert interquartile_mean(np.array([1.0, 2, 3, 4, 10])) == 3.0
    assert interquartile_mean(np.array([7.0])) == 7.0
    np.testing.assert_allclose(interquartile_mean(np.arange(8.0).reshape(2, 4)), [1.5, 5.5])
    with pytest.raises(eal.InputError):
        interquartile_mean(np.zeros(0))


def test_bootstrap_is_seeded_and_stratified():
    # House 0 always scores 0, house 1 always 1: every replicate keeps both houses, so the
    # pooled mean is exactly 0.5 in every replicate.
    s = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
    mean = lambda x: x.mean(axis=-1)  # noqa: E731
    assert stratified_bootstrap_ci(s, mean, repetitions=500) == (0.5, 0.5, 0.5)
    rng = np.random.default_rng(0)
    noisy = rng.normal(size=(4, 6))
    a = stratified_bootstrap_ci(noisy, repetitions=2000, seed=3)
    b = stratified_bootstrap_ci(noisy, repetitions=2000, seed=3)
    assert a == b and a[1] <= a[0] <= a[2]
    assert a != stratified_bootstrap_ci(noisy, repetitions=2000, seed=4)
    with pytest.raises(eal.InputError):
        stratified_bootstrap_ci(np.array([[np.nan]]))


def test_probability_of_improvement_by_hand():
    x = np.array([[1.0, 2.0]])
    y = np.array([[0.0, 2.0]])
    # Pairs: 1>0, 1<2, 2>0, 2=2 -> (2 + 0.5) / 4.
    p, lo, hi = probability_of_improvement(x, y, repetitions=200)
    assert p == pytest.approx(0.625) and 0 <= lo <= hi <= 1
    assert probability_of_improvement(y, x, repetitions=10)[0] == pytest.approx(0.375)
    with pytest.raises(eal.InputError):
        probability_of_improvement(np.zeros((2, 3)), np.zeros((3, 3)))


def _fake_run(root, score, house, seed, final, agent="adaptive"):
    d = root / f"{score}-{agent}-h{house}-s{seed}"
    d.mkdir(parents=True)
    cfg = {"score": score, "agent": agent, "house": house, "seed": seed, "rounds": 2,
           "detector": {"model": "yolov5nu.yaml"}}
    (d / "config.json").write_text(json.dumps(cfg))
    rounds = [{"round": k, "map50": final * k / 2, "object_annotations": 3 * k,
               "class_entropy_bits": 1.0 + k, "f1_annot": 0.5 if k else None}
              for k in range(3)]
    (d / "metrics.json").write_text(json.dumps({"rounds": rounds}))


def test_report_on_a_synthetic_results_folder(tmp_path):
    for house in (1000, 1001):
        for seed in (0, 1, 2):
            _fake_run(tmp_path, "discrepancy", house, seed, 0.5 + 0.01 * seed)
            _fake_run(tmp_path, "random", house, seed, 0.2 + 0.01 * seed)
    unfinished = tmp_path / "half"
    unfinished.mkdir()
    (unfinished / "config.json").write_text(json.dumps({"rounds": 5}))
    (unfinished / "metrics.json").write_text(json.dumps({"rounds": [{}]}))
    assert len(find_runs(tmp_path)) == 12
    report = make_report(tmp_path, repetitions=300)
    text = report.read_text()
    assert "discrepancy / adaptive" in text and "random / adaptive" in text
    assert (report.parent / "map50_by_round.png").stat().st_size > 1000
    curves = (report.parent / "map50_by_round.csv").read_text().splitlines()
    assert len(curves) == 1 + 2 * 3
    poi = (report.parent / "probability_of_improvement.csv").read_text()
    assert "discrepancy / adaptive,random / adaptive,1.0" in poi
    assert "| discrepancy / adaptive | random / adaptive | 1.000" in text
    assert "| 6 | 2 |" in text  # 6 runs each; P = 1 separates with 2
    table = (report.parent / "table1.csv").read_text()
    assert "4.5" in table.splitlines()[1] or "4.5" in table  # object annotations 3, 6 -> 4.5
    with pytest.raises(eal.InputError, match="no finished run"):
        make_report(tmp_path / "half")


def test_figure_labels_use_the_papers_names():
    from eal.method_names import method_labels

    scores = method_labels(["discrepancy / adaptive", "random / adaptive", "oracle / adaptive"])
    assert scores == {"discrepancy / adaptive": "Prediction Discrepancy",
                      "random / adaptive": "Random", "oracle / adaptive": "Oracle"}
    agents = method_labels(["discrepancy / frontier", "discrepancy / random"])
    assert agents == {"discrepancy / frontier": "Frontier-Based Exploration",
                      "discrepancy / random": "Random walk"}
    mixed = method_labels(["count / sweep", "entropy / adaptive"])
    assert mixed["count / sweep"] == "Count, Sweep"


def test_comparisons_split_figures_3_and_5():
    from eal.method_names import comparisons

    methods = ["count / adaptive", "discrepancy / adaptive", "discrepancy / frontier",
               "discrepancy / random", "oracle / adaptive"]
    groups = comparisons(methods)
    assert groups == {
        "Scores with the Adaptive agent": ["count / adaptive", "discrepancy / adaptive",
                                           "oracle / adaptive"],
        "Agents with Prediction Discrepancy": ["discrepancy / adaptive",
                                               "discrepancy / frontier", "discrepancy / random"],
    }
    assert comparisons(["count / sweep"]) == {"All methods": ["count / sweep"]}


def test_a_folder_of_both_sweeps_gets_one_figure_per_comparison(tmp_path):
    for seed in (0, 1):
        _fake_run(tmp_path, "discrepancy", 1000, seed, 0.5)
        _fake_run(tmp_path, "random", 1000, seed, 0.3)
        _fake_run(tmp_path, "discrepancy", 1000, seed, 0.4, agent="frontier")
    text = make_report(tmp_path, repetitions=100).read_text()
    assert "Too few runs" not in text and "(no interval)" not in text  # 2 seeds a house
    assert "### Scores with the Adaptive agent" in text
    assert "### Agents with Prediction Discrepancy" in text
    for k in (1, 2):
        assert (tmp_path / "report" / f"map50_comparison_{k}.png").stat().st_size > 1000


def test_runs_to_separate_by_hand():
    from eal.experiments.aggregate import runs_to_separate

    # p = 0.75: Hanley-McNeil SE at n = 8 is 0.1258 (1.96 SE = 0.2466 < 0.25), at n = 7 0.1351.
    assert runs_to_separate(0.75) == 8 and runs_to_separate(0.25) == 8
    assert runs_to_separate(0.5) is None
    needed = [runs_to_separate(p) for p in (0.55, 0.6, 0.7, 0.9)]
    assert needed == sorted(needed, reverse=True) and needed[0] > 100
    assert runs_to_separate(0.55, most=10) is None
    with pytest.raises(eal.InputError):
        runs_to_separate(1.5)


def test_one_seed_a_house_is_flagged(tmp_path):
    for house in (1000, 1001):
        _fake_run(tmp_path, "discrepancy", house, 0, 0.5)
        _fake_run(tmp_path, "random", house, 0, 0.3)
    text = make_report(tmp_path, repetitions=50).read_text()
    assert "Too few runs for intervals" in text
    # Table I's cells and the probability of improvement say there is no interval rather
    # than printing a zero-width one.
    table = [line for line in text.splitlines() if line.startswith("| yolo")]
    assert len(table) == 2 + 2 and all("(no interval)" in line for line in table)
    assert not any("[" in line for line in table)


def test_strata_cut_houses_to_the_fewest_runs_and_the_report_says_how_many(tmp_path):
    from eal.experiments.runs import runs_left_out, strata

    # House 1000 has seeds 0-2 of discrepancy, house 1001 seeds 0-1: seed 2 is left out.
    for seed in (0, 1, 2):
        _fake_run(tmp_path, "discrepancy", 1000, seed, 0.5 + 0.01 * seed)
    for seed in (0, 1):
        _fake_run(tmp_path, "discrepancy", 1001, seed, 0.6 + 0.01 * seed)
        _fake_run(tmp_path, "random", 1000, seed, 0.3)
        _fake_run(tmp_path, "random", 1001, seed, 0.3)
    runs = find_runs(tmp_path)
    mine = [r for r in runs if r.method == "discrepancy / adaptive"]
    grid = strata(mine, lambda r: r.metric(-1, "map50"))
    assert grid.dtype == np.float64
    np.testing.assert_allclose(grid, [[0.50, 0.51], [0.60, 0.61]])
    assert runs_left_out(mine) == 1
    assert runs_left_out([r for r in runs if r.method == "random / adaptive"]) == 0
    with pytest.raises(eal.InputError):
        strata([], lambda r: 0.0)
    text = make_report(tmp_path, repetitions=50).read_text()
    assert "**Runs left out:**" in text and "discrepancy / adaptive (yolov5nu.yaml) 1 of 5" in text
    assert "random / adaptive (yolov5nu.yaml)" not in text.split("**Runs left out:**")[1] \
        .split("\n")[0]


def test_repeat_pairs_configurations_and_measures_the_noise_by_hand(tmp_path):
    from eal.experiments.repeat import execution_noise, make_repeat_report, pair_runs

    # A: finals 0.50, 0.52, 0.54 (seeds 0-2) for two methods in one house; B: the same runs
    # moved by +0.02, -0.02, 0 and one configuration (seed 2 of random) missing.
    moves = {0: 0.02, 1: -0.02, 2: 0.0}
    for score in ("discrepancy", "random"):
        for s in (0, 1, 2):
            _fake_run(tmp_path / "a", score, 1000, s, 0.50 + 0.02 * s)
            if not (score == "random" and s == 2):
                _fake_run(tmp_path / "b", score, 1000, s, 0.50 + 0.02 * s + moves[s])
    pairs = pair_runs(find_runs(tmp_path / "a"), find_runs(tmp_path / "b"))
    assert [(a.method, a.seed) for a, _ in pairs] == [
        ("discrepancy / adaptive", 0), ("discrepancy / adaptive", 1),
        ("discrepancy / adaptive", 2), ("random / adaptive", 0), ("random / adaptive", 1)]
    final = execution_noise(pairs, -1, repetitions=500)
    d = np.array([0.02, -0.02, 0.0, 0.02, -0.02])
    assert final.round == 2 and final.pairs == 5 and final.identical == 1
    assert final.mean_shift == pytest.approx(d.mean())
    assert final.shift_low <= final.mean_shift <= final.shift_high
    assert final.mean_abs_difference == pytest.approx(0.016)
    assert final.execution_sd == pytest.approx(np.std(d, ddof=1) / np.sqrt(2))
    # Within-group variances: A discrepancy (0.50, 0.52, 0.54), A random (0.50, 0.52),
    # B discrepancy (0.52, 0.50, 0.54), B random (0.52, 0.50).
    groups = [[0.50, 0.52, 0.54], [0.50, 0.52], [0.52, 0.50, 0.54], [0.52, 0.50]]
    assert final.seed_sd == pytest.approx(np.sqrt(np.mean([np.var(g, ddof=1)
                                                           for g in groups])))
    start = execution_noise(pairs, 0, repetitions=500)  # round 0: 0 in every fake run
    assert start.identical == 5 and start.execution_sd == 0.0
    assert execution_noise(pairs, -1, repetitions=500, seed=3) == \
        execution_noise(pairs, -1, repetitions=500, seed=3)

    report = make_repeat_report(tmp_path / "a", tmp_path / "b", repetitions=500)
    assert report == tmp_path / "b" / "repeat" / "repeat.md"
    text = report.read_text()
    assert "5 configurations" in text and "| Prediction Discrepancy, Adaptive | 3 |" in text
    rows = (report.parent / "repeat.csv").read_text().splitlines()
    assert len(rows) == 1 + 5 and "final_difference" in rows[0]


def test_repeat_rejects_folders_it_cannot_pair(tmp_path):
    from eal.experiments.repeat import make_repeat_report, pair_runs

    _fake_run(tmp_path / "a", "random", 1000, 0, 0.5)
    _fake_run(tmp_path / "b", "random", 1001, 0, 0.5)
    with pytest.raises(eal.InputError, match="no finished configuration"):
        make_repeat_report(tmp_path / "a", tmp_path / "b")
    _fake_run(tmp_path / "a" / "again", "random", 1000, 0, 0.6)
    with pytest.raises(eal.InputError, match="twice"):
        pair_runs(find_runs(tmp_path / "a"), find_runs(tmp_path / "b"))


def test_a_reports_runs_table_stands_in_for_its_run_folders(tmp_path):
    from eal.experiments.repeat import make_repeat_report
    from eal.experiments.runs import RUNS_TABLE

    for score, final in (("discrepancy", 0.5), ("random", 0.3)):
        for seed in (0, 1):
            _fake_run(tmp_path / "runs", score, 1000, seed, final + 0.01 * seed)
    report = make_report(tmp_path / "runs", tmp_path / "report", repetitions=200)
    table = report.parent / RUNS_TABLE
    assert len(table.read_text().splitlines()) == 1 + 4 * 3  # a row per run and round
    # Read back: the same runs, the same metrics to the last digit, None kept as None.
    by_key = {r.key: r for r in find_runs(tmp_path / "runs")}
    again = find_runs(table)
    assert sorted(r.key for r in again) == sorted(by_key)
    for r in again:
        assert r.rounds == [{m: v for m, v in d.items() if m in r.rounds[0]}
                            for d in by_key[r.key].rounds]
        assert r.rounds[0]["f1_annot"] is None and r.path == by_key[r.key].path
    # A report remade from the table alone writes the same curves.
    remade = make_report(table, tmp_path / "remade", repetitions=200)
    assert (remade.parent / "map50_by_round.csv").read_text() == \
        (report.parent / "map50_by_round.csv").read_text()
    # ... and eal repeat compares a table with another execution's folder (here a copy:
    # every pair identical); with the folder it was written from, it is one execution twice.
    import shutil

    shutil.copytree(tmp_path / "runs", tmp_path / "copy")
    text = make_repeat_report(table, tmp_path / "copy", tmp_path / "rep",
                              repetitions=100).read_text()
    assert "4 configurations" in text and "| 2 | 4 | 4 |" in text
    with pytest.raises(eal.InputError, match="not one twice"):
        make_repeat_report(table, tmp_path / "runs", tmp_path / "rep2", repetitions=100)


def test_pooled_executions_are_said_in_the_report(tmp_path):
    for side, move in (("a", 0.0), ("b", 0.02)):
        for seed in (0, 1):
            _fake_run(tmp_path / side, "random", 1000, seed, 0.4 + move)
    text = make_report([tmp_path / "a", tmp_path / "b"], tmp_path / "pooled",
                       repetitions=100).read_text()
    assert "4 finished runs" in text and "2 seeds" in text
    assert "**Executions pooled:** 2 of 2 configurations" in text
    assert "Executions pooled" not in make_report(tmp_path / "a", repetitions=100).read_text()


def test_a_broken_runs_table_is_an_input_error(tmp_path):
    bad = tmp_path / "runs.csv"
    bad.write_text("model,method\nx,y\n")
    with pytest.raises(eal.InputError, match=r"not a runs\.csv"):
        find_runs(bad)
    bad.write_text("run,model,method,house,seed,round,map50,object_annotations,"
                   "class_entropy_bits,f1_annot\nr,m,random / adaptive,1000,zero,0,0.5,,,\n")
    with pytest.raises(eal.InputError, match="line 2"):
        find_runs(bad)
    bad.write_text("run,model,method,house,seed,round,map50,object_annotations,"
                   "class_entropy_bits,f1_annot\nr,m,random / adaptive,1000,0,1,0.5,,,\n")
    with pytest.raises(eal.InputError, match="rounds"):
        find_runs(bad)
    with pytest.raises(eal.InputError, match="neither a folder"):
        find_runs(tmp_path / "missing")


def test_a_runs_empty_metric_reads_as_zero(tmp_path):
    from eal.experiments.runs import RunRecord

    run = RunRecord(tmp_path, "random / adaptive", "yolov5nu", 1000, 0,
                    [{"map50": 0.25, "f1_annot": None}, {"map50": float("nan"), "f1_annot": 0.5}])
    assert run.metric(0, "map50") == 0.25 and run.metric(-1, "f1_annot") == 0.5
    assert run.metric(1, "map50") == 0.0 and run.metric(0, "f1_annot") == 0.0
    with pytest.raises(KeyError):  # a metric the run never recorded is not a silent 0
        run.metric(0, "class_entropy_bits")


def test_a_run_given_twice_counts_once(tmp_path):
    for seed in (0, 1):
        _fake_run(tmp_path / "runs", "random", 1000, seed, 0.4)
    table = make_report(tmp_path / "runs", tmp_path / "first", repetitions=100).parent / "runs.csv"
    # The folder and the table written from it: 2 runs, not 2 executions of each.
    text = make_report([tmp_path / "runs", table], tmp_path / "both", repetitions=100).read_text()
    assert text.startswith("# eal report\n\n2 finished runs") and "Executions pooled" not in text
    assert "**Read twice:** 2 runs given more than once" in text
    # The folder's run executed again after the table was written: which one is meant?
    metrics = tmp_path / "runs" / "random-adaptive-h1000-s0" / "metrics.json"
    rounds = json.loads(metrics.read_text())["rounds"]
    rounds[-1]["map50"] = 0.9
    metrics.write_text(json.dumps({"rounds": rounds}))
    with pytest.raises(eal.InputError, match="given twice with different metrics"):
        make_report([table, tmp_path / "runs"], tmp_path / "again", repetitions=100)
