"""The ``eal`` command line."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from eal.errors import EalError

__all__ = ["main"]


def _run(args: argparse.Namespace) -> int:
    from eal.config import load_config
    from eal.run import resume, run

    if args.resume is not None:
        metrics = resume(Path(args.resume))
        print(f"mAP50: round 0 {metrics[0]['map50']:.4f} -> round {metrics[-1]['round']} "
              f"{metrics[-1]['map50']:.4f}")
        return 0
    overrides = {"score": args.score, "agent": args.agent, "house": args.house,
                 "seed": args.seed, "surrogate": args.surrogate}
    config = load_config(args.preset, args.config, overrides)
    if args.model is not None:
        from dataclasses import replace

        config = replace(config, detector=replace(config.detector, model=args.model))
    out = Path(args.out) if args.out else Path("runs") / (
        f"{args.preset}-{config.score}-{config.agent}-h{config.house}-s{config.seed}")
    metrics = run(config, out)
    first, last = metrics[0]["map50"], metrics[-1]["map50"]
    print(f"mAP50: round 0 {first:.4f} -> round {metrics[-1]['round']} {last:.4f}")
    return 0


def _sweep(args: argparse.Namespace) -> int:
    from eal.experiments.sweep import load_sweep, run_sweep

    spec = load_sweep(args.config, args.preset)
    dirs = run_sweep(spec, Path(args.out), executor=args.executor, workers=args.workers,
                     address=args.address)
    print(f"{len(dirs)} runs in {args.out}; aggregate them with: eal report {args.out}")
    return 0


def _report(args: argparse.Namespace) -> int:
    from eal.experiments.report import make_report

    path = make_report(Path(args.dir), Path(args.out) if args.out else None,
                       repetitions=args.repetitions, seed=args.seed)
    print(path)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="eal", description="Embodied active learning for "
                                     "object detection under navigation and annotation budgets.")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("run", help="one run of Algorithm 1 on a house of the embedded suite")
    p.add_argument("--preset", default="quick", help="quick (a 2-core CPU) or paper")
    p.add_argument("--config", default=None, help="a .json or .toml file of settings")
    p.add_argument("--score", default=None,
                   help="discrepancy, count, entropy, random or oracle")
    p.add_argument("--agent", default=None, help="adaptive, frontier, sweep or random")
    p.add_argument("--surrogate", default=None,
                   help="the Adaptive agent's forest: sklearn (default) or rust")
    p.add_argument("--model", default=None, help="a yaml name (yolov5nu.yaml, ...) or a .pt")
    p.add_argument("--house", type=int, default=None, help="adaptation house seed")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--out", default=None, help="the run directory")
    p.add_argument("--resume", default=None, metavar="DIR",
                   help="continue the interrupted run in DIR (its config.json)")
    p.set_defaults(handler=_run)
    w = sub.add_parser("sweep", help="scores x agents x houses x seeds x models, resumable")
    w.add_argument("--config", required=True, help="the sweep file (.toml or .json)")
    w.add_argument("--preset", default="quick")
    w.add_argument("--out", required=True, help="the sweep's folder")
    w.add_argument("--executor", default="local", choices=["local", "ray"])
    w.add_argument("--workers", type=int, default=None, help="local processes")
    w.add_argument("--address", default=None, help="a Ray cluster (default: a local one)")
    w.set_defaults(handler=_sweep)
    r = sub.add_parser("report", help="IQM curves, Table I and probabilities of improvement "
                                      "of every finished run under DIR")
    r.add_argument("dir")
    r.add_argument("--out", default=None, help="default: DIR/report")
    r.add_argument("--repetitions", type=int, default=50_000, help="bootstrap replicates")
    r.add_argument("--seed", type=int, default=0)
    r.set_defaults(handler=_report)
    args = parser.parse_args(argv)
    try:
        return args.handler(args)
    except EalError as err:
        print(f"eal: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
