"""The adaptation recipe against the paper's protocol, run by run: the same configurations
(score, agent, house, seed) of the CPU sweep with the recipe and in the two executions of the
paper's protocol (its ``eal repeat`` table), compared at round 1 and at the last round.

    python benches/adaptation_paired.py RECIPE_RUNS_CSV PROTOCOL_REPEAT_CSV [--out FILE.json]

RECIPE_RUNS_CSV is the ``runs.csv`` of ``eal report`` on the recipe's runs;
PROTOCOL_REPEAT_CSV the ``repeat.csv`` of ``eal repeat`` on the protocol's two executions
(docs/results-cpu/rerun/repeat/repeat.csv), each recipe run compared with both executions of
its configuration (two pairs a configuration and round), or the ``runs.csv`` of one
execution (docs/results-cpu/agents-rerun/runs.csv: one pair).

``--by-class RECIPE_TARGETS PROTOCOL_TARGETS`` (two ``benches/adaptation_targets.py``
results) adds the same configurations' gain split by class, paired where both results hold
a row of the configuration: what the classes the annotations show gain, how many held-out
classes the annotations miss and what those lose. After round 1 the two runs of a pair
select different frames, so their shown and missed classes are not the same set.
``--split-by-missed RECIPE_TARGETS`` splits the last round's pairs by whether the recipe's
run misses a held-out class (``final_by_missed``), which needs the recipe's rows only.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recipe", type=Path)
    parser.add_argument("protocol", type=Path)
    parser.add_argument("--by-class", type=Path, nargs=2, default=None,
                        metavar=("RECIPE_TARGETS", "PROTOCOL_TARGETS"))
    parser.add_argument("--split-by-missed", type=Path, default=None,
                        metavar="RECIPE_TARGETS")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()

    rows = list(csv.DictReader(args.protocol.open()))
    if rows and "round" in rows[0]:  # a runs.csv: one execution, a row a run and round
        protocol: dict[tuple, dict] = {}
        for r in rows:
            key = (r["method"], int(r["house"]), int(r["seed"]))
            protocol.setdefault(key, {})[f"map50_round{int(r['round'])}_a"] = r["map50"]
        executions = ("a",)
    else:
        protocol = {(r["method"], int(r["house"]), int(r["seed"])): r for r in rows}
        executions = ("a", "b")
    recipe: dict[tuple, dict[int, float]] = {}
    for r in csv.DictReader(args.recipe.open()):
        key = (r["method"], int(r["house"]), int(r["seed"]))
        recipe.setdefault(key, {})[int(r["round"])] = float(r["map50"])
    last = max(max(v) for v in recipe.values())
    pairs = []
    for key, by_round in sorted(recipe.items()):
        base = protocol.get(key)
        if base is None or last not in by_round:
            continue
        for k in (1, last):
            for execution in executions:
                pairs.append({"method": key[0], "house": key[1], "seed": key[2], "round": k,
                              "execution": execution, "recipe": by_round[k],
                              "protocol": float(base[f"map50_round{k}_{execution}"])})

    def summary(rows: list[dict]) -> dict:
        d = np.array([p["recipe"] - p["protocol"] for p in rows])
        return {"pairs": len(d), "mean": float(d.mean()), "min": float(d.min()),
                "max": float(d.max()), "recipe_higher": int((d > 0).sum())}

    result = {"configurations": len({(p["method"], p["house"], p["seed"]) for p in pairs}),
              "round1": summary([p for p in pairs if p["round"] == 1]),
              "final": summary([p for p in pairs if p["round"] == last]),
              "final_by_method": {m: summary([p for p in pairs if p["method"] == m
                                              and p["round"] == last])
                                  for m in sorted({p["method"] for p in pairs})},
              "pairs": pairs}
    if args.by_class is not None:
        result["by_class"] = by_class_pairs(*args.by_class)
    if args.split_by_missed is not None:
        rows_by_key = _per_run_rows(args.split_by_missed)
        groups: dict[str, list[dict]] = {"none_missed": [], "some_missed": []}
        for p in pairs:
            if p["round"] != last:
                continue
            row = rows_by_key.get((p["method"], p["house"], p["seed"]))
            if row is None:
                raise SystemExit(f"paired: {args.split_by_missed} has no row of "
                                 f"{p['method']}, house {p['house']}, seed {p['seed']}")
            groups["some_missed" if row["missed_classes"] > 0 else "none_missed"].append(p)
        result["final_by_missed"] = {k: summary(v) if v else None for k, v in groups.items()}
    print(json.dumps({k: v for k, v in result.items() if k != "pairs"}, indent=1))
    if args.out:
        args.out.write_text(json.dumps(result, indent=1) + "\n")


def _per_run_rows(path: Path) -> dict[tuple, dict]:
    """The ``per_run`` rows of a ``benches/adaptation_targets.py`` result, by (method, house,
    seed)."""
    return {(r["method"], r["house"], r["seed"]): r
            for r in json.loads(path.read_text())["per_run"]}


def by_class_pairs(recipe_targets: Path, protocol_targets: Path) -> dict:
    """The per-run rows of two targets results (``per_run``), paired by (method, house, seed):
    the mean and range of the recipe's minus the protocol's shown-class gain, the mean number
    of missed held-out classes of each, and each one's mean missed-class loss over its runs
    that miss one."""
    recipe, protocol = _per_run_rows(recipe_targets), _per_run_rows(protocol_targets)
    keys = sorted(recipe.keys() & protocol.keys())
    if not keys:
        raise SystemExit(f"paired: {recipe_targets} and {protocol_targets} share no "
                         f"configuration")

    def mean(values: list) -> float | None:
        kept = [v for v in values if v is not None]
        return float(np.mean(kept)) if kept else None

    shown = [(recipe[k]["shown_class_gain"], protocol[k]["shown_class_gain"]) for k in keys]
    d = np.array([a - b for a, b in shown if a is not None and b is not None])
    return {"configurations": len(keys),
            "shown_class_gain": {"recipe": mean([a for a, _ in shown]),
                                 "protocol": mean([b for _, b in shown]), "pairs": len(d),
                                 "mean_difference": float(d.mean()) if len(d) else None,
                                 "min_difference": float(d.min()) if len(d) else None,
                                 "max_difference": float(d.max()) if len(d) else None,
                                 "recipe_higher": int((d > 0).sum())},
            "missed_classes": {side: float(np.mean([rows_[k]["missed_classes"] for k in keys]))
                               for side, rows_ in (("recipe", recipe), ("protocol", protocol))},
            "missed_class_loss": {side: mean([rows_[k]["missed_class_loss"] for k in keys])
                                  for side, rows_ in (("recipe", recipe),
                                                      ("protocol", protocol))}}


if __name__ == "__main__":
    main()
