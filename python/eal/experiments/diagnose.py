"""Why a method ranks where it does: what each round selected, where the agent went, and how
well each score ranks the frames of a buffer by the detector's real errors.

Two kinds of measurement, both read from finished run folders:

- :func:`selection_diagnostics` (files only, no rendering): per round, the fraction of
  candidates scoring above 0, how much of the stage-1 pool was filled by ties at zero, where
  the selected frames come from (the round that collected them, their distance to earlier
  annotations, how many are empty, how many objects of the classes the initial detector was
  weakest on) and how much of the house the agent has seen.
- :func:`score_study` (renders the buffer again): for the frames a round ranked, each score
  computed from the same predictions, against each frame's detection errors at IoU 0.5
  (missed plus false boxes) read from the simulator's ground truth, at several confidence
  thresholds and Prediction Discrepancy region settings. It answers whether a score points
  at the frames the detector gets wrong, apart from the noise of retraining.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from eal.errors import InputError
from eal.evaluation import annotated_split
from eal.experiments.run_files import checked_run_files, house_lattice, run_json
from eal.experiments.score_study import STUDY_COLUMNS, score_study
from eal.files import atomic_write_bytes, markdown_text, write_csv
from eal.run_dir import RunDir

__all__ = ["collection_figure", "diagnose", "selection_diagnostics"]


def selection_diagnostics(run_dir: str | Path, *, weak_fraction: float = 1 / 3,
                          lattice=None) -> list[dict]:
    """Per round ``r >= 1`` of a finished suite run, what its selection took.

    Args:
        run_dir: a run folder (``config.json``, ``metrics.json``, ``trajectory.json``,
            ``selections/``, ``oracle/``).
        weak_fraction: the share of classes, weakest first by round-0 AP50 on the held-out
            set (classes present there), counted as "weak".
        lattice: the house's :class:`eal.Lattice`; by default built from the suite house.

    Returns:
        One dict per round with: ``round``; ``candidates``; ``score_nonzero_fraction`` (of
        the candidates); ``pool_zero_fraction`` (of the stage-1 pool of 3A, frames whose
        score is <= 0, i.e. taken by the tie rule); ``from_this_round`` (fraction of the
        selected frames collected in this round); ``age_rounds`` (mean rounds between
        collection and selection); ``empty_fraction`` (selected frames without an object);
        ``objects_mean``; ``weak_class_share`` (of the selected objects, the share of weak
        classes; NaN without objects); ``distance_to_annotated_m`` (mean over selected
        frames of the distance, in metres on the 25 cm grid, to the nearest cell annotated
        in an earlier round; NaN in round 1); ``coverage`` (fraction of the house's
        reachable cells the trajectory has stood on by the end of the round);
        ``unannotated_classes`` (classes of the held-out set, those with a round-0 AP50, of
        which no annotation up to this round holds an object); ``ap50_change_annotated`` and
        ``ap50_change_unannotated`` (the mean change of AP50 from round 0 to this round's
        retrained detector over the held-out classes the annotations so far hold, and over
        the others; NaN when a group is empty or the round has no AP50): retrained from its
        initial weights, a detector gains on what it is shown and forgets the rest, and the
        two say how much of each a selection made.
    """
    run_dir = Path(run_dir)
    config = run_json(RunDir(run_dir).config_file)
    if config.get("env", "house") != "house":
        raise InputError("diagnose: selection diagnostics need a suite (house) run")
    metrics = run_json(RunDir(run_dir).metrics_json)["rounds"]
    trajectory = run_json(RunDir(run_dir).trajectory_file)["states"]
    lattice = house_lattice(int(config["house"])) if lattice is None else lattice
    cells = lattice.states_of(np.asarray(trajectory, np.int64))[:, :2] if trajectory \
        else np.zeros((0, 2), np.int64)
    reachable_cells = int(np.asarray(lattice.reachable).sum())  # (H, W) bool
    ap0 = np.asarray(metrics[0].get("ap50") or [], np.float64)
    present = np.flatnonzero(np.isfinite(ap0))
    n_weak = max(1, round(weak_fraction * len(present))) if len(present) else 0
    weak = set(present[np.argsort(ap0[present], kind="stable")[:n_weak]].tolist())

    from eal.envs.house.generator import GRID

    # The buffer's size after each round: frame ids below it were collected by then.
    round_ends = np.array([int(x["buffer_frames"]) for x in metrics[1:]], np.int64)
    rows, annotated_cells = [], np.zeros((0, 2), np.float64)
    annotated_classes: set[int] = set()
    for m in metrics[1:]:
        r = int(m["round"])
        sel = run_json(RunDir(run_dir).selection(r))
        selected = sel["selected"]
        frames = np.array([s["frame"] for s in selected], np.int64)
        collected = np.searchsorted(round_ends, frames, side="right") + 1
        here = np.array([s["state"][:2] for s in selected], np.float64).reshape(-1, 2)
        if len(annotated_cells) and len(here):
            gaps = np.linalg.norm(here[:, None, :] - annotated_cells[None, :, :], axis=2)
            distance = float(gaps.min(axis=1).mean() * GRID)
        else:
            distance = float("nan")
        classes: list[int] = []
        for f in frames:
            path = RunDir(run_dir).oracle_answer(int(f))
            if path.exists():
                classes.extend(int(c) for c in run_json(path)["classes"])
        annotated_classes.update(classes)
        shown, unshown = annotated_split(ap0, annotated_classes)
        ap = np.asarray(m.get("ap50") or [], np.float64)
        objects = np.array([s["objects"] for s in selected], np.int64)
        pool = np.array([p["score"] for p in sel.get("pool", [])], np.float64)
        steps = int(m["steps"])
        seen = {tuple(c) for c in cells[:steps].tolist()}
        rows.append({
            "round": r, "candidates": int(sel["candidates"]),
            "score_nonzero_fraction": m.get("score_nonzero_fraction"),
            "pool_zero_fraction": float(np.mean(pool <= 0)) if len(pool) else float("nan"),
            "from_this_round": float(np.mean(collected == r)) if len(frames) else float("nan"),
            "age_rounds": float(np.mean(r - collected)) if len(frames) else float("nan"),
            "empty_fraction": float(np.mean(objects == 0)) if len(objects) else float("nan"),
            "objects_mean": float(objects.mean()) if len(objects) else float("nan"),
            "weak_class_share": (float(np.mean([c in weak for c in classes]))
                                 if classes else float("nan")),
            "distance_to_annotated_m": distance,
            "coverage": len(seen) / max(1, reachable_cells),
            "unannotated_classes": len(unshown),
            "ap50_change_annotated": _mean_change(ap, ap0, shown),
            "ap50_change_unannotated": _mean_change(ap, ap0, unshown),
        })
        annotated_cells = np.concatenate([annotated_cells, here])
    return rows


def _mean_change(ap: np.ndarray, ap0: np.ndarray, classes: list[int]) -> float:
    """Mean of ``ap - ap0`` over ``classes`` (float64 ``(C,)`` AP50 vectors, NaN for a class
    absent from the held-out set); NaN when ``classes`` is empty or ``ap`` lacks them."""
    if not classes or len(ap) <= max(classes):
        return float("nan")
    change = ap[classes] - ap0[classes]
    return float(change.mean()) if np.isfinite(change).all() else float("nan")


_SELECTION_COLUMNS = ("score_nonzero_fraction", "pool_zero_fraction", "from_this_round",
                      "age_rounds", "empty_fraction", "objects_mean", "weak_class_share",
                      "distance_to_annotated_m", "coverage", "unannotated_classes",
                      "ap50_change_annotated", "ap50_change_unannotated")


def _mean(values: list) -> float:
    finite = [float(v) for v in values if v is not None and np.isfinite(float(v))]
    return float(np.mean(finite)) if finite else float("nan")


def _cell(value: float) -> str:
    return "" if not np.isfinite(value) else f"{value:.3f}"


def diagnose(root: str | Path, out: str | Path | None = None, *, study: bool = False,
             study_score: str | None = None, round_index: int = 1,
             confidences: Sequence[float] = (0.05, 0.1, 0.2, 0.3, 0.4),
             progress: Callable[[str], None] = print) -> Path:
    """Diagnostics of every finished suite run under ``root``, written to ``out`` (default
    ``root/diagnostics``): ``selection.csv`` (a row per run and round), ``score_study.csv``
    (with ``study``: a row per run, score, confidence and region setting; on the runs of
    ``study_score`` only when given) and ``diagnostics.md``, the means per method and round
    and per score and setting. Returns the Markdown file's path."""
    from eal.experiments.runs import find_runs
    from eal.method_names import method_name

    if not Path(root).is_dir():  # a report's runs.csv lacks what a run folder holds
        raise InputError(f"diagnose: {str(root)!r} is not a folder of runs (diagnose reads "
                         "each run's annotations and collections, not a report's table)")
    # A replay run's agent is its trajectory choice (eal.run_dir.method_of); the rest are
    # suite runs.
    runs = [r for r in find_runs(Path(root)) if " / replay" not in r.method]
    if not runs:
        raise InputError(f"diagnose: no finished suite run under {str(root)!r}")
    out = Path(out) if out is not None else Path(root) / "diagnostics"
    out.mkdir(parents=True, exist_ok=True)
    lattices: dict[int, object] = {}
    selection_rows = []
    for run in runs:
        lattice = lattices.setdefault(run.house, house_lattice(run.house))
        with checked_run_files(run.path):
            for row in selection_diagnostics(run.path, lattice=lattice):
                selection_rows.append({"method": run.method, "house": run.house,
                                       "seed": run.seed, **row})
    write_csv(out / "selection.csv", selection_rows)

    lines = ["# eal diagnostics", "",
             f"{len(runs)} finished runs under `{root}`. Means over runs (houses and seeds "
             "pooled); `selection.csv` has every run.", "",
             "## What each round selected", "",
             "| method | round | " + " | ".join(_SELECTION_COLUMNS) + " |",
             "| --- | --- | " + " | ".join("---" for _ in _SELECTION_COLUMNS) + " |"]
    for method in sorted({r["method"] for r in selection_rows}):
        mine = [r for r in selection_rows if r["method"] == method]
        for rnd in sorted({r["round"] for r in mine}):
            at = [r for r in mine if r["round"] == rnd]
            lines.append(f"| {markdown_text(method_name(method))} | {rnd} | " + " | ".join(
                _cell(_mean([r[c] for r in at])) for c in _SELECTION_COLUMNS) + " |")

    blocks: dict[tuple[int, int], list] = {}
    for run in runs:
        blocks.setdefault((run.house, run.seed), []).append(run)
    shown = [(key, members) for key, members in sorted(blocks.items()) if len(members) > 1]
    if shown:
        (house, seed), members = shown[0]
        members = sorted(members, key=lambda r: r.method)
        figure = collection_figure([r.path for r in members], out / "collection.png",
                                   labels=[method_name(r.method) for r in members])
        lines += ["", f"## The first frame each method selected, rounds 1-4 (house {house}, "
                  f"seed {seed}; the paper's Figure 4)", "", f"![collected frames]"
                  f"({figure.name})"]

    if study:
        studied = [r for r in runs if study_score is None or
                   r.method.split(" / ")[0] == study_score]
        if not studied:
            raise InputError(f"diagnose: no finished run of score {study_score!r} to study")
        study_rows = []
        for k, run in enumerate(studied, 1):
            progress(f"score study {k}/{len(studied)}: {run.path.name}")
            with checked_run_files(run.path):
                rows = score_study(run.path, round_index=round_index,
                                   confidences=confidences, progress=progress)
            for row in rows:
                study_rows.append({"run": run.path.name, "house": run.house,
                                   "seed": run.seed, **row})
        write_csv(out / "score_study.csv", study_rows)
        lines += ["", f"## How each score ranks round {round_index}'s candidates", "",
                  f"On {len(studied)} runs' buffers, re-rendered with their ground truth; "
                  "errors are missed objects plus false boxes at IoU 0.5; the pool is the "
                  "top 3A by the score. Discrepancy's min size / border are in 640 px units.",
                  "", "| score | conf | min size / border | " + " | ".join(STUDY_COLUMNS)
                  + " |", "| --- | --- | --- | " + " | ".join("---" for _ in STUDY_COLUMNS)
                  + " |"]
        def setting(r: dict) -> tuple:
            return r["score"], r["conf"], r["min_size"], r["border"]

        keys = sorted({setting(r) for r in study_rows},
                      key=lambda k: (k[1], k[0], -1.0 if k[2] is None else -k[2]))
        for key in keys:
            name, conf, size, border = key
            at = [r for r in study_rows if setting(r) == key]
            region = "" if size is None else f"{size:g} / {border:g}"
            lines.append(f"| {markdown_text(name)} | {conf:g} | {region} | " + " | ".join(
                _cell(_mean([r[c] for r in at])) for c in STUDY_COLUMNS) + " |")
    report = out / "diagnostics.md"
    atomic_write_bytes(report, ("\n".join(lines) + "\n").encode())
    return report


def collection_figure(run_dirs: Sequence[str | Path], path: str | Path, *,
                      rounds: int = 4, labels: Sequence[str] | None = None) -> Path:
    """The paper's Figure 4 for one house and seed: a row per run (one method each), the
    first frame its selection took in each of the first ``rounds`` rounds, with the oracle's
    boxes and class names drawn. Frames come from the run's annotation images; a round the
    run does not have stays blank. Writes a PNG at ``path`` and returns it."""
    import cv2
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run_dirs = [Path(d) for d in run_dirs]
    if not run_dirs:
        raise InputError("diagnose: collection_figure needs at least one run")
    labels = [d.name for d in run_dirs] if labels is None else list(labels)
    rounds = max(1, min(rounds, max(len(run_json(RunDir(d).metrics_json)["rounds"]) - 1
                                    for d in run_dirs)))
    fig, axes = plt.subplots(len(run_dirs), rounds, figsize=(2.4 * rounds, 2.5 * len(run_dirs)),
                             squeeze=False)
    for row, (run_dir, label) in enumerate(zip(run_dirs, labels, strict=True)):
        names = run_json(RunDir(run_dir).metrics_json).get("class_names", [])
        for r in range(1, rounds + 1):
            ax = axes[row][r - 1]
            ax.set_xticks([])
            ax.set_yticks([])
            if row == 0:
                ax.set_title(f"round {r}", fontsize=9)
            if r == 1:
                ax.set_ylabel(label, fontsize=9)
            selection = RunDir(run_dir).selection(r)
            if not selection.exists() or not run_json(selection)["selected"]:
                continue
            frame = int(run_json(selection)["selected"][0]["frame"])
            image = cv2.imread(str(RunDir(run_dir).annotation_image(frame)))
            if image is None:
                continue
            ax.imshow(cv2.cvtColor(image, cv2.COLOR_BGR2RGB))
            answer = RunDir(run_dir).oracle_answer(frame)
            truth = run_json(answer) if answer.exists() else {"boxes": [], "classes": []}
            for (x0, y0, x1, y1), c in zip(truth["boxes"], truth["classes"], strict=True):
                ax.add_patch(plt.Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, lw=1,
                                           color="yellow"))
                name = names[int(c)] if int(c) < len(names) else str(c)
                ax.text(x0, y0, name, fontsize=5, color="black",
                        bbox={"facecolor": "yellow", "pad": 0.5, "lw": 0})
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
