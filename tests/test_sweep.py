"""``eal sweep``: expansion, resumption (finished runs are skipped), the local executor and the
Ray executor on a local Ray instance, each with two tiny real runs."""

from __future__ import annotations

import json
import math
import multiprocessing as mp
import os
import signal
import threading
import time
from dataclasses import replace

import pytest

import eal
from eal.experiments.report import make_report
from eal.experiments.sweep import (
    _stop,
    expand,
    in_processes,
    is_finished,
    load_sweep,
    run_sweep,
)

pytest.importorskip("mujoco")
pytest.importorskip("ultralytics")

TINY = {
    "scores": ["discrepancy", "random"], "houses": [1000], "seeds": [0],
    "rounds": 1, "steps": 6, "annotations": 2, "eval_frames": 3, "forest_trees": 5,
    "detector": {"image_size": 96, "pretrain_houses": 1, "pretrain_frames": 3,
                 "pretrain_epochs": 1, "retrain_epochs": 1, "batch": 4},
}


@pytest.fixture
def sweep_file(tmp_path, monkeypatch):
    monkeypatch.setenv("EAL_CACHE", str(tmp_path / "cache"))
    path = tmp_path / "sweep.json"
    path.write_text(json.dumps(TINY))
    return path


def test_expand_and_bad_sweeps(tmp_path, sweep_file):
    spec = load_sweep(sweep_file)
    runs = expand(spec)
    assert len(runs) == 2 and len({name for name, _ in runs}) == 2
    for workers in (-1, 0, 1.5):
        with pytest.raises(eal.InputError, match="workers must be an int >= 1"):
            run_sweep(spec, tmp_path / "never", workers=workers)
    with pytest.raises(eal.InputError, match="executor must be local or ray"):
        run_sweep(spec, tmp_path / "never", executor="slurm")
    assert not (tmp_path / "never").exists()
    assert {cfg.score for _, cfg in runs} == {"discrepancy", "random"}
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"scores": "discrepancy"}))
    with pytest.raises(eal.InputError, match="non-empty list"):
        load_sweep(bad)
    bad.write_text(json.dumps({"scores": ["magic"]}))
    with pytest.raises(eal.InputError, match="score must be one of"):
        expand(load_sweep(bad))
    bad.write_text(json.dumps({"roundz": 2}))
    with pytest.raises(eal.InputError, match="unknown key"):
        load_sweep(bad)


@pytest.mark.slow
def test_local_sweep_runs_then_skips_finished_runs(tmp_path, sweep_file):
    spec = load_sweep(sweep_file)
    out = tmp_path / "sweep"
    lines: list[str] = []
    dirs = run_sweep(spec, out, workers=2, progress=lines.append)
    assert all(is_finished(d, cfg) for d, (_, cfg) in zip(dirs, expand(spec), strict=True))
    assert any(line.startswith("sweep: 2/2 done (") and "about 0:00:00 left" in line
               for line in lines)
    assert lines[-1].startswith("sweep: 2 runs done in ")
    lines.clear()
    run_sweep(spec, out, workers=2, progress=lines.append)
    assert "2 already finished, 0 to run" in lines[0]
    # A run whose metrics were cut short is run again.
    metrics = dirs[0] / "metrics.json"
    data = json.loads(metrics.read_text())
    data["rounds"] = data["rounds"][:1]
    metrics.write_text(json.dumps(data))
    lines.clear()
    run_sweep(spec, out, workers=1, progress=lines.append)
    assert "1 already finished, 1 to run" in lines[0]
    assert make_report(out, repetitions=200).exists()


def test_a_failed_job_is_said_at_once_and_the_others_still_run():
    # math.sqrt(-1) raises ValueError in its worker; the other jobs end normally.
    done, failed = [], []
    jobs = [("a", (4.0,)), ("bad", (-1.0,)), ("b", (9.0,)), ("c", (16.0,))]
    with pytest.raises(ValueError, match="math domain error"):
        in_processes(math.sqrt, jobs, 2, done.append,
                     lambda name, error: failed.append((name, type(error))))
    assert sorted(done) == ["a", "b", "c"] and failed == [("bad", ValueError)]


def test_an_interrupt_stops_the_running_jobs_and_cancels_the_queued_ones():
    """SIGINT to this process alone (as `kill -INT` does; Ctrl-C also reaches the workers)
    stops the pool at once: without the handling, its workers would sleep through every one
    of the four jobs (4 minutes) before the interrupt came back."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)  # CI may ignore it
    others = set(mp.active_children())
    done: list[str] = []
    timer = threading.Timer(2.0, os.kill, (os.getpid(), signal.SIGINT))
    started = time.monotonic()
    try:
        timer.start()
        with pytest.raises(KeyboardInterrupt):
            in_processes(time.sleep, [(f"job{i}", (120.0,)) for i in range(4)], 2,
                         done.append, lambda name, error: done.append(name))
    finally:
        timer.cancel()
        signal.signal(signal.SIGINT, previous)
    # Long before the first job could have ended, with no job counted and no worker left.
    assert time.monotonic() - started < 60 and done == []
    assert set(mp.active_children()) <= others


def test_an_interrupt_that_reaches_a_worker_first_stops_the_pool_too():
    # Ctrl-C reaches every process of the terminal's group; a worker's run may raise first.
    others = set(mp.active_children())
    jobs = [("interrupted", ("raise KeyboardInterrupt",))]
    jobs += [(f"job{i}", ("import time; time.sleep(120)",)) for i in range(3)]
    started = time.monotonic()
    with pytest.raises(KeyboardInterrupt):
        in_processes(exec, jobs, 2, lambda name: None, lambda name, error: None)
    assert time.monotonic() - started < 60 and set(mp.active_children()) <= others


def test_an_interrupted_sweep_says_how_to_go_on(tmp_path, sweep_file, monkeypatch, capsys):
    import eal.experiments.sweep as sweep_module
    from eal.cli import main

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(sweep_module, "_pretrain_once", lambda configs, progress: None)
    monkeypatch.setattr(sweep_module, "_local", interrupted)
    lines: list[str] = []
    with pytest.raises(KeyboardInterrupt):
        run_sweep(load_sweep(sweep_file), tmp_path / "out", workers=1, progress=lines.append)
    assert lines[-1].startswith("sweep: interrupted with 0 of 2 runs done; the same command")
    # The command line: one line and exit status 130, not a traceback.
    assert main(["sweep", "--config", str(sweep_file), "--out", str(tmp_path / "out")]) == 130
    assert capsys.readouterr().err.strip().splitlines()[-1] == "eal: interrupted"


@pytest.mark.slow
def test_ray_executor_on_a_local_instance(tmp_path, sweep_file):
    pytest.importorskip("ray")
    spec = load_sweep(sweep_file)
    dirs = run_sweep(spec, tmp_path / "ray", executor="ray", progress=lambda s: None)
    assert all(is_finished(d, cfg) for d, (_, cfg) in zip(dirs, expand(spec), strict=True))


def test_the_sweeps_clock_estimates_from_its_throughput(monkeypatch):
    from eal.experiments import sweep

    now = [100.0]
    monkeypatch.setattr(sweep.time, "monotonic", lambda: now[0])
    lines: list[str] = []
    clock = sweep._Clock(4, lines.append)
    now[0] += 600.0  # two runs finish together after 10 minutes: 5 minutes a run
    clock.finished("a")
    clock.finished("b")
    now[0] += 3 * 3600 + 5.4
    clock.finished("c")
    assert lines[:2] == ["sweep: 1/4 done (a), 0:10:00 elapsed, about 0:30:00 left",
                         "sweep: 2/4 done (b), 0:10:00 elapsed, about 0:10:00 left"]
    # 3 h 10 min 5.4 s for three runs: one more takes a third of it.
    assert lines[2] == "sweep: 3/4 done (c), 3:10:05 elapsed, about 1:03:22 left"


def test_the_sweeps_clock_weighs_resumed_runs_by_their_rounds_left(tmp_path, sweep_file,
                                                                  monkeypatch):
    from dataclasses import replace

    from eal.experiments import sweep

    (name, cfg), = expand(load_sweep(sweep_file))[:1]
    cfg = replace(cfg, rounds=4)
    run_dir = tmp_path / name
    assert sweep._work_left(run_dir, cfg) == 1.0  # nothing there: a whole run
    (run_dir / "state").mkdir(parents=True)
    (run_dir / "config.json").write_text(json.dumps(cfg.to_dict()))
    for r in range(4):  # rounds 0-3 checkpointed: one retrain round of four left
        (run_dir / "state" / f"round_{r:02d}.json").write_text("{}")
    assert sweep._work_left(run_dir, cfg) == 0.25
    assert sweep._work_left(run_dir, replace(cfg, seed=9)) == 1.0  # another run's folder

    now = [0.0]
    monkeypatch.setattr(sweep.time, "monotonic", lambda: now[0])
    lines: list[str] = []
    clock = sweep._Clock(3, lines.append, {"resumed": 0.25})
    now[0] += 150.0  # a quarter of a run in 2.5 minutes: 10 minutes a whole run
    clock.finished("resumed")
    assert lines == ["sweep: 1/3 done (resumed), 0:02:30 elapsed, about 0:20:00 left"]


def _assert_same_runs_but(path, base, **detector):
    """The sweep file ``path`` runs ``base``'s runs, in order, whose detectors differ from
    ``base``'s in the ``detector`` settings given (set to those values) and in no other."""
    runs, base_runs = expand(load_sweep(path)), expand(load_sweep(base))
    assert ([name.rsplit("-", 1)[0] for name, _ in runs]
            == [name.rsplit("-", 1)[0] for name, _ in base_runs])  # all but the settings' hash
    for (_, cfg), (_, ref) in zip(runs, base_runs, strict=True):
        assert {k: getattr(cfg.detector, k) for k in detector} == detector
        assert replace(cfg.detector, **{k: getattr(ref.detector, k) for k in detector}) \
            == ref.detector


def _assert_more_seeds(path, base, seeds):
    """The sweep file ``path`` is ``base``'s at the ``seeds`` given, every other axis and
    setting the same (so its runs' folder names are ``base``'s, up to the seed)."""
    more, ref = load_sweep(path), load_sweep(base)
    assert more.seeds == seeds
    assert replace(more, seeds=ref.seeds) == ref


def test_shipped_sweep_files_expand():
    from pathlib import Path

    configs = Path(__file__).resolve().parents[1] / "configs"
    scores = expand(load_sweep(configs / "sweep-cpu.toml"))
    agents = expand(load_sweep(configs / "sweep-cpu-agents.toml"))
    assert len(scores) == 45 and len(agents) == 36
    # The Adaptive agent's Prediction Discrepancy runs are the same runs in both files.
    assert len({name for name, _ in scores} & {name for name, _ in agents}) == 9
    # Seed by seed, house by house, the five scores of a block together: a sweep stopped
    # after k blocks holds every score on the same k (house, seed) pairs.
    blocks = [(cfg.seed, cfg.house) for _, cfg in scores]
    assert blocks[:5] == [(0, 1000)] * 5 and blocks[5:10] == [(0, 1001)] * 5
    assert [cfg.score for _, cfg in scores[:5]] == ["discrepancy", "count", "entropy",
                                                   "random", "oracle"]
    assert blocks == sorted(blocks, key=lambda b: (b[0], [1000, 1001, 1002].index(b[1])))
    # Run in parts, a seed or a house at a time: each part is the file's runs of those
    # seeds and houses, named as in the whole sweep.
    from eal.experiments.sweep import sweep_part

    whole = load_sweep(configs / "sweep-cpu-agents.toml")
    part = expand(sweep_part(whole, seeds=[2, 1]))
    assert [cfg.seed for _, cfg in part] == [1] * 12 + [2] * 12
    assert {name for name, _ in part} <= {name for name, _ in agents}
    one_house = expand(sweep_part(whole, seeds=[1], houses=[1002, 1001]))
    assert [(cfg.seed, cfg.house) for _, cfg in one_house] == [(1, 1001)] * 4 + [(1, 1002)] * 4
    assert one_house == [(n, c) for n, c in agents if c.seed == 1 and c.house != 1000]
    assert sweep_part(whole) == whole
    for seeds in ([3], [], [0, 7]):
        with pytest.raises(eal.InputError, match="--seeds must be some of the file's seeds"):
            sweep_part(whole, seeds=seeds)
    for houses in ([1003], []):
        with pytest.raises(eal.InputError, match="--only-houses must be some of the file's"):
            sweep_part(whole, houses=houses)
    assert len(expand(load_sweep(configs / "sweep-paper-scores.toml", "paper"))) == 1500
    assert len(expand(load_sweep(configs / "sweep-paper-agents.toml", "paper"))) == 400
    small = expand(load_sweep(configs / "sweep-paper-small.toml", "paper"))
    assert len(small) == 75 and {cfg.rounds for _, cfg in small} == {10}
    # Every CPU sweep file reads, its detector settings checked (45 or 36 runs each).
    power = configs / "sweep-cpu-adapt-distill-background-power.toml"
    agents_more = configs / "sweep-cpu-agents-adapt-distill-background-seeds34.toml"
    pseudo_more = configs / ("sweep-cpu-adapt-distill-background-pseudo-missed-distilled-"
                             "seeds34.toml")
    pseudo_agents_more = configs / ("sweep-cpu-agents-adapt-distill-background-pseudo-"
                                    "missed-distilled-seeds34.toml")
    more_seeds = {power, agents_more, pseudo_more, pseudo_agents_more}
    for path in sorted(set(configs.glob("sweep-cpu*.toml")) - more_seeds):
        assert len(expand(load_sweep(path))) in (45, 36), path.name
    # Figures 3 and 5 with the background-only distillation on two more seeds, the Adaptive
    # runs of the second those of the first.
    _assert_more_seeds(power, configs / "sweep-cpu-adapt-distill-background.toml", (3, 4))
    _assert_more_seeds(agents_more, configs / "sweep-cpu-agents-adapt-distill-background.toml",
                       (3, 4))
    more, agents_five = expand(load_sweep(power)), expand(load_sweep(agents_more))
    assert len(more) == 30 and len(agents_five) == 24
    assert len({n for n, _ in agents_five} & {n for n, _ in more}) == 6
    # ... and with the pseudo-labels of the shown classes only, Figure 3 on two more seeds.
    _assert_more_seeds(pseudo_more, configs / "sweep-cpu-adapt-distill-background-pseudo-"
                       "missed-distilled.toml", (3, 4))
    # ... and Figure 5, its Adaptive runs those of Figure 3's file.
    _assert_more_seeds(pseudo_agents_more, configs / "sweep-cpu-agents-adapt-distill-"
                       "background-pseudo-missed-distilled.toml", (3, 4))
    pseudo_five, pseudo_agents_five = (expand(load_sweep(pseudo_more)),
                                       expand(load_sweep(pseudo_agents_more)))
    assert len(pseudo_five) == 30 and len(pseudo_agents_five) == 24
    assert len({n for n, _ in pseudo_agents_five} & {n for n, _ in pseudo_five}) == 6
    distilled = expand(load_sweep(configs / "sweep-cpu-adapt-distill.toml"))
    assert {cfg.detector.retrain_distill_absent_classes for _, cfg in distilled} == {True}
    # Distillation at its own alpha: the same runs, one setting changed.
    _assert_same_runs_but(configs / "sweep-cpu-adapt-distill-alpha05.toml",
                          configs / "sweep-cpu-adapt-distill.toml", retrain_interpolation=0.5)
    # Distillation away from the annotated objects: the plain retrain's runs at its alpha
    # (sweep-cpu-adapt.toml and its Figure 5 twin), the loss the one change.
    for figure in ("", "agents-"):
        _assert_same_runs_but(configs / f"sweep-cpu-{figure}adapt-distill-background.toml",
                              configs / f"sweep-cpu-{figure}adapt.toml",
                              retrain_distill_absent_classes=True,
                              retrain_distill_background_only=True)
    # ... with the initial detector's pseudo-labels as well, the one setting changed.
    _assert_same_runs_but(configs / "sweep-cpu-adapt-distill-background-pseudo.toml",
                          configs / "sweep-cpu-adapt-distill-background.toml",
                          retrain_pseudo_labels=1.0)
    # ... with the pseudo-labels' boxes of the shown classes only, the one setting changed.
    pseudo = configs / "sweep-cpu-adapt-distill-background-pseudo.toml"
    _assert_same_runs_but(pseudo.with_name(pseudo.stem + "-missed-distilled.toml"), pseudo,
                          retrain_pseudo_label_missed="distill")
    # ... and the same at alpha 0.25, the one setting changed.
    _assert_same_runs_but(configs / "sweep-cpu-adapt-distill-background-alpha025.toml",
                          configs / "sweep-cpu-adapt-distill-background.toml",
                          retrain_interpolation=0.25)
    # Figure 5 with the pseudo-labels of the shown classes only: the background-only
    # distillation's agents with both pseudo-label settings changed.
    _assert_same_runs_but(configs / "sweep-cpu-agents-adapt-distill-background-pseudo-"
                          "missed-distilled.toml",
                          configs / "sweep-cpu-agents-adapt-distill-background.toml",
                          retrain_pseudo_labels=1.0, retrain_pseudo_label_missed="distill")
    # The adaptation's sweep files: the same runs but for the detector's settings, the
    # Adaptive Prediction Discrepancy runs shared between each Figure 3 and Figure 5 file.
    for tag, alpha, ignore_absent in (("adapt", 0.35, False), ("adapt-absent", 0.35, True),
                                      ("adapt-alpha025", 0.25, False),
                                      ("adapt-distill-background", 0.35, False),
                                      ("adapt-distill-background-pseudo-missed-distilled",
                                       0.35, False)):
        fig3 = expand(load_sweep(configs / f"sweep-cpu-{tag}.toml"))
        fig5 = expand(load_sweep(configs / f"sweep-cpu-agents-{tag}.toml"))
        assert len(fig3) == 45 and len(fig5) == 36
        assert len({n for n, _ in fig3} & {n for n, _ in fig5}) == 9
        for _, cfg in fig3 + fig5:
            assert cfg.detector.retrain_interpolation == alpha
            assert cfg.detector.retrain_ignore_absent_classes == ignore_absent
        assert [(c.score, c.house, c.seed) for _, c in fig3] == \
            [(c.score, c.house, c.seed) for _, c in scores]


def test_settings_added_later_keep_earlier_runs_names_and_resume(tmp_path):
    """A setting added to eal (the adaptation's interpolation) at its default names and
    resumes a run as before it existed; set otherwise, it is another run."""
    import hashlib
    from dataclasses import replace

    from eal.config import ADDED_SETTINGS, load_config
    from eal.experiments.sweep import config_hash
    from eal.run import check_same_config
    from eal.run_dir import RunDir

    config = load_config("quick")
    before = config.to_dict()
    for path in ADDED_SETTINGS:
        parent = before
        for key in path[:-1]:
            parent = parent[key]
        del parent[path[-1]]
    digest = hashlib.sha256(json.dumps(before, sort_keys=True).encode()).hexdigest()[:10]
    assert config_hash(config) == digest
    RunDir(tmp_path).started_config_file.parent.mkdir(parents=True, exist_ok=True)
    RunDir(tmp_path).started_config_file.write_text(json.dumps(before))
    check_same_config(tmp_path, config)
    other = replace(config, detector=replace(config.detector, retrain_interpolation=0.5))
    assert config_hash(other) != digest
    with pytest.raises(eal.InputError, match="retrain_interpolation"):
        check_same_config(tmp_path, other)


def _hold_off_sigterm(ready) -> None:
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    ready.set()
    time.sleep(120)


def test_a_worker_that_holds_off_sigterm_is_killed():
    spawn = mp.get_context("spawn")
    ready = spawn.Event()
    process = spawn.Process(target=_hold_off_sigterm, args=(ready,))
    process.start()
    assert ready.wait(60)
    started = time.monotonic()
    _stop([process], grace_s=0.5)
    assert process.exitcode == -signal.SIGKILL and time.monotonic() - started < 30


class _SlowToDie:
    """A process double that ignores SIGTERM and reads as running for a few polls after
    SIGKILL (as a killed process does until its exit is noted)."""

    def __init__(self) -> None:
        self.terminated, self.kills, self._polls_after_kill = 0, 0, 0

    def terminate(self) -> None:
        self.terminated += 1

    def kill(self) -> None:
        self.kills += 1

    @property
    def exitcode(self) -> int | None:
        if not self.kills:
            return None
        self._polls_after_kill += 1
        return -signal.SIGKILL if self._polls_after_kill > 5 else None


def test_stop_kills_a_process_once_and_waits_for_its_exit():
    process = _SlowToDie()
    _stop([process], grace_s=0.0)
    assert (process.terminated, process.kills, process.exitcode) == (1, 1, -signal.SIGKILL)
