"""Weights files cannot run code: every way eal reads a detector (``--model``, the cached
initial weights, a run's round weights on resume, a pretraining's resume checkpoint) refuses
crafted pickles without unpickling them, and refuses architectures that ultralytics would
evaluate or call as code."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

import eal
from eal.detector import Detector, DetectorConfig, write_yolo_dataset
from eal.envs.protocol import GroundTruth

torch = pytest.importorskip("torch")
pytest.importorskip("ultralytics")
pytest.importorskip("safetensors")

from eal.detector import architecture as A  # noqa: E402
from eal.detector import weights as W  # noqa: E402

SHIPPED = Path(eal.__file__).parent / "weights" / "quick-yolov5nu-320.safetensors"


def _evil_architecture(marker: Path) -> dict:
    arch = A.package_architecture("yolov5nu.yaml")
    arch["activation"] = f"__import__('os').system('touch {marker}') or nn.SiLU()"
    return arch


class _CallsDetectionModel:
    """Pickles as ``DetectionModel(cfg)`` with a cfg whose activation ultralytics evaluates:
    a file of network layers only, that still runs code."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        from ultralytics.nn.tasks import DetectionModel

        return DetectionModel, (_evil_architecture(self.marker),)


class _CallsAutoBackend:
    """Pickles as ``AutoBackend(second_file)``: a network module that loads another file
    with full unpickling."""

    def __init__(self, second: Path) -> None:
        self.second = second

    def __reduce__(self):
        from ultralytics.nn.autobackend import AutoBackend

        return AutoBackend, (str(self.second),)


class _RunsSystem:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


class _CallsConv:
    """``__reduce__`` of a plain torch layer: a constructor call with the file's arguments."""

    def __reduce__(self):
        return torch.nn.Conv2d, (3, 4, 3)


@pytest.fixture
def crafted(tmp_path):
    """Crafted files (name -> path) and the marker any of them would create."""
    marker = tmp_path / "ran"
    second = tmp_path / "second.pt"
    torch.save({"model": _RunsSystem(marker)}, second)
    files = {}
    for name, payload in {
        "detection-model": {"model": _CallsDetectionModel(marker)},
        "autobackend": {"ema": _CallsAutoBackend(second)},
        "system": {"model": _RunsSystem(marker)},
        "conv-reduce": {"model": _CallsConv()},
        # A tensors-only dict whose state_dict entry is another pickle's bytes.
        "nested": {"state_dict": {"x": torch.zeros(1)}, "architecture": "yolov5nu.yaml",
                   "class_names": ["a"], "inner": second.read_bytes()},
    }.items():
        path = tmp_path / f"{name}.pt"
        torch.save(payload, path)
        files[name] = path
    # The same pickles named as eal's own format.
    for name in ("detection-model", "system"):
        disguised = tmp_path / f"{name}.safetensors"
        disguised.write_bytes(files[name].read_bytes())
        files[f"{name} as safetensors"] = disguised
    return files, marker


def test_no_crafted_file_runs_code_through_load(crafted, tmp_path):
    files, marker = crafted
    det = Detector(DetectorConfig(image_size=64), ["a"], tmp_path / "work")
    for name, path in files.items():
        with pytest.raises(eal.InputError):
            det.load(path)
        assert not marker.exists(), name
    # An ultralytics pickle is refused with the command that converts a trusted one.
    with pytest.raises(eal.InputError, match=r"eal convert-weights .* --trust"):
        W.read_weights(files["detection-model"])


def test_no_crafted_file_runs_code_as_the_model_setting(crafted, tmp_path, monkeypatch):
    """``--model FILE``: the configuration's weights file is read at build time only."""
    files, marker = crafted
    monkeypatch.setenv("EAL_CACHE", str(tmp_path / "cache"))
    for name, path in files.items():
        det = Detector(DetectorConfig(image_size=64, model=str(path), pretrain_epochs=0),
                       ["a"], tmp_path / f"work-{name}")
        with pytest.raises(eal.InputError):
            det.pretrain(lambda root: pytest.fail("no pretraining data"))
        assert not marker.exists(), name


def test_cached_initial_weights_are_read_as_tensors_only(crafted, tmp_path, monkeypatch):
    """A crafted file in the cache, even with a matching SHA-256 record, is never
    unpickled."""
    files, marker = crafted
    monkeypatch.setenv("EAL_CACHE", str(tmp_path / "cache"))
    config = DetectorConfig(image_size=64, pretrain_epochs=0)
    det = Detector(config, ["a"], tmp_path / "work")
    det.pretrain(lambda root: pytest.fail("no pretraining data"))
    cached = det.initial_weights
    cached.write_bytes(files["detection-model"].read_bytes())
    (cached.parent / "initial.json").write_text(json.dumps(
        {"sha256": eal.detector.file_sha256(cached), "source": "untrained"}))
    again = Detector(config, ["a"], tmp_path / "work2")
    with pytest.raises(eal.InputError, match="not a readable safetensors"):
        again.pretrain(lambda root: pytest.fail("no pretraining data"))
    assert not marker.exists()


def test_a_pretraining_resume_reads_no_pickle(crafted, tmp_path):
    from eal.detector.training import RESUME, read_resume

    files, marker = crafted
    folder = tmp_path / "train" / "t"
    (folder / "weights").mkdir(parents=True)
    (folder / "weights" / "last.pt").write_bytes(files["system"].read_bytes())  # ignored
    assert read_resume(folder, A.package_architecture("yolov5nu.yaml"), ["a"]) is None
    (folder / "weights" / RESUME).write_bytes(files["system"].read_bytes())
    with pytest.raises(eal.InputError, match="safetensors"):
        read_resume(folder, A.package_architecture("yolov5nu.yaml"), ["a"])
    assert not marker.exists()


@pytest.mark.parametrize(("change", "message"), [
    ({"activation": "__import__('os').getcwd()"}, "activation"),
    ({"activation": "nn.SiLU() if open('x') else 0"}, "activation"),
    ({"activation": "nn.Sequential()"}, None),  # a torch module: allowed
    ({"backbone": [[-1, 1, "attempt_load_one_weight", ["second.pt"]]]}, "not a network layer"),
    ({"backbone": [[-1, 1, "torchvision.ops.nms", []]]}, "not a network layer"),
    ({"backbone": [[-1, 1, "nn.Conv2d", ["__import__('os')"]]]}, "neither a name nor a literal"),
    ({"backbone": [[-1, 1, "Conv", [{"a": 1}]]]}, "not allowed"),
    ({"backbone": "Conv"}, "list of layers"),
    ({"nc": True}, "positive integer"),
])
def test_architectures_that_would_run_code_are_refused(change, message):
    arch = {**A.package_architecture("yolov5nu.yaml"), **change}
    if message is None:
        A.check_architecture(arch)
    else:
        with pytest.raises(eal.InputError, match=message):
            A.check_architecture(arch)


def test_a_weights_file_with_a_crafted_architecture_is_refused(tmp_path):
    marker = tmp_path / "ran"
    read = W.read_weights(SHIPPED)
    good = tmp_path / "good.safetensors"
    W.write_weights(good, read.state, read.architecture, read.class_names)
    # Edit the header by hand (write_weights itself refuses such an architecture).
    data = good.read_bytes()
    size = int.from_bytes(data[:8], "little")
    header = json.loads(data[8:8 + size])
    header["__metadata__"]["architecture"] = json.dumps(_evil_architecture(marker))
    blob = json.dumps(header).encode()
    blob += b" " * (-len(blob) % 8)
    evil = tmp_path / "evil.safetensors"
    evil.write_bytes(len(blob).to_bytes(8, "little") + blob + data[8 + size:])
    with pytest.raises(eal.InputError, match="activation"):
        Detector(DetectorConfig(image_size=64), read.class_names, tmp_path / "w").load(evil)
    assert not marker.exists()
    with pytest.raises(eal.InputError, match="activation"):
        W.write_weights(tmp_path / "x.safetensors", read.state, _evil_architecture(marker),
                        read.class_names)


def test_a_local_model_yaml_is_checked(tmp_path):
    marker = tmp_path / "ran"
    import yaml

    evil = tmp_path / "evil.yaml"
    evil.write_text(yaml.safe_dump(_evil_architecture(marker)))
    with pytest.raises(eal.InputError, match="activation"):
        Detector(DetectorConfig(image_size=64, model=str(evil)), ["a"], tmp_path / "w")
    with pytest.raises(eal.InputError, match="activation"):
        DetectorConfig(model=str(evil)).check_model()
    assert not marker.exists()
    plain = tmp_path / "plain.yaml"
    plain.write_text(yaml.safe_dump(A.package_architecture("yolov5nu.yaml")))
    DetectorConfig(model=str(plain)).check_model()
    # A yaml in the working directory never shadows ultralytics' own.
    shadow = tmp_path / "yolov5nu.yaml"
    shadow.write_text(yaml.safe_dump(_evil_architecture(marker)))
    cwd = os.getcwd()
    try:
        os.chdir(tmp_path)
        assert A.package_architecture("yolov5nu.yaml").get("activation") is None
    finally:
        os.chdir(cwd)


def test_eal_weights_round_trip_exactly(tmp_path):
    read = W.read_weights(SHIPPED)
    assert read.architecture["yaml_file"] == "yolov5nu.yaml" and len(read.class_names) == 30
    net = W.load_network(read)
    out = W.write_weights(tmp_path / "copy.safetensors", W.network_state(net),
                          read.architecture, read.class_names)
    again = W.read_weights(out)
    assert again.class_names == read.class_names
    for name, value in read.state.items():
        assert torch.equal(again.state[name].float(), value.float()), name
    # A tensors-only .pt in the documented layout loads too (weights-only unpickler).
    plain = tmp_path / "plain.pt"
    torch.save({"state_dict": W.network_state(net), "architecture": "yolov5nu.yaml",
                "class_names": read.class_names}, plain)
    loaded = W.load_network(W.read_weights(plain))
    x = torch.rand(1, 3, 64, 64, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        torch.testing.assert_close(loaded(x)[0], net(x)[0])


@pytest.mark.parametrize("junk", [b"", b"\x00" * 7, b"\xff" * 64,
                                  (10 ** 9).to_bytes(8, "little") + b"{}",
                                  (2).to_bytes(8, "little") + b"[]"])
def test_junk_safetensors_are_input_errors(tmp_path, junk):
    path = tmp_path / "junk.safetensors"
    path.write_bytes(junk)
    with pytest.raises(eal.InputError):
        W.read_weights(path)


def test_only_regular_files_are_read(tmp_path):
    fifo = tmp_path / "fifo.safetensors"
    os.mkfifo(fifo)
    with pytest.raises(eal.InputError, match=r"not a regular file|does not exist"):
        W.read_weights(fifo)


def test_convert_weights_needs_trust(tmp_path, capsys):
    from eal.cli import main

    assert main(["convert-weights", str(tmp_path / "x.pt")]) == 2
    assert "--trust" in capsys.readouterr().err


@pytest.mark.slow
def test_resume_falls_back_when_round_weights_are_crafted(crafted, tmp_path):
    """A replaced ``weights/round_NN.safetensors`` is never unpickled: the resume says why
    and goes back to the last round whose weights read."""
    from eal.loop.checkpoints import intact_checkpoints, load_round_weights
    from eal.run_dir import RunDir

    files, marker = crafted
    det = Detector(DetectorConfig(image_size=64), ["a"], tmp_path / "work")
    run = tmp_path / "run"
    said = []

    for r in (1, 2):
        path = RunDir(run).weights(r)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(files["detection-model"].read_bytes())
        state = run / "state" / f"round_{r:02d}.json"
        state.parent.mkdir(parents=True, exist_ok=True)
        state.write_text(json.dumps({  # intact but for its weights
            "round": r, "buffer_states": [], "annotated": [],
            "rng": np.random.default_rng(0).bit_generator.state, "class_ap": [0.0],
            "metrics": [{"round": k} for k in range(r + 1)]}))
    # What the round driver's resume does: the newest intact checkpoint whose weights load.
    usable = [r for r, _ in intact_checkpoints(RunDir(run), 1, lambda state: None, said.append)
              if load_round_weights(RunDir(run), r, det, said.append)]
    assert usable == []
    assert not marker.exists()
    assert sum("not usable" in line for line in said) == 2


def test_a_retrain_writes_retrained_and_adapted_weights(tmp_path, monkeypatch):
    monkeypatch.setenv("EAL_CACHE", str(tmp_path / "cache"))
    config = DetectorConfig(image_size=64, pretrain_epochs=0, retrain_epochs=1, batch=2,
                            retrain_interpolation=0.25)
    det = Detector(config, ["a", "b"], tmp_path / "work")
    det.pretrain(lambda root: pytest.fail("no pretraining data"))
    frames = [np.full((64, 64, 3), 90, np.uint8)] * 2
    truths = [GroundTruth(np.array([[4, 4, 40, 40]], np.float32), np.array([1]))] * 2
    adapted = det.retrain(write_yolo_dataset(tmp_path / "ds", frames, truths, ["a", "b"]), "r")
    initial = W.read_weights(det.initial_weights).state
    retrained = W.read_weights(det.retrained_weights).state
    mixed = W.read_weights(adapted).state
    assert adapted != det.retrained_weights and det.weights == adapted
    moved = [k for k in initial if initial[k].is_floating_point()
             and not torch.equal(initial[k], retrained[k])]
    assert moved
    for k in moved:
        want = 0.75 * initial[k].float() + 0.25 * retrained[k].float()
        torch.testing.assert_close(mixed[k].float(), want, rtol=1e-5, atol=1e-6)


def test_eal_export_reads_no_pickle(crafted, tmp_path):
    """A run folder whose round weights were replaced by a crafted pickle: eal export
    refuses it without running it."""
    from eal.export import export_run

    files, marker = crafted
    run = tmp_path / "run"
    (run / "weights").mkdir(parents=True)
    (run / "config.json").write_text(json.dumps({"rounds": 1}))
    (run / "weights" / "round_01.safetensors").write_bytes(
        files["detection-model"].read_bytes())
    with pytest.raises(eal.InputError, match="not a readable safetensors"):
        export_run(run, check_frames=0, progress=lambda line: None)
    assert not marker.exists()
