"""The ``eal`` command line."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from eal.errors import EalError, InputError

__all__ = ["main"]


def _run(args: argparse.Namespace) -> int:
    from eal.review import ReviewPending
    from eal.run import resume

    try:
        if args.resume is not None:
            metrics = resume(Path(args.resume))
            print(f"mAP50: round 0 {metrics[0]['map50']:.4f} -> round "
                  f"{metrics[-1]['round']} {metrics[-1]['map50']:.4f}")
            return 0
        return _start(args)
    except ReviewPending as pending:
        print(f"paused: {pending}", file=sys.stderr)
        return 3


def _start(args: argparse.Namespace) -> int:
    from eal.backends import get_backend
    from eal.config import apply_settings, load_config, settings_from_assignments
    from eal.run import run

    if args.procthor_houses is not None:
        if args.data is not None:
            raise InputError("run: --procthor-houses and --data both name the backend's "
                             "data; give one")
        if args.env not in (None, "thor"):
            raise InputError(f"run: --procthor-houses is a ProcTHOR file, for --env thor "
                             f"(not {args.env!r})")
        args.env, args.data = "thor", args.procthor_houses
    overrides = {"score": args.score, "agent": args.agent, "house": args.house,
                 "seed": args.seed, "surrogate": args.surrogate, "env": args.env,
                 "data": args.data, "oracle": args.oracle, "owl_weights": args.owl_weights,
                 "review": True if args.review else None}
    preset = args.preset or (get_backend(args.env).default_preset if args.env else "quick")
    config = load_config(preset, args.config)
    if args.set:
        config = apply_settings(config, settings_from_assignments(args.set), "--set")
    config = apply_settings(config, {k: v for k, v in overrides.items() if v is not None},
                            "the command line")
    if args.model is not None:
        from dataclasses import replace

        config = replace(config, detector=replace(config.detector, model=args.model))
    where = get_backend(config.env).run_name(config)
    out = Path(args.out) if args.out else Path("runs") / (
        f"{preset}-{config.score}-{where}-s{config.seed}")
    metrics = run(config, out, overwrite=args.overwrite)
    first, last = metrics[0]["map50"], metrics[-1]["map50"]
    print(f"mAP50: round 0 {first:.4f} -> round {metrics[-1]['round']} {last:.4f}")
    return 0



def _folder(text: str) -> str:
    """An ``--out`` folder: new, or an existing folder (never a file)."""
    from pathlib import Path

    if Path(text).exists() and not Path(text).is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} is a file, not a folder")
    return text


def _bounded_int(low: int, high: int, what: str):
    """An argparse type: an integer in ``[low, high]`` (``what`` names it in the error)."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"{what} must be in [{low}, {high}], got {value}")
        return value

    return parse


_seed = _bounded_int(0, 2**63 - 1, "a seed")
_workers = _bounded_int(1, 1024, "workers")


class _DeprecatedHouses(argparse.Action):
    """``--houses FILE``, the old name of ``--procthor-houses``: it still works, with a warning,
    because ``eal pretrain --houses N`` (a count) and ``eal sweep --only-houses`` (suite
    houses) made one word mean three things."""

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: object, option_string: str | None = None) -> None:
        print(f"{parser.prog}: --houses is deprecated; it is --procthor-houses now",
              file=sys.stderr)
        setattr(namespace, self.dest, values)


def _procthor_houses_option(parser: argparse.ArgumentParser, text: str) -> None:
    parser.add_argument("--procthor-houses", dest="procthor_houses", default=None,
                        metavar="FILE", help=text)
    parser.add_argument("--houses", dest="procthor_houses", action=_DeprecatedHouses,
                        metavar="FILE", help="deprecated: --procthor-houses")


def _aggregate_options(parser: argparse.ArgumentParser, out: str, repetitions: int) -> None:
    """``--out``, ``--repetitions`` and ``--seed`` of the commands that bootstrap."""
    parser.add_argument("--out", type=_folder, default=None, help=f"default: {out}")
    parser.add_argument("--repetitions", type=int, default=repetitions,
                        help="bootstrap replicates")
    parser.add_argument("--seed", type=_seed, default=0, help="seeds the bootstrap")


PRETRAIN_OPTIONS = {
    # option: (DetectorConfig field, type, help)
    "model": ("model", str, "a yaml name (yolov5nu.yaml, yolov5su.yaml, ...) or a weights "
                            "file (.safetensors)"),
    "image_size": ("image_size", int, "training size in pixels (a multiple of 32)"),
    "houses": ("pretrain_houses", int, "pretraining houses (at most 64)"),
    "frames": ("pretrain_frames", int, "frames per pretraining house"),
    "min_objects": ("pretrain_min_objects", int, "redraw frames showing fewer labelled objects"),
    "epochs": ("pretrain_epochs", int, "training epochs"),
    "lr": ("pretrain_lr", float, "initial learning rate (SGD)"),
    "nbs": ("pretrain_nominal_batch", int, "ultralytics' nominal batch (gradient accumulation)"),
    "mosaic": ("pretrain_mosaic", float, "probability of a 4-frame mosaic per image (0: off)"),
    "batch": ("batch", int, "batch size"),
    "device": ("device", str, "cpu, or a CUDA device such as 0"),
    "seed": ("seed", int, "seeds the frames and the training"),
}


def _pretrain(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from eal.cards import describe
    from eal.config import load_config
    from eal.pretraining import pretrain

    detector = load_config(args.preset, args.config).detector
    changes = {field: getattr(args, option) for option, (field, _, _) in PRETRAIN_OPTIONS.items()
               if getattr(args, option) is not None}
    try:
        detector = replace(detector, **changes)
    except TypeError as err:  # pragma: no cover - argparse types the options
        raise EalError(f"pretrain: {err}") from err
    result = pretrain(detector, out=args.out, eval_frames=args.eval_frames,
                      evaluate=not args.no_eval, curve_every=args.curve_every)
    print(f"{result.weights} ({describe(result.card)}); card: {result.card_path}")
    return 0


def _convert_weights(args: argparse.Namespace) -> int:
    from eal.detector.weights import convert_checkpoint

    if not args.trust:
        raise EalError("convert-weights: reading an ultralytics .pt constructs the classes it "
                       "names (ultralytics' restricted loader); pass --trust if you trust "
                       "where the file comes from")
    out = convert_checkpoint(args.weights, args.out)
    print(f"wrote {out}: use it with --model {out}")
    return 0


def _export(args: argparse.Namespace) -> int:
    from eal.export import export_run

    result = export_run(args.run, round_index=args.round, fmt=args.format, out=args.out,
                        check_frames=args.check_frames)
    print(result.path)
    return 0


def _record(args: argparse.Namespace) -> int:
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    from eal.envs.replay import record_house_dataset

    ds = record_house_dataset(args.out, house=args.house, trajectories=args.trajectories,
                              steps=args.steps, heldout=args.heldout, pretrain=args.pretrain,
                              image_size=args.image_size, seed=args.seed)
    print(f"{args.out}: {len(ds.trajectories)} trajectories of {args.steps} steps, "
          f"{len(ds.heldout)} held-out and {len(ds.pretrain or ())} pretraining frames; run it "
          f"with: eal run --env replay --data {args.out}")
    return 0


def _sweep(args: argparse.Namespace) -> int:
    from eal.experiments.sweep import load_sweep, run_sweep, sweep_part

    spec = sweep_part(load_sweep(args.config, args.preset), seeds=args.seeds,
                      houses=args.only_houses)
    if args.procthor_houses is not None:  # a ProcTHOR file for every run: the thor backend
        from dataclasses import replace

        spec = replace(spec, base=replace(spec.base, env="thor", data=args.procthor_houses))
    dirs = run_sweep(spec, Path(args.out), executor=args.executor, workers=args.workers,
                     address=args.address)
    print(f"{len(dirs)} runs in {args.out}; aggregate them with: eal report {args.out}")
    return 0


def _report(args: argparse.Namespace) -> int:
    from eal.experiments.report import make_report

    path = make_report([Path(d) for d in args.dir], Path(args.out) if args.out else None,
                       repetitions=args.repetitions, seed=args.seed,
                       align_rounds=args.align_rounds)
    print(path)
    return 0


def _repeat(args: argparse.Namespace) -> int:
    from eal.experiments.repeat import make_repeat_report

    if args.repetitions < 1:
        raise InputError(f"repeat: --repetitions must be >= 1, got {args.repetitions}")
    path = make_repeat_report(Path(args.a), Path(args.b), Path(args.out) if args.out else None,
                              repetitions=args.repetitions, seed=args.seed)
    print(path)
    return 0


def _diagnose(args: argparse.Namespace) -> int:
    from eal.experiments.diagnose import diagnose
    from eal.scoring import SCORES

    if args.study_score is not None and args.study_score not in SCORES:
        raise InputError(f"diagnose: --study-score must be one of {sorted(SCORES)}, "
                         f"got {args.study_score!r}")
    if args.round < 1:
        raise InputError(f"diagnose: --round must be >= 1, got {args.round}")
    confidences = tuple(args.confidences)
    if not confidences or not all(0.0 <= c < 1.0 for c in confidences):
        raise InputError(f"diagnose: --confidences must be in [0, 1), got {list(confidences)}")
    path = diagnose(Path(args.dir), Path(args.out) if args.out else None,
                    study=args.score_study, study_score=args.study_score,
                    round_index=args.round, confidences=confidences)
    print(path)
    return 0


def main(argv: list[str] | None = None) -> int:
    from eal.backends import backend_names

    parser = argparse.ArgumentParser(prog="eal", description="Embodied active learning for "
                                     "object detection under navigation and annotation budgets.")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("run", help="one run of Algorithm 1 on a house of the embedded suite")
    p.add_argument("--preset", default=None,
                   help="quick (a 2-core CPU; the default), paper, robot (the default with "
                        "--env replay) or thor (the default with --env thor)")
    p.add_argument("--config", default=None, help="a .json or .toml file of settings")
    p.add_argument("--score", default=None,
                   choices=["discrepancy", "count", "entropy", "random", "oracle"],
                   help="the frame score (default: the preset's, discrepancy)")
    p.add_argument("--agent", default=None, choices=["adaptive", "frontier", "sweep", "random"],
                   help="the navigation agent (with --env replay: adaptive or random "
                        "trajectory choice)")
    p.add_argument("--env", default=None, choices=list(backend_names()),
                   help="house: the embedded MuJoCo houses (default); thor: AI2-THOR on a "
                        "ProcTHOR file (docs/thor.md); replay: recorded trajectories")
    p.add_argument("--data", default=None, metavar="DIR",
                   help="the replay dataset (docs/replay-format.md; `eal record` makes one)")
    _procthor_houses_option(p, "a local ProcTHOR .jsonl.gz (implies --env thor): its first "
                               "64 houses pretrain, its last 10 adapt")
    p.add_argument("--oracle", default=None, choices=["ground-truth", "owl"],
                   help="who labels the selected frames (default: ground truth)")
    p.add_argument("--owl-weights", default=None, metavar="DIR",
                   help="a local OWLv2 folder (save_pretrained layout) for --oracle owl")
    p.add_argument("--review", action="store_true",
                   help="a person corrects the OWLv2 proposals (Label Studio or COCO files); "
                        "the run pauses for each batch and continues with --resume")
    p.add_argument("--surrogate", default=None,
                   help="the Adaptive agent's forest: sklearn (default) or rust")
    p.add_argument("--model", default=None,
                   help="a yaml name (yolov5nu.yaml, ...) or a weights file (.safetensors)")
    p.add_argument("--house", type=int, default=None,
                   help="adaptation house: a suite seed (1000-1009), or 0-9 with --env thor")
    p.add_argument("--seed", type=_seed, default=None)
    p.add_argument("--out", type=_folder, default=None, help="the run directory")
    p.add_argument("--resume", default=None, metavar="DIR",
                   help="continue the interrupted run in DIR (its config.json)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="any setting, e.g. --set rounds=5 --set detector.retrain_interpolation"
                        "=0.35 (after --config, before the flags above)")
    p.add_argument("--overwrite", action="store_true",
                   help="start afresh in a run directory that already holds files")
    p.set_defaults(handler=_run)
    pre = sub.add_parser("pretrain", help="pretrain the suite's initial detector (cached, "
                                          "resumable) and write its model card")
    pre.add_argument("--preset", default="quick",
                     help="start from this preset's detector settings (default: quick)")
    pre.add_argument("--config", default=None,
                     help="a .json or .toml file of run settings (its [detector] table counts)")
    for option, (_, kind, text) in PRETRAIN_OPTIONS.items():
        pre.add_argument(f"--{option.replace('_', '-')}", dest=option, type=kind, default=None,
                         help=text)
    pre.add_argument("--eval-frames", type=int, default=200,
                     help="held-out frames per adaptation house in the card (default: 200)")
    pre.add_argument("--no-eval", action="store_true",
                     help="skip the evaluation on the adaptation houses")
    pre.add_argument("--curve-every", type=int, default=0, metavar="K",
                     help="keep a checkpoint every K epochs and add the learning curve")
    pre.add_argument("--out", type=_folder, default=None,
                     help="also copy the weights and card here (OUT/initial.safetensors, "
                          "OUT/card.json)")
    pre.set_defaults(handler=_pretrain)
    rec = sub.add_parser("record", help="film a replay dataset in an embedded MuJoCo house")
    rec.add_argument("--out", type=_folder, required=True, help="the new dataset's folder")
    rec.add_argument("--house", type=int, default=1000)
    rec.add_argument("--trajectories", type=int, default=50)
    rec.add_argument("--steps", type=int, default=200)
    rec.add_argument("--heldout", type=int, default=200)
    rec.add_argument("--pretrain", type=int, default=100)
    rec.add_argument("--image-size", type=int, default=640)
    rec.add_argument("--seed", type=_seed, default=0)
    rec.set_defaults(handler=_record)
    w = sub.add_parser("sweep", help="scores x agents x houses x seeds x models, resumable")
    w.add_argument("--config", required=True, help="the sweep file (.toml or .json)")
    w.add_argument("--preset", default="quick")
    w.add_argument("--out", type=_folder, required=True, help="the sweep's folder")
    w.add_argument("--executor", default="local", choices=["local", "ray"])
    w.add_argument("--workers", type=_workers, default=None, help="local processes (1-1024)")
    w.add_argument("--address", default=None, help="a Ray cluster (default: a local one)")
    _procthor_houses_option(w, "a local ProcTHOR .jsonl.gz for every run (sets env = thor)")
    w.add_argument("--seeds", type=int, nargs="+", default=None,
                   help="run only these of the file's seeds (a long sweep in parts)")
    w.add_argument("--only-houses", type=int, nargs="+", default=None, metavar="HOUSE",
                   help="run only these of the file's houses (a seed in parts)")
    w.set_defaults(handler=_sweep)
    r = sub.add_parser("report", help="IQM curves, Table I and probabilities of improvement "
                                      "of every finished run under DIR (several: pooled)")
    r.add_argument("dir", nargs="+", help="a folder of runs, or the runs.csv of a report")
    _aggregate_options(r, "the first DIR/report", 50_000)
    r.add_argument("--align-rounds", action="store_true",
                   help="runs of different round counts: cut every run to the shortest")
    r.set_defaults(handler=_report)
    e = sub.add_parser("repeat", help="the same runs executed twice (folders A and B): how far "
                                      "each configuration moves between executions against "
                                      "between seeds")
    e.add_argument("a", help="a folder of runs, or the runs.csv of a report")
    e.add_argument("b", help="the same, for the other execution")
    _aggregate_options(e, "B/repeat", 10_000)
    e.set_defaults(handler=_repeat)
    ex = sub.add_parser("export", help="a run's adapted detector as ONNX, TorchScript or "
                                       "OpenVINO, checked against the PyTorch model")
    ex.add_argument("run", help="the run folder")
    ex.add_argument("--round", type=int, default=None, help="default: the last round")
    ex.add_argument("--format", default="onnx", choices=["onnx", "torchscript", "openvino"])
    ex.add_argument("--out", type=_folder, default=None, help="default: RUN/export")
    ex.add_argument("--check-frames", type=int, default=20,
                    help="held-out frames of the parity check (0: none)")
    ex.set_defaults(handler=_export)
    cw = sub.add_parser("convert-weights", help="an ultralytics .pt you trust -> an eal "
                                                 ".safetensors (tensors only)")
    cw.add_argument("weights", help="the .pt file")
    cw.add_argument("--out", default=None, help="default: beside it, .safetensors")
    cw.add_argument("--trust", action="store_true",
                    help="required: you trust the file (reading a pickle can run code)")
    cw.set_defaults(handler=_convert_weights)
    d = sub.add_parser("diagnose", help="why methods rank as they do: what each round of "
                                        "every finished run under DIR selected, and (with "
                                        "--score-study) how each score ranks its frames")
    d.add_argument("dir")
    d.add_argument("--out", type=_folder, default=None, help="default: DIR/diagnostics")
    d.add_argument("--score-study", action="store_true",
                   help="re-render each run's candidates and rank them by every score "
                        "against the detector's real errors")
    d.add_argument("--study-score", default=None,
                   help="study only the runs of this score (default: every run)")
    d.add_argument("--round", type=int, default=1, help="the round whose candidates to study")
    d.add_argument("--confidences", type=float, nargs="+", default=[0.05, 0.1, 0.2, 0.3, 0.4])
    d.set_defaults(handler=_diagnose)
    from eal.robot_cli import add_robot_commands

    add_robot_commands(sub, _folder, _seed)
    args = parser.parse_args(argv)
    try:
        return args.handler(args)
    except EalError as err:
        print(f"eal: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # Ctrl-C: one line, not a traceback (runs and sweeps resume)
        print("eal: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
