"""Hostile input, as a user could give it: each case must raise ``eal.InputError`` whose
message names the offending value, never a ``TypeError``, an ``OverflowError``, a panic, a
hang or an aborted process. The native API's cases with huge sizes also run in a
subprocess, where an abort (an allocation failure is not a panic) would show as a signal."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import eal

OPEN = np.ones((3, 3), bool)
L = eal.Lattice(OPEN, 8, 1)
Z = np.zeros(L.shape)
V = np.zeros((3, 3), bool)
X = np.random.default_rng(0).random((20, 2))
Y = np.random.default_rng(1).random(20)
E4 = np.zeros((0, 4))
E0 = np.zeros(0, np.int64)
R = [0.0, 0.0, 10.0, 10.0]
SWEEP_CPU = str(Path(__file__).resolve().parents[1] / "configs" / "sweep-cpu.toml")
SIM = np.eye(3, dtype=np.float32)
F = eal.Forest.fit(X, Y, n_trees=2)
WIDE = Z.copy()
WIDE[0, 0, 0, 0], WIDE[2, 2, 0, 0] = -1e308, 1e308

NATIVE = [
    ("Lattice n_yaw float", lambda: eal.Lattice(OPEN, 8.0), "n_yaw", "8.0"),
    ("Lattice n_pitch 2**64", lambda: eal.Lattice(OPEN, 8, 2**64), "n_pitch",
     "18446744073709551616"),
    ("Lattice n_yaw bool", lambda: eal.Lattice(OPEN, True), "n_yaw", "bool"),
    ("Lattice n_yaw 5", lambda: eal.Lattice(OPEN, 5), "n_yaw", "5"),
    ("Lattice reachable 1-d", lambda: eal.Lattice(np.ones(3, bool)), "reachable", "(3)"),
    ("Lattice reachable str", lambda: eal.Lattice("house"), "reachable", "dtype bool"),
    ("state outside", lambda: L.state(10**6), "1000000", "outside"),
    ("step action 9", lambda: L.step(0, 9), "action", "9"),
    ("plan candidates bool", lambda: eal.plan(L, Z, V, 0, candidates=True), "candidates", "bool"),
    ("plan candidates text", lambda: eal.plan(L, Z, V, 0, candidates="some"), "candidates", "some"),
    ("plan candidates 0", lambda: eal.plan(L, Z, V, 0, candidates=0), "candidates", "0"),
    ("plan ucb NaN", lambda: eal.plan(L, np.full(L.shape, np.nan), V, 0), "ucb", "NaN"),
    ("plan ucb too wide", lambda: eal.plan(L, WIDE, V, 0), "ucb", "1e308"),
    ("plan ucb shape", lambda: eal.plan(L, np.zeros((3, 3)), V, 0), "ucb", "(3, 3)"),
    ("plan start outside", lambda: eal.plan(L, Z, V, 10**6), "start", "1000000"),
    ("plan seed -1", lambda: eal.plan(L, Z, V, 0, seed=-1), "seed", "-1"),
    ("plan seed 2**64", lambda: eal.plan(L, Z, V, 0, seed=2**64), "seed", "18446744073709551616"),
    ("plan lattice", lambda: eal.plan("L", Z, V, 0), "lattice", "eal.Lattice"),
    ("Forest n_trees 2**40", lambda: eal.Forest.fit(X, Y, n_trees=2**40), "n_trees",
     "1099511627776"),
    ("Forest n_trees 0", lambda: eal.Forest.fit(X, Y, n_trees=0), "n_trees", "0"),
    ("Forest threads 2**40", lambda: eal.Forest.fit(X, Y, threads=2**40), "threads",
     "1099511627776"),
    ("Forest bootstrap 'no'", lambda: eal.Forest.fit(X, Y, bootstrap="no"), "bootstrap", "no"),
    ("Forest bootstrap 1", lambda: eal.Forest.fit(X, Y, bootstrap=1), "bootstrap", "1"),
    ("Forest max_bins 1", lambda: eal.Forest.fit(X, Y, max_bins=1), "max_bins", "1"),
    ("Forest y length", lambda: eal.Forest.fit(X, Y[:3]), "y", "3"),
    ("predict_grid shape 2**64",
     lambda: F.predict_grid((2**64, 2), (0, 1), [np.zeros(2), np.zeros(2)]), "shape[0]",
     "18446744073709551616"),
    ("predict_grid axes text", lambda: F.predict_grid((2, 2), "01", [np.zeros(2)] * 2),
     "axes", "'01'"),
    ("Forest x NaN", lambda: eal.Forest.fit(np.full((4, 2), np.nan), Y[:4]), "x", "NaN"),
    ("discrepancy min_size str",
     lambda: eal.discrepancy(E4, E0, E4, E0, R, R, min_size="x"), "min_size", "x"),
    ("discrepancy border bool",
     lambda: eal.discrepancy(E4, E0, E4, E0, R, R, border=True), "border", "True"),
    ("discrepancy min_size -1",
     lambda: eal.discrepancy(E4, E0, E4, E0, R, R, min_size=-1.0), "min_size", "-1"),
    ("discrepancy region short", lambda: eal.discrepancy(E4, E0, E4, E0, R[:3], R),
     "region_a", "3"),
    ("discrepancy boxes shape",
     lambda: eal.discrepancy(np.zeros((1, 3)), np.zeros(1, np.int64), E4, E0, R, R),
     "boxes_a", "3"),
    ("ccms million empty images",
     lambda: eal.ccms(E0, np.zeros(0, np.float32), np.zeros((0, 4), np.float32),
                      np.zeros(10**6 + 1, np.int64)), "offsets", "1000000"),
    ("ccms min_score str",
     lambda: eal.ccms(E0, np.zeros(0, np.float32), np.zeros((0, 4), np.float32),
                      np.zeros(1, np.int64), min_score="low"), "min_score", "low"),
    ("kmedoids max_iter 2**64", lambda: eal.kmedoids(SIM, 1, max_iter=2**64), "max_iter",
     "18446744073709551616"),
    ("kmedoids max_iter -1", lambda: eal.kmedoids(SIM, 1, max_iter=-1), "max_iter", "-1"),
    ("kmedoids k 4 of 3", lambda: eal.kmedoids(SIM, 4), "k", "4"),
    ("kmedoids not square", lambda: eal.kmedoids(np.zeros((2, 3), np.float32), 1),
     "similarity", "(2, 3)"),
]


@pytest.mark.parametrize(("name", "call", "argument", "value"), NATIVE,
                         ids=[c[0] for c in NATIVE])
def test_native_bad_inputs_are_input_errors_naming_the_value(name, call, argument, value):
    with pytest.raises(eal.InputError) as err:
        call()
    message = str(err.value)
    assert argument in message and value in message, message


def test_numpy_scalars_are_accepted_where_ints_are():
    lattice = eal.Lattice(OPEN, np.int64(8), np.int32(1))
    plan = eal.plan(lattice, Z, V, np.int64(0), candidates=np.int64(5), seed=np.uint64(3))
    assert len(plan.candidates) == 5
    assert eal.Forest.fit(X, Y, n_trees=np.int64(3), bootstrap=np.bool_(False)).n_trees == 3


HUGE = [
    "eal.Forest.fit(x, y, n_trees=2**40)",
    "eal.Forest.fit(x, y, threads=2**40)",
    "eal.ccms(np.zeros(0, np.int64), np.zeros(0, np.float32), np.zeros((0, 4), np.float32),"
    " np.zeros(10**6 + 1, np.int64))",
    "f = eal.Forest.fit(x, y, n_trees=2); f.predict_grid((1 << 16, 1 << 16), (0, 1), "
    "[np.zeros(1 << 16), np.zeros(1 << 16)])",
    "l = eal.Lattice(np.ones((3, 3), bool), 8, 1); u = np.zeros(l.shape);"
    " u[0, 0, 0, 0], u[2, 2, 0, 0] = -1e308, 1e308;"
    " eal.plan(l, u, np.zeros((3, 3), bool), 0, candidates='all')",
]


@pytest.mark.parametrize("call", HUGE)
def test_huge_sizes_fail_cleanly_in_a_subprocess(call):
    """An abort or a runaway would kill or hang the child: it must exit 0 after an
    InputError, within the timeout."""
    code = ("import numpy as np, eal\n"
            "x = np.random.default_rng(0).random((20, 2)); y = x[:, 0]\n"
            f"try:\n    {call}\nexcept eal.InputError as err:\n    print('refused:', err)\n"
            "else:\n    raise SystemExit('accepted')\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0 and "refused:" in done.stdout, done.stdout + done.stderr


CONFIGS = [
    ({"rounds": -1}, "rounds", "-1"),
    ({"steps": "200"}, "steps", "200"),
    ({"annotations": 1.5}, "annotations", "1.5"),
    ({"seed": -3}, "seed", "-3"),
    ({"kappa": float("inf")}, "kappa", "inf"),
    ({"kappa": "three"}, "kappa", "three"),
    ({"forest_trees": 2**40}, "forest_trees", "1099511627776"),
    ({"candidates": 0}, "candidates", "0"),
    ({"score": "magic"}, "score", "magic"),
    ({"agent": "teleport"}, "agent", "teleport"),
    ({"env": "unity"}, "env", "unity"),
    ({"oracle": "human"}, "oracle", "human"),
    ({"detector": {"conf": 1.5}}, "conf", "1.5"),
    ({"detector": {"nms_iou": 0}}, "nms_iou", "0"),
    ({"detector": {"retrain_lr": float("inf")}}, "retrain_lr", "inf"),
    ({"detector": {"device": "cuda:x"}}, "device", "cuda:x"),
    ({"detector": {"image_size": 100}}, "image_size", "100"),
    ({"detector": {"model": "/no/such.pt"}}, "model", "/no/such.pt"),
    ({"detector": {"batch": 0}}, "batch", "0"),
]


@pytest.mark.parametrize(("data", "key", "value"), CONFIGS, ids=[c[1] for c in CONFIGS])
def test_bad_config_values_are_refused_at_load_naming_them(tmp_path, data, key, value):
    from eal.config import load_config

    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    with pytest.raises(eal.InputError) as err:
        load_config("quick", path)
    assert key in str(err.value) and value in str(err.value), str(err.value)


CLI = [
    (["run", "--preset", "huge"], "huge"),
    (["sweep", "--config", "/no/sweep.toml", "--out", "x"], "/no/sweep.toml"),
    (["report", "/no/folder"], "/no/folder"),
    (["sweep", "--config", SWEEP_CPU, "--out", "never", "--seeds", "9"], "[9]"),
    (["sweep", "--config", SWEEP_CPU, "--out", "never", "--only-houses", "1003"],
     "--only-houses must be some of the file's houses [1000, 1001, 1002], got [1003]"),
    (["diagnose", "/no/folder"], "/no/folder"),
    (["repeat", "/no/folder", "."], "/no/folder"),
    (["repeat", ".", ".", "--repetitions", "0"], "--repetitions"),
    (["diagnose", ".", "--confidences", "2"], "2.0"),
    (["pretrain", "--image-size", "100"], "100"),
    (["record", "--house", "-1", "--out", "never"], "house must be an int >= 0, got -1"),
    (["run", "--model", "yolov99z.yaml", "--out", "never"], "yolov99z.yaml"),
]


def test_hostile_files_are_input_errors(tmp_path, capsys):
    from eal.cli import main

    deep = tmp_path / "deep.json"
    deep.write_text("[" * 100_000 + "]" * 100_000)
    assert main(["run", "--config", str(deep), "--out", str(tmp_path / "r")]) == 2
    assert "nested too deeply" in capsys.readouterr().err
    axes = tmp_path / "axes.toml"
    axes.write_text('seeds = ["x"]\n')
    assert main(["sweep", "--config", str(axes), "--out", str(tmp_path / "s")]) == 2
    assert "seeds must be ints >= 0, got 'x'" in capsys.readouterr().err
    junk = tmp_path / "junk" / "run1"
    junk.mkdir(parents=True)
    (junk / "config.json").write_text('{"rounds": 2}')
    (junk / "metrics.json").write_text('{"rounds": [{}, {}, {}]}')
    assert main(["report", str(tmp_path / "junk")]) == 2
    assert "is not an eal run" in capsys.readouterr().err
    binary = tmp_path / "runs.csv"  # a report's table, as far as its name goes
    binary.write_bytes(bytes(range(256)) * 4)
    assert main(["report", str(binary)]) == 2
    assert "is not a runs.csv" in capsys.readouterr().err
    assert main(["repeat", str(binary), str(tmp_path / "junk")]) == 2
    assert "is not a runs.csv" in capsys.readouterr().err


@pytest.mark.parametrize(("argv", "value"), CLI, ids=[" ".join(a) for a, _ in CLI])
def test_cli_bad_input_prints_eal_error_and_exits_2(argv, value, capsys):
    from eal.cli import main

    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("eal: error:") and value in err, err


@pytest.mark.parametrize("argv", [["run", "--score", "magic"], ["run", "--agent", "magic"]])
def test_cli_refuses_an_unknown_score_or_agent_listing_the_choices(argv, capsys):
    from eal.cli import main

    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert ("invalid choice: 'magic'" in err and "discrepancy" in err) or "frontier" in err, err


@pytest.mark.parametrize("data", [
    [1, 2, 3],
    {"images": [{"id": 0}], "annotations": [{"image_id": 0, "bbox": "x", "category_id": 0}],
     "categories": [{"id": 0, "name": "a"}]},
    {"images": [{"id": 0}], "annotations": [{"image_id": 0}], "categories": []},
    [{"id": 0, "annotations": [{"result": [{"type": "rectanglelabels", "value": {"x": 1}}]}]}],
], ids=["tasks of ints", "bbox text", "no bbox", "rectangle without size"])
def test_malformed_review_corrections_are_input_errors(tmp_path, data):
    from eal.review import import_review

    path = tmp_path / "corrected.json"
    path.write_text(json.dumps(data))
    with pytest.raises(eal.InputError, match=r"corrected\.json"):
        import_review(path, [0], ["a", "b"], [(10, 10)])


SCALAR_FUZZ = r'''
import numpy as np
from hypothesis import HealthCheck, given, settings, strategies as st
import eal

SCALARS = st.one_of(
    st.integers(-(2**70), 2**70), st.floats(allow_nan=True, allow_infinity=True),
    st.booleans(), st.none(), st.text(max_size=3),
    st.integers(-(2**40), 2**40).map(np.int64), st.floats(-1e9, 1e9).map(np.float32),
)
LOOSE = settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck))
X = np.random.default_rng(0).random((12, 2))
Y = X[:, 0].copy()
L = eal.Lattice(np.ones((3, 3), bool), 8, 1)


def survives(fn, *args, **kwargs):
    try:
        fn(*args, **kwargs)
    except eal.EalError:
        pass


@LOOSE
@given(SCALARS, SCALARS)
def lattice(n_yaw, n_pitch):
    survives(eal.Lattice, np.ones((3, 3), bool), n_yaw, n_pitch)


@LOOSE
@given(SCALARS, SCALARS, SCALARS)
def plan(start, candidates, seed):
    survives(eal.plan, L, np.zeros(L.shape), np.zeros((3, 3), bool), start,
             candidates=candidates, seed=seed)


@LOOSE
@given(SCALARS, SCALARS, SCALARS, SCALARS, SCALARS)
def forest(n_trees, max_bins, bootstrap, threads, max_depth):
    survives(eal.Forest.fit, X, Y, n_trees=n_trees, max_bins=max_bins, bootstrap=bootstrap,
             threads=threads, max_depth=max_depth)


@LOOSE
@given(SCALARS, SCALARS, SCALARS)
def medoids(k, seed, max_iter):
    survives(eal.kmedoids, np.eye(4, dtype=np.float32), k, seed=seed, max_iter=max_iter)


@LOOSE
@given(SCALARS, SCALARS)
def pair(min_size, border):
    e4, e0 = np.zeros((0, 4)), np.zeros(0, np.int64)
    survives(eal.discrepancy, e4, e0, e4, e0, [0, 0, 9, 9], [0, 0, 9, 9], min_size=min_size,
             border=border)


for test in (lattice, plan, forest, medoids, pair):
    test()
print("survived")
'''


def test_scalar_fuzz_of_the_native_api_in_a_subprocess():
    """Any scalar in any scalar argument: a result or an eal.EalError, never another
    exception, and never an abort (the child would die of a signal) or a hang."""
    done = subprocess.run([sys.executable, "-c", SCALAR_FUZZ], capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0 and "survived" in done.stdout, done.stdout + done.stderr[-3000:]


def test_a_config_file_in_sections_reads_as_the_flat_one(tmp_path):
    from eal.config import apply_settings, load_config, settings_from_assignments

    sections = tmp_path / "run.toml"
    sections.write_text('seed = 2\n[budget]\nrounds = 2\nsteps = 30\nannotations = 4\n'
                        '[agent]\nname = "frontier"\nkappa = 2.0\n[env]\nhouse = 1003\n'
                        '[oracle]\nname = "ground-truth"\n[selection]\nscore = "count"\n'
                        '[detector]\nretrain_epochs = 3\n')
    flat = tmp_path / "flat.toml"
    flat.write_text('seed = 2\nrounds = 2\nsteps = 30\nannotations = 4\nagent = "frontier"\n'
                    'kappa = 2.0\nhouse = 1003\noracle = "ground-truth"\nscore = "count"\n'
                    '[detector]\nretrain_epochs = 3\n')
    assert load_config("quick", sections) == load_config("quick", flat)
    config = apply_settings(load_config("quick"), settings_from_assignments(
        ["agent.kappa=1.5", "budget.rounds=4", "env.name=house"]), "--set")
    assert (config.kappa, config.rounds, config.env) == (1.5, 4, "house")
    sections.write_text("[agent]\nspeed = 3\n")
    with pytest.raises(eal.InputError, match=r"unknown key\(s\) \['speed'\].*\[agent\].*kappa"):
        load_config("quick", sections)
    sections.write_text('rounds = 3\n[budget]\nrounds = 4\n')
    with pytest.raises(eal.InputError, match="'rounds' is set twice"):
        load_config("quick", sections)
    with pytest.raises(eal.InputError, match="the sections are"):
        settings_from_assignments(["weather.rain=1"])
