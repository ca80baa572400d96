"""Untrusted inputs that used to give silently wrong results or tracebacks: results files
with impossible metrics, names that a spreadsheet or a Markdown viewer would run, one
execution compared with itself, a house the detector was pretrained on, a closed Gymnasium
environment, native kernels given sizes that pass no bound."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

import eal
from eal.experiments.report import make_report
from eal.experiments.runs import find_runs


def _run(root, name, score="random", house=1000, seed=0, final=0.5, model="yolov5nu.yaml"):
    d = root / name
    d.mkdir(parents=True)
    (d / "config.json").write_text(json.dumps(
        {"score": score, "agent": "adaptive", "house": house, "seed": seed, "rounds": 1,
         "detector": {"model": model}}))
    rounds = [{"round": k, "map50": final * k, "object_annotations": 3 * k,
               "class_entropy_bits": 1.0, "f1_annot": 0.5 if k else None} for k in range(2)]
    (d / "metrics.json").write_text(json.dumps({"rounds": rounds}))
    return d


@pytest.mark.parametrize(("metric", "value"), [
    ("map50", 1e308), ("map50", -0.1), ("map50", 1.5), ("object_annotations", -3),
    ("class_entropy_bits", "abc"), ("f1_annot", [1]), ("map50", True)])
def test_impossible_metrics_in_a_run_folder_are_refused(tmp_path, metric, value):
    d = _run(tmp_path, "r")
    data = json.loads((d / "metrics.json").read_text())
    data["rounds"][1][metric] = value
    (d / "metrics.json").write_text(json.dumps(data))
    with pytest.raises(eal.InputError, match=f"round 1.*{metric}|{metric}.*round 1"):
        find_runs(tmp_path)


@pytest.mark.parametrize("value", ["inf", "-inf", "1e308", "-1"])
def test_impossible_metrics_in_a_runs_table_are_refused_with_the_line(tmp_path, value):
    for seed in (0, 1):
        _run(tmp_path / "runs", f"s{seed}", seed=seed)
    table = make_report(tmp_path / "runs", tmp_path / "rep", repetitions=50).parent / "runs.csv"
    rows = list(csv.DictReader(table.open()))
    rows[2]["map50"] = value
    with table.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    with pytest.raises(eal.InputError, match="line 4"):
        find_runs(table)


def test_names_are_neutralised_in_csv_and_escaped_in_markdown(tmp_path):
    for seed in (0, 1):
        _run(tmp_path / "runs", f"s{seed}", seed=seed, model="=HYPERLINK(\"x\")|<script>")
    report = make_report(tmp_path / "runs", tmp_path / "rep", repetitions=50)
    text = report.read_text()
    assert "<script>" not in text and "&lt;script&gt;" in text and "\\|" in text
    for name in ("runs.csv", "table1.csv", "map50_by_round.csv"):
        for row in csv.DictReader((report.parent / name).open()):
            assert not row["model"].startswith(("=", "+", "-", "@")), name
    # Read back, the names are what the runs said.
    assert {r.model for r in find_runs(report.parent / "runs.csv")} == {
        "=HYPERLINK(\"x\")|<script>"}


def test_one_execution_is_not_compared_with_itself(tmp_path):
    from eal.experiments.repeat import make_repeat_report

    _run(tmp_path / "a", "s0")
    with pytest.raises(eal.InputError, match="not one twice"):
        make_repeat_report(tmp_path / "a", tmp_path / "a")
    table = make_report(tmp_path / "a", tmp_path / "rep", repetitions=50).parent / "runs.csv"
    with pytest.raises(eal.InputError, match="not one twice"):
        make_repeat_report(tmp_path / "a", table)


@pytest.mark.parametrize(("house", "message"), [
    (5, "pretraining house"), (123456789, "not a house of the suite")])
def test_a_house_outside_the_adaptation_houses_is_refused(tmp_path, house, message, capsys):
    from eal.cli import main

    assert main(["run", "--house", str(house), "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert message in err and "1000-1009" in err and "any_house" in err
    assert not (tmp_path / "run").exists()
    from eal.backends import get_backend
    from eal.config import load_config

    config = load_config("quick", overrides={"house": house, "any_house": True})
    get_backend("house").check(config)  # asked for explicitly: allowed


def test_a_closed_gym_env_and_bool_actions_are_input_errors():
    pytest.importorskip("gymnasium")
    pytest.importorskip("mujoco")
    from eal.envs.gym import HouseGymEnv

    env = HouseGymEnv(image_size=64)
    env.reset(seed=0)
    for action in (True, np.bool_(False)):
        with pytest.raises(eal.InputError, match="action"):
            env.step(action)
    env.step(1)
    env.close()
    env.close()  # twice is fine
    with pytest.raises(eal.InputError, match="after close"):
        env.step(1)
    with pytest.raises(eal.InputError, match="after close"):
        env.reset()


@pytest.mark.parametrize("size", [(float("nan"), 640.0), (float("inf"), 640.0),
                                  (-640.0, 640.0), (640.0, 0.0)])
def test_discrepancy_batch_refuses_a_frame_size_that_bounds_nothing(size):
    boxes = np.array([[10.0, 10.0, 50.0, 50.0]])
    with pytest.raises(eal.InputError, match="frame_size"):
        eal.discrepancy_batch(boxes, [0], [0, 1, 1], [[0, 1]], [[0, 0, 700, 640]],
                              [[0, 0, 640, 640]], frame_size=size)


def test_predict_grid_refuses_more_axes_than_numpy_holds():
    rng = np.random.default_rng(0)
    forest = eal.Forest.fit(rng.normal(size=(20, 2)), rng.normal(size=20), n_trees=2, seed=0)
    with pytest.raises(eal.InputError, match="at most 32 axes"):
        forest.predict_grid([1] * 65, [0, 1], [np.zeros(1), np.zeros(1)])


@pytest.mark.parametrize("argv", [
    ["report", "RUNS", "--out", "FILE"], ["repeat", "RUNS", "RUNS", "--out", "FILE"],
    ["sweep", "--config", "SWEEP", "--out", "FILE"], ["pretrain", "--out", "FILE"],
    ["record", "--out", "FILE"], ["run", "--out", "FILE"], ["diagnose", "RUNS", "--out", "FILE"],
    ["report", "RUNS", "--seed", "-1"], ["repeat", "RUNS", "RUNS", "--seed", "-1"],
    ["sweep", "--config", "SWEEP", "--out", "DIR", "--workers", "10000000000"],
    ["sweep", "--config", "SWEEP", "--out", "DIR", "--workers", "0"],
])
def test_bad_arguments_exit_2_before_any_work(tmp_path, argv, capsys):
    from eal.cli import main

    afile = tmp_path / "afile"
    afile.write_text("not a folder")
    sweep = tmp_path / "sweep.toml"
    sweep.write_text('scores = ["random"]\n')
    _run(tmp_path / "runs", "s0")
    names = {"FILE": str(afile), "RUNS": str(tmp_path / "runs"), "SWEEP": str(sweep),
             "DIR": str(tmp_path / "new")}
    with pytest.raises(SystemExit) as stop:
        main([names.get(a, a) for a in argv])
    assert stop.value.code == 2
    assert "a file, not a folder" in capsys.readouterr().err or "seed" in str(argv) \
        or "workers" in str(argv)
    assert afile.read_text() == "not a folder" and not (tmp_path / "new").exists()


def test_a_sweep_axis_listing_a_value_twice_is_refused(tmp_path):
    from eal.experiments.sweep import load_sweep

    path = tmp_path / "s.toml"
    path.write_text("seeds = [0, 0]\n")
    with pytest.raises(eal.InputError, match="seeds lists 0 more than once"):
        load_sweep(path)


@pytest.mark.parametrize("junk", ["directory", "not utf-8", "rounds not dicts", "fifo",
                                  "dev zero", "deep", "map50 text"])
def test_junk_metrics_files_are_input_errors(tmp_path, junk):
    import os

    d = _run(tmp_path, "r")
    metrics = d / "metrics.json"
    metrics.unlink()
    if junk == "directory":
        metrics.mkdir()
    elif junk == "not utf-8":
        metrics.write_bytes(b"\xff\xfe{}")
    elif junk == "rounds not dicts":
        metrics.write_text(json.dumps({"rounds": [1, 2]}))
    elif junk == "fifo":
        os.mkfifo(metrics)  # reading it would wait for a writer forever
    elif junk == "dev zero":
        metrics.symlink_to("/dev/zero")  # reading it would never end
    elif junk == "deep":
        metrics.write_text("[" * 200_000 + "]" * 200_000)
    else:
        metrics.write_text(json.dumps({"rounds": [{"map50": "x"}, {"map50": "y"}]}))
    with pytest.raises(eal.InputError):
        find_runs(tmp_path)


def test_junk_run_files_are_input_errors_in_diagnose(tmp_path):
    pytest.importorskip("mujoco")
    from eal.experiments.diagnose import diagnose

    d = _run(tmp_path / "runs", "r")
    (d / "trajectory.json").write_text(json.dumps({"states": "not a list of states"}))
    (d / "selections").mkdir()
    (d / "selections" / "round_01.json").write_text(json.dumps({"selected": [{"nope": 1}]}))
    with pytest.raises(eal.InputError, match="diagnose"):
        diagnose(tmp_path / "runs", progress=lambda line: None)


@pytest.fixture(scope="module")
def replay_dataset(tmp_path_factory):
    pytest.importorskip("mujoco")
    from eal.envs.replay import record_house_dataset

    root = tmp_path_factory.mktemp("replay") / "ds"
    record_house_dataset(root, trajectories=2, steps=4, heldout=2, pretrain=0, image_size=64,
                         progress=False)
    return root


def _edited_copy(src, dst, edit):
    import shutil

    shutil.copytree(src, dst)
    edit(dst)
    return dst


@pytest.mark.parametrize(("case", "message"), [
    ("lattice text", "lattice must be a table"),
    ("cell infinite", "cell_m"),
    ("cell tiny", "cell_m"),
    ("class a list", "unknown class"),
    ("class a dict", "unknown class"),
    ("deep json", "nested too deeply"),
    ("pose far", "within 10000 m"),
    ("height a list", "height"),
    ("huge camera", "outside 16 to 16384"),
])
def test_bad_replay_datasets_are_refused_with_the_problem(tmp_path, replay_dataset, case,
                                                          message):
    from eal.envs.replay import load_replay

    def edit(root):
        meta_path = root / "dataset.json"
        meta = json.loads(meta_path.read_text())
        trajectory_path = root / meta["trajectories"][0]
        trajectory = json.loads(trajectory_path.read_text())
        heldout_path = root / meta.get("heldout", "heldout.json")
        heldout = json.loads(heldout_path.read_text())
        if case == "lattice text":
            meta["lattice"] = "abc"
        elif case == "cell infinite":
            meta["lattice"]["cell_m"] = float("inf")
        elif case == "cell tiny":
            meta["lattice"]["cell_m"] = 1e-300
        elif case.startswith("class a"):
            label = {"class": ["apple"] if case.endswith("list") else {"a": 1},
                     "box": [1, 1, 10, 10]}
            heldout["labels"][0] = [label]
        elif case == "deep json":
            trajectory_path.write_text("[" * 200_000 + "]" * 200_000)
        elif case == "pose far":
            trajectory["poses"][1]["x"] = 1e308
        elif case == "height a list":
            trajectory["poses"][1]["height"] = ["stand"]
        else:
            meta["camera"] = {"width": 60000, "height": 60000}
        meta_path.write_text(json.dumps(meta).replace("Infinity", "1e999"))
        if case != "deep json":
            trajectory_path.write_text(json.dumps(trajectory))
        heldout_path.write_text(json.dumps(heldout))

    root = _edited_copy(replay_dataset, tmp_path / "ds", edit)
    with pytest.raises(eal.InputError, match=message):
        load_replay(root)


def test_a_frame_whose_header_claims_a_huge_image_is_not_decoded(tmp_path, replay_dataset):
    from eal.envs.replay import load_replay

    dataset = load_replay(replay_dataset)
    frame = dataset.heldout.frames[0]
    fake = tmp_path / "huge.png"
    data = bytearray(frame.read_bytes())
    data[16:24] = (60000).to_bytes(4, "big") + (60000).to_bytes(4, "big")
    fake.write_bytes(bytes(data))
    with pytest.raises(eal.InputError, match="not a 64x64"):
        dataset.read_frame(fake)


@pytest.mark.parametrize(("line", "message"), [
    ("[" * 200_000 + "]" * 200_000, "nested too deeply|not a house"),
    (json.dumps({"rooms": 3, "objects": []}), "rooms is not a list"),
    (json.dumps({"rooms": [], "objects": 5}), "objects is not a list"),
    (json.dumps({"rooms": [], "objects": [{"id": "Mug|1", "children": 7}]}), "children"),
])
def test_bad_procthor_lines_are_input_errors(tmp_path, line, message):
    from eal.envs.procthor import ProcthorSuite

    path = tmp_path / "houses.jsonl"
    path.write_text(json.dumps({"rooms": [], "objects": []}) + "\n" + line + "\n")
    with pytest.raises(eal.InputError, match=message):
        ProcthorSuite.open(path)


def test_a_house_line_too_long_is_refused_without_reading_it_whole(tmp_path, monkeypatch):
    import gzip

    import eal.envs.thor as thor
    from eal.envs.procthor import ProcthorSuite

    monkeypatch.setattr(thor, "MAX_HOUSE_LINE", 1000)  # the real cap is 64 M characters
    path = tmp_path / "houses.jsonl.gz"
    with gzip.open(path, "wt") as fh:
        fh.write(json.dumps({"rooms": [], "objects": []}) + "\n")
        fh.write(" " * 5000 + "\n")
    with pytest.raises(eal.InputError, match=r"line 1 .* longer than 1000"):
        ProcthorSuite.open(path)


def _set(run_dir, **settings):
    path = run_dir / "config.json"
    path.write_text(json.dumps({**json.loads(path.read_text()), **settings}))


def test_runs_of_one_method_with_other_settings_are_not_pooled(tmp_path):
    from eal.experiments.repeat import make_repeat_report

    for seed in (0, 1):
        _run(tmp_path / "paper", f"s{seed}", seed=seed)
        d = _run(tmp_path / "recipe", f"s{seed}", seed=seed, final=0.7)
        _set(d, detector={"model": "yolov5nu.yaml", "retrain_interpolation": 0.35})
    with pytest.raises(eal.InputError, match="different settings"):
        make_report([tmp_path / "paper", tmp_path / "recipe"], tmp_path / "rep",
                    repetitions=50)
    with pytest.raises(eal.InputError, match="different settings"):
        make_repeat_report(tmp_path / "paper", tmp_path / "recipe", tmp_path / "rr",
                           repetitions=50)
    # Through a runs.csv the settings travel too.
    table = make_report(tmp_path / "recipe", tmp_path / "rep2", repetitions=50).parent
    with pytest.raises(eal.InputError, match="different settings"):
        make_report([tmp_path / "paper", table / "runs.csv"], tmp_path / "rep3",
                    repetitions=50)


def test_runs_of_different_round_counts_are_refused_unless_aligned(tmp_path):
    from eal.cli import main

    for seed in (0, 1):
        _run(tmp_path / "runs", f"s{seed}", seed=seed)
        # Another method (its own settings may differ) with one round more.
        longer = _run(tmp_path / "runs", f"long{seed}", score="entropy", seed=seed)
        _set(longer, rounds=2)
        metrics = json.loads((longer / "metrics.json").read_text())
        metrics["rounds"].append({**metrics["rounds"][-1], "round": 2})
        (longer / "metrics.json").write_text(json.dumps(metrics))
    with pytest.raises(eal.InputError, match=r"different round counts.*align-rounds"):
        make_report(tmp_path / "runs", tmp_path / "rep", repetitions=50)
    assert main(["report", str(tmp_path / "runs"), "--out", str(tmp_path / "rep2"),
                 "--repetitions", "50", "--align-rounds"]) == 0
    assert "**Rounds aligned:** the runs have 1, 2 rounds" in (
        tmp_path / "rep2" / "report.md").read_text()


def test_comparisons_missing_a_house_are_named(tmp_path):
    for seed in (0, 1):
        _run(tmp_path / "runs", f"r{seed}", score="random", house=1000, seed=seed)
        _run(tmp_path / "runs", f"d{seed}", score="discrepancy", house=1001, seed=seed)
    text = make_report(tmp_path / "runs", tmp_path / "rep", repetitions=50).read_text()
    assert "**Houses not compared:**" in text and "[1000, 1001]" in text


def test_lattice_step_refuses_bools_and_overflows_as_input_errors():
    lattice = eal.Lattice(np.ones((3, 3), bool), n_yaw=8, n_pitch=4)
    start = lattice.index((1, 1, 0, 1))
    assert lattice.step(start, 0) != start
    for bad in (True, np.bool_(True), 2**70, "0", 1.5):
        with pytest.raises(eal.InputError) as err:
            lattice.step(start, bad)
        assert err.value.argument == "action"
    for bad in (True, 2**70):
        with pytest.raises(eal.InputError) as err:
            lattice.step(bad, 0)
        assert err.value.argument == "state"


def test_native_input_errors_name_their_argument():
    with pytest.raises(eal.InputError) as err:
        eal.discrepancy_batch(np.zeros((1, 4)), [0], [0, 1, 1], [[0, 1]], [[0, 0, 9, 9]],
                              [[0, 0, 9, 9]], frame_size=(float("nan"), 1.0))
    assert err.value.argument == "frame_size"
    with pytest.raises(eal.InputError) as err:
        eal.discrepancy_batch(np.zeros((1, 3)), [0], [0, 1], [], np.zeros((0, 4)),
                              np.zeros((0, 4)))
    assert err.value.argument == "boxes"
    assert eal.InputError("plain").argument is None and str(eal.InputError("m", "x")) == "m"


def test_kernels_read_a_private_copy_of_their_inputs():
    """The arrays a kernel reads without the GIL are copies: a caller's array (here one
    that numpy marks read-only, and a strided view) is read, never kept or written."""
    reachable = np.ones((6, 6), bool)
    lattice = eal.Lattice(reachable, n_yaw=8, n_pitch=4)
    ucb = np.random.default_rng(0).random((6, 6, 8, 4))
    frozen = ucb.copy()
    frozen.setflags(write=False)
    visited = np.zeros((12, 12), bool)[::2, ::2]  # a strided view
    a = eal.plan(lattice, frozen, visited, start=(0, 0, 0, 1), candidates=5, seed=0)
    b = eal.plan(lattice, ucb, np.zeros((6, 6), bool), start=(0, 0, 0, 1), candidates=5,
                 seed=0)
    assert a.destination == b.destination and a.actions == b.actions
    np.testing.assert_array_equal(frozen, ucb)


@pytest.mark.parametrize("content", [b"not json", b"[1, 2]", b"\xff\xfe"])
def test_a_damaged_started_config_refuses_the_resume_with_why(tmp_path, content):
    from eal.config import load_config
    from eal.run import check_same_config
    from eal.run_dir import RunDir

    path = RunDir(tmp_path).started_config_file
    path.parent.mkdir(parents=True)
    path.write_bytes(content)
    with pytest.raises(eal.InputError, match="started with"):
        check_same_config(tmp_path, load_config("quick"))


def test_set_reads_any_setting_and_names_unknown_keys(capsys):
    from eal.config import apply_settings, load_config, settings_from_assignments

    table = settings_from_assignments(["rounds=5", "detector.retrain_interpolation=0.35",
                                       "retrain_epochs=7", "detector.model=yolov5su.yaml",
                                       "review=false", "score=random"])
    assert table == {"rounds": 5, "score": "random", "review": False,
                     "detector": {"retrain_interpolation": 0.35, "retrain_epochs": 7,
                                  "model": "yolov5su.yaml"}}
    config = apply_settings(load_config("quick"), table, "--set")
    assert config.rounds == 5 and config.detector.retrain_interpolation == 0.35
    with pytest.raises(eal.InputError, match=r"unknown key\(s\) \['roundz'\].*known"):
        apply_settings(load_config("quick"), settings_from_assignments(["roundz=5"]), "--set")
    with pytest.raises(eal.InputError, match="KEY=VALUE"):
        settings_from_assignments(["rounds"])
    with pytest.raises(eal.InputError, match="must be int"):
        apply_settings(load_config("quick"), settings_from_assignments(["rounds=abc"]),
                       "--set")
    from eal.cli import main

    assert main(["run", "--set", "roundz=1", "--out", "never"]) == 2
    assert "roundz" in capsys.readouterr().err
