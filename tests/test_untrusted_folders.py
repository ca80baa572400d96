"""Folders eal owns are a jail: no symbolic link inside a run or sweep folder makes eal write,
truncate or delete anything outside it; paths written into YAML survive any character."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import eal
from eal.envs.protocol import GroundTruth
from eal.frames import FrameStore
from eal.run_dir import LOCK_NAME, RunLock


@pytest.fixture
def outside(tmp_path):
    """A folder outside every run folder, with a file whose bytes must not change."""
    folder = tmp_path / "outside"
    folder.mkdir()
    (folder / "precious.txt").write_text("keep me")
    (folder / "frame_000000_0.npy").write_text("not eal's")
    return folder


def _untouched(folder: Path) -> None:
    assert (folder / "precious.txt").read_text() == "keep me"
    assert (folder / "frame_000000_0.npy").read_text() == "not eal's"
    assert sorted(p.name for p in folder.iterdir()) == ["frame_000000_0.npy", "precious.txt"]


def test_a_run_folder_that_is_a_link_is_refused(tmp_path, outside):
    """A sweep's --out holding a link named like one of its runs: the run would empty it."""
    link = tmp_path / "sweep" / "yolov5nu-discrepancy-adaptive-h1000-s0-abc"
    link.parent.mkdir()
    link.symlink_to(outside, target_is_directory=True)
    with pytest.raises(eal.InputError, match="symbolic link"), RunLock(link) as folder:
        folder.clear()
    _untouched(outside)


def test_eal_run_into_a_link_exits_2_and_touches_nothing(tmp_path, outside, capsys):
    from eal.cli import main

    link = tmp_path / "run"
    link.symlink_to(outside, target_is_directory=True)
    assert main(["run", "--out", str(link), "--overwrite"]) == 2
    assert "symbolic link" in capsys.readouterr().err
    _untouched(outside)


def test_a_lock_that_is_a_link_is_never_truncated(tmp_path, outside):
    run = tmp_path / "run"
    run.mkdir()
    (run / LOCK_NAME).symlink_to(outside / "precious.txt")
    with pytest.raises(eal.InputError, match="link is refused"), RunLock(run):
        pass
    _untouched(outside)


def test_the_lock_is_a_plain_file_held_by_its_run(tmp_path):
    run = tmp_path / "run"
    with RunLock(run):
        assert (run / LOCK_NAME).read_text().startswith("pid ")
        with pytest.raises(eal.InputError, match="in use"), RunLock(run):
            pass
        assert (run / LOCK_NAME).read_text().startswith("pid ")  # not emptied by the refusal


def test_a_frames_folder_that_is_a_link_is_refused(tmp_path, outside):
    run = tmp_path / "run"
    run.mkdir()
    (run / "frames").symlink_to(outside, target_is_directory=True)
    with pytest.raises(eal.InputError, match="symbolic link"):
        FrameStore(run / "frames")
    _untouched(outside)


def test_clearing_a_run_folder_removes_links_not_their_targets(tmp_path, outside):
    run = tmp_path / "run"
    run.mkdir()
    (run / "old-frames").symlink_to(outside, target_is_directory=True)
    (run / "old-file").symlink_to(outside / "precious.txt")
    with RunLock(run) as folder:
        folder.clear()
        assert folder.leftovers() == []
    _untouched(outside)


NAMES = ["x #2", "a: b", "quote ' and \"", "sp ace", "ünï-čødé", "#start"]


@pytest.mark.parametrize("name", NAMES)
def test_data_yaml_keeps_every_character_of_the_path(tmp_path, name):
    import yaml

    from eal.detector import write_yolo_dataset

    root = tmp_path / name
    data = write_yolo_dataset(root, [np.zeros((8, 8, 3), np.uint8)],
                              [GroundTruth(np.zeros((0, 4), np.float32),
                                           np.zeros(0, np.int64))], ["a"])
    loaded = yaml.safe_load(data.read_text())
    assert loaded["path"] == str(root.resolve())
    assert loaded["names"] == {0: "a"}


@pytest.mark.slow
def test_a_retrain_in_a_folder_with_a_hash_uses_its_own_images(tmp_path, monkeypatch):
    """``--out "runs/x #2"``: the retrain reads x #2's images, not its sibling x's."""
    pytest.importorskip("ultralytics")
    from eal.detector import Detector, DetectorConfig, write_yolo_dataset

    monkeypatch.setenv("EAL_CACHE", str(tmp_path / "cache"))
    (tmp_path / "x" / "images").mkdir(parents=True)  # the sibling YAML would have picked: empty
    det = Detector(DetectorConfig(image_size=64, pretrain_epochs=0, retrain_epochs=1, batch=2),
                   ["a", "b"], tmp_path / "work")
    det.pretrain(lambda root: pytest.fail("no pretraining data"))
    frames = [np.full((64, 64, 3), 90, np.uint8)] * 2
    truths = [GroundTruth(np.array([[4, 4, 40, 40]], np.float32), np.array([1]))] * 2
    data = write_yolo_dataset(tmp_path / "x #2: 'ü'", frames, truths, ["a", "b"])
    assert det.retrain(data, "r").is_file()


def test_files_eal_writes_are_whole_and_as_readable_as_open_makes_them(tmp_path):
    """A result file (a report's CSV, a run's config) replaces the old one whole and gets the
    permissions ``open()`` would give it, not the owner-only mode of its temporary file."""
    import os

    from eal.files import atomic_write_bytes, write_json

    umask = os.umask(0o022)
    os.umask(umask)
    target = tmp_path / "report" / "metrics.json"
    write_json(target, {"map50": 0.5})
    atomic_write_bytes(target, b'{"map50": 0.6}')
    assert target.read_bytes() == b'{"map50": 0.6}'
    assert (target.stat().st_mode & 0o777) == 0o666 & ~umask
    assert [p.name for p in target.parent.iterdir()] == ["metrics.json"]
