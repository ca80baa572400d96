"""The AI2-THOR path end to end without Unity: a test double of ``ai2thor`` (tests/fakes)
drives ThorEnv, the ProcTHOR suite, ``eal run --env thor`` and a sweep; beside it, a test that
starts a real controller where AI2-THOR and a ProcTHOR file are installed."""

from __future__ import annotations

import gzip
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import eal

FAKES = Path(__file__).parent / "fakes"


@pytest.fixture
def fake_thor(monkeypatch, tmp_path):
    """The fake ``ai2thor`` importable in this process (gone again afterwards), a fresh
    cache, and the fake's controller module."""
    def forget() -> None:
        for name in [m for m in sys.modules if m == "ai2thor" or m.startswith("ai2thor.")]:
            del sys.modules[name]

    monkeypatch.syspath_prepend(str(FAKES))
    monkeypatch.setenv("EAL_CACHE", str(tmp_path / "cache"))
    forget()
    import ai2thor.controller

    assert getattr(sys.modules["ai2thor"], "FAKE", False)
    ai2thor.controller.started.clear()
    yield ai2thor.controller
    forget()


def _houses(tmp_path: Path, n: int) -> Path:
    sys.path.insert(0, str(FAKES))
    try:
        from procthor_like import write_houses
    finally:
        sys.path.remove(str(FAKES))
    return write_houses(tmp_path / f"houses-{n}.jsonl.gz", n)


# ----------------------------------------------------------------- the environment


def test_thor_env_follows_the_lattice_and_labels_from_masks(fake_thor, tmp_path):
    from eal.envs.protocol import HORIZONS_DEG
    from eal.envs.thor import ThorEnv

    path = _houses(tmp_path, 2)
    names = ["Apple", "Book", "Bowl", "Mug", "Vase"]
    with ThorEnv(path, 1, class_names=names, image_size=96) as env:
        lat = env.lattice
        assert lat.n_yaw == 8 and lat.n_pitch == len(HORIZONS_DEG) == 4
        obs = env.reset(seed=3)
        assert obs.rgb.shape == (96, 96, 3) and obs.rgb.dtype == np.uint8
        assert env.reset(seed=3).state == obs.state  # seeded
        # Every move is the lattice's: the next state is computed there, then teleported to.
        state = obs.state
        for action in range(8):
            expected = lat.step(state, action)
            result = env.step(action)
            assert result.observation.state == env.state == expected
            assert result.info["legal"] == (expected != state)
            state = expected
        pose = env.pose(state)
        _i, _j, yaw, pitch = lat.state(state)
        assert pose["rotation"]["y"] == 45.0 * yaw and pose["horizon"] == HORIZONS_DEG[pitch]
        # Labels: visible pickupable objects of the listed classes, from instance masks.
        seen = 0
        for s in lat.reachable_states()[::97]:
            env.teleport(int(s))
            gt = env.ground_truth()
            assert set(gt.classes.tolist()) <= set(range(len(names)))
            assert np.all(gt.boxes[:, 2:] > gt.boxes[:, :2])
            seen += len(gt)
        assert seen > 0
        assert env.min_pixels == round(24 * 24 * (96 / 640) ** 2)
        assert env.object_classes().tolist() == [0, 1, 2, 3, 4]
        blocked = next(k for k in range(lat.n_states) if not lat.is_reachable(k))
        with pytest.raises(eal.InputError, match="not reachable"):
            env.teleport(blocked)
    assert all(c.stopped for c in fake_thor.started)


def test_thor_without_ai2thor_says_what_to_install(monkeypatch, tmp_path):
    from eal.envs.thor import ThorEnv

    monkeypatch.setitem(sys.modules, "ai2thor", None)  # import ai2thor raises ImportError
    monkeypatch.setitem(sys.modules, "ai2thor.controller", None)
    with pytest.raises(eal.EalError, match=r"pip install 'eal\[thor\]'"):
        ThorEnv(tmp_path / "houses.jsonl.gz", 0, class_names=["Apple"])


def test_a_controller_that_does_not_start_says_why(fake_thor, tmp_path, monkeypatch):
    from eal.envs.thor import ThorEnv

    def no_build(*args, **kwargs):
        raise RuntimeError("could not download the build")

    monkeypatch.setattr(fake_thor.Controller, "__init__", no_build)
    with pytest.raises(eal.EalError, match=r"did not start.*EAL_THOR_EXECUTABLE"):
        ThorEnv(_houses(tmp_path, 2), 0, class_names=["Apple"])


# ----------------------------------------------------------------- the suite


def test_the_suite_splits_the_file_as_the_paper(fake_thor, tmp_path):
    from eal.envs.procthor import ProcthorSuite

    suite = ProcthorSuite.open(_houses(tmp_path, 80))
    assert suite.pretraining == tuple(range(64)) and suite.adaptation == tuple(range(70, 80))
    assert suite.adaptation_line(0) == 70 and suite.adaptation_line(9) == 79
    with pytest.raises(eal.InputError, match="0 to 9"):
        suite.adaptation_line(10)
    small = ProcthorSuite.open(_houses(tmp_path, 3))
    assert small.pretraining == (0,) and small.adaptation == (1, 2)
    assert small.version != suite.version
    one = tmp_path / "one.jsonl"
    one.write_text(json.dumps({"rooms": []}) + "\n")
    with pytest.raises(eal.InputError, match=r"0 usable house.*at least 2"):
        ProcthorSuite.open(one)
    broken = tmp_path / "broken.jsonl.gz"
    broken.write_bytes(b"not gzip at all")
    with pytest.raises(eal.InputError, match="not a readable house file"):
        ProcthorSuite.open(broken)


def test_the_suite_keeps_the_papers_houses_only(fake_thor, tmp_path):
    """At least 2 rooms and 12 to 40 object types (children included); the split counts
    the usable houses only."""
    from eal.envs.procthor import ProcthorSuite, eligible, house_object_types

    path = _houses(tmp_path, 80)
    lines = gzip.open(path, "rt").read().splitlines()
    house = json.loads(lines[0])
    assert len(house_object_types(house)) == 13 and eligible(house)
    one_room = {**house, "rooms": house["rooms"][:1]}
    table = house["objects"][-1]
    few = {**house, "objects": [*house["objects"][:-1],
                                {**table, "children": table["children"][:5]}]}
    many = {**house, "objects": [*house["objects"],
                                 *({"id": f"Thing{k}|0|0"} for k in range(28))]}
    assert len(house_object_types(few)) == 11 and len(house_object_types(many)) == 41
    assert not any(eligible(h) for h in (one_room, few, many))
    assert eligible({**many, "objects": many["objects"][:-1]})  # 40: the bound is included
    # Unusable houses at both ends of the file are skipped: line 0 and the last two.
    for k, bad in ((0, one_room), (78, few), (79, many)):
        lines[k] = json.dumps(bad)
    edited = tmp_path / "edited.jsonl.gz"
    with gzip.open(edited, "wt") as fh:
        fh.write("\n".join(lines) + "\n")
    suite = ProcthorSuite.open(edited)
    assert suite.n_houses == 80 and suite.n_eligible == 77
    assert suite.pretraining == tuple(range(1, 65)) and suite.adaptation == tuple(range(68, 78))
    assert suite.houses([68])[68] == json.loads(lines[68])


def test_the_adaptation_houses_come_from_the_scan(fake_thor, tmp_path, monkeypatch):
    """They sit at the end of the file: opening one must not read the whole file again."""
    import eal.envs.procthor as procthor

    suite = procthor.ProcthorSuite.open(_houses(tmp_path, 80))
    expected = gzip.open(suite.path, "rt").read().splitlines()

    def no_second_pass(path, indices):
        assert max(indices) < 64, "an adaptation house was read from the file again"
        return {k: json.loads(expected[k]) for k in indices}

    monkeypatch.setattr(procthor, "load_houses", no_second_pass)
    houses = suite.houses([0, 63, *suite.adaptation])
    assert houses == {k: json.loads(expected[k]) for k in [0, 63, *suite.adaptation]}


def test_the_scan_is_kept_on_disk_per_file_version(fake_thor, tmp_path, monkeypatch):
    """Every line is parsed once per version of the file, not once per process: a sweep's
    runs each open the suite in a new process."""
    import eal.envs.procthor as procthor

    path = _houses(tmp_path, 12)
    first = procthor.ProcthorSuite.open(path)
    procthor._scan.cache_clear()  # as a new process would start

    def no_parse(path):
        raise AssertionError("the file was scanned again")

    monkeypatch.setattr(procthor, "_read_scan", no_parse)
    again = procthor.ProcthorSuite.open(path)
    assert again == first and again.version == first.version
    stat = path.stat()
    os.utime(path, ns=(stat.st_atime_ns, stat.st_mtime_ns + 10**9))  # an edited file
    with pytest.raises(AssertionError, match="scanned again"):
        procthor.ProcthorSuite.open(path)


def test_classes_are_pickupable_types_in_enough_houses(fake_thor, tmp_path):
    from eal.envs.procthor import ProcthorSuite

    path = _houses(tmp_path, 3)
    lines = gzip.open(path, "rt").read().splitlines()
    house = json.loads(lines[2])
    house["objects"].append({"id": "Pen|x|0", "position": {"x": 1.0, "y": 0.5, "z": 1.0}})
    lines[2] = json.dumps(house)
    with gzip.open(path, "wt") as fh:
        fh.write("\n".join(lines) + "\n")
    names = ProcthorSuite.open(path).class_names()
    # Pen is pickupable but in 1 of 3 houses; Table is in all but not pickupable.
    assert names == ["Apple", "Book", "Bowl", "Mug", "Vase"]
    started = len(fake_thor.started)
    assert ProcthorSuite.open(path).class_names() == names  # cached: AI2-THOR not started
    assert len(fake_thor.started) == started


def test_the_held_out_set_is_static_and_labelled(fake_thor, tmp_path):
    from eal.envs.procthor import ProcthorSuite

    suite = ProcthorSuite.open(_houses(tmp_path, 3))
    names = suite.class_names()
    a = suite.eval_set(1, 6, 64, names)
    b = suite.eval_set(1, 6, 64, names)  # from the cache
    np.testing.assert_array_equal(a.frames, b.frames)
    assert a.frames.shape == (6, 64, 64, 3)
    # Queries cycle through the house's classes: the first frames show each queried class.
    for k, gt in enumerate(a.labels[:5]):
        assert k in gt.classes.tolist()
    other = suite.eval_set(0, 6, 64, names)
    assert not np.array_equal(other.frames, a.frames)


# ----------------------------------------------------------------- eal run and sweep

RUN_TOML = """\
rounds = 2
steps = 10
annotations = 3
eval_frames = 4
forest_trees = 10
candidates = 5
[detector]
model = "yolov5nu.yaml"
image_size = 64
pretrain_houses = 1
pretrain_frames = 6
pretrain_epochs = 1
retrain_epochs = 1
batch = 4
device = "cpu"
"""


def _eal(args: list[str], tmp_path: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "EAL_CACHE": str(tmp_path / "cache"), "OMP_NUM_THREADS": "1",
           "PYTHONPATH": os.pathsep.join([str(FAKES), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run([sys.executable, "-m", "eal.cli", *args], env=env, text=True,
                          capture_output=True, timeout=600)


@pytest.mark.slow
def test_eal_run_env_thor_end_to_end_and_resume(tmp_path):
    houses = _houses(tmp_path, 3)
    (tmp_path / "run.toml").write_text(RUN_TOML)
    out = tmp_path / "run"
    done = _eal(["run", "--procthor-houses", str(houses), "--config",
                 str(tmp_path / "run.toml"), "--out", str(out)], tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]
    metrics = json.loads((out / "metrics.json").read_text())["rounds"]
    assert [m["round"] for m in metrics] == [0, 1, 2]
    assert metrics[2]["annotated_frames"] == 6
    config = json.loads((out / "config.json").read_text())
    assert config["env"] == "thor" and config["suite"] == "procthor-suite-v2"
    assert config["house"] == 0  # the thor preset's first adaptation house
    assert config["initial_detector"]["source"] == "pretrained"
    assert (out / "plots" / "house_map.png").exists()
    # Interrupted after round 1 and resumed: the same result as the uninterrupted run.
    cut = tmp_path / "cut"
    (tmp_path / "one.toml").write_text(RUN_TOML.replace("rounds = 2", "rounds = 1"))
    # --houses, the option's old name, still works and says it is deprecated.
    old_name = _eal(["run", "--houses", str(houses), "--config", str(tmp_path / "run.toml"),
                     "--out", str(cut)], tmp_path)
    assert old_name.returncode == 0, old_name.stderr[-3000:]
    assert "--houses is deprecated; it is --procthor-houses now" in old_name.stderr
    for late in ("state/round_02.json", "metrics.json"):
        (cut / late).unlink()
    resumed = _eal(["run", "--resume", str(cut)], tmp_path)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    again = json.loads((cut / "metrics.json").read_text())["rounds"]
    assert [m["map50"] for m in again] == [m["map50"] for m in metrics]
    assert json.loads((cut / "trajectory.json").read_text()) == \
        json.loads((out / "trajectory.json").read_text())


@pytest.mark.slow
def test_a_sweep_runs_thor_houses(tmp_path):
    houses = _houses(tmp_path, 3)
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(f'env = "thor"\ndata = "{houses}"\nhouses = [0, 1]\n'
                     f'scores = ["random"]\n' + RUN_TOML.replace("rounds = 2", "rounds = 1"))
    done = _eal(["sweep", "--config", str(sweep), "--out", str(tmp_path / "sw"),
                 "--workers", "1"], tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]
    runs = sorted((tmp_path / "sw").glob("*/metrics.json"))
    assert len(runs) == 2
    assert {json.loads(r.parent.joinpath("config.json").read_text())["house"]
            for r in runs} == {0, 1}
    # The report pools them as any runs (one seed: a single-run warning, still a report).
    from eal.experiments.report import make_report

    report = make_report(tmp_path / "sw", tmp_path / "report", repetitions=200).read_text()
    assert "2 finished runs" in report and "random / adaptive" in report


def test_thor_input_errors_are_clear(tmp_path, capsys):
    from eal.cli import main

    assert main(["run", "--env", "thor"]) == 2
    assert "no ProcTHOR houses file" in capsys.readouterr().err
    sweep_file = Path(__file__).resolve().parents[1] / "configs" / "sweep-cpu.toml"
    for command in (["run"], ["sweep", "--config", str(sweep_file), "--out",
                              str(tmp_path / "never")]):
        for option in ("--procthor-houses", "--houses"):
            args = [*command, option, str(tmp_path / "none.jsonl.gz")]
            assert main(args) == 2, args
            err = capsys.readouterr().err
            assert "does not exist" in err, args
            assert ("deprecated" in err) == (option == "--houses"), args
    assert not (tmp_path / "never").exists()
    (tmp_path / "d").mkdir()
    assert main(["run", "--env", "thor", "--data", str(tmp_path / "d")]) == 2
    assert "is not a file" in capsys.readouterr().err
    assert main(["run", "--env", "replay", "--procthor-houses", str(tmp_path / "d")]) == 2
    assert "for --env thor" in capsys.readouterr().err


# ----------------------------------------------------------------- the real AI2-THOR


@pytest.mark.needs_hardware("AI2-THOR's Unity build and a ProcTHOR file (EAL_PROCTHOR_FILE)")
def test_a_real_controller_walks_a_procthor_house(tmp_path, monkeypatch):
    ai2thor = pytest.importorskip("ai2thor")
    if getattr(ai2thor, "FAKE", False):
        pytest.skip("the fake ai2thor is on the path")
    path = os.environ.get("EAL_PROCTHOR_FILE")
    if not path:
        pytest.skip("EAL_PROCTHOR_FILE names no ProcTHOR file")
    from eal.envs.procthor import ProcthorSuite

    monkeypatch.setenv("EAL_CACHE", str(tmp_path / "cache"))
    suite = ProcthorSuite.open(path)
    names = suite.class_names()
    with suite.env(suite.adaptation_line(0), image_size=640, class_names=names) as env:
        obs = env.reset(seed=0)
        assert obs.rgb.shape == (640, 640, 3)
        for action in range(8):
            assert env.step(action).observation.state == env.state
        env.ground_truth()
