"""Crash safety: a run killed (SIGKILL) at several points and resumed ends with the same
results as an uninterrupted run, and never asks the oracle again for an answer it has."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("mujoco")
pytest.importorskip("ultralytics")

TINY = {"rounds": 3, "steps": 8, "annotations": 2, "eval_frames": 3, "forest_trees": 5,
        "score": "random",
        "detector": {"image_size": 96, "pretrain_houses": 1, "pretrain_frames": 3,
                     "pretrain_epochs": 1, "retrain_epochs": 1, "batch": 4}}


def _eal(args, env, kill_after=None, said=None):
    """Runs the CLI; with ``kill_after``, SIGKILLs it once that line has been printed. The
    lines it prints go to the list ``said`` when one is given."""
    proc = subprocess.Popen([sys.executable, "-m", "eal.cli", *args], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    for line in proc.stdout:
        if said is not None:
            said.append(line)
        if kill_after is not None and line.startswith(kill_after):
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            return "killed"
    assert proc.wait() == 0
    return "finished"


def _results(out: Path):
    metrics = json.loads((out / "metrics.json").read_text())["rounds"]
    selections = [json.loads((out / "selections" / f"round_{r:02d}.json").read_text())
                  ["selected"] for r in (1, 2, 3)]
    trajectory = json.loads((out / "trajectory.json").read_text())["states"]
    return [m["map50"] for m in metrics], [m["annotated_frames"] for m in metrics], \
        selections, trajectory


# The same with pseudo-labels and distillation of the missed classes: each retrain then also
# depends on the buffer's unannotated frames and the initial detector's predictions on them
# and on its batches, which a resume must rebuild alike (a threshold low enough for the tiny
# detector to give boxes).
ADAPTED = {**TINY, "detector": {**TINY["detector"], "retrain_pseudo_labels": 1.0,
                                "retrain_pseudo_label_conf": 1e-6,
                                "retrain_distill_absent_classes": True}}


@pytest.mark.slow
@pytest.mark.parametrize("settings", [TINY, ADAPTED], ids=["paper", "pseudo-labels-distilled"])
def test_killed_runs_resume_to_the_same_results(tmp_path, settings):
    env = {**os.environ, "EAL_CACHE": str(tmp_path / "cache"), "PYTHONUNBUFFERED": "1"}
    config = tmp_path / "tiny.json"
    config.write_text(json.dumps(settings))
    straight = tmp_path / "straight"
    said = []
    assert _eal(["run", "--config", str(config), "--out", str(straight)], env,
                said=said) == "finished"

    broken = tmp_path / "broken"
    # Killed while retraining in round 1: the oracle's answers of round 1 are already saved.
    assert _eal(["run", "--config", str(config), "--out", str(broken)], env,
                kill_after="round 1: retraining") == "killed"
    answers = {p.name: p.stat().st_mtime_ns for p in (broken / "oracle").glob("*.json")}
    assert len(answers) == 2
    # Killed again right after round 2 finished.
    assert _eal(["run", "--resume", str(broken)], env,
                kill_after="round 2: mAP50") == "killed"
    assert _eal(["run", "--resume", str(broken)], env) == "finished"
    for name, mtime in answers.items():
        assert (broken / "oracle" / name).stat().st_mtime_ns == mtime, "asked the oracle again"
    assert _results(broken) == _results(straight)
    if settings is ADAPTED:  # the options were at work: some retrain trained on pseudo-labels,
        # and one distilled a class its frames did not show
        written = list(straight.rglob("pseudo-labels/*/frames/images/*.png"))
        assert written, "no frame was pseudo-labelled"
        assert any("the initial detector's probabilities as targets" in line for line in said)
