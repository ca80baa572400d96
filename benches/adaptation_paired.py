"""The adaptation recipe against the paper's protocol, run by run: the same configurations
(score, agent, house, seed) of the CPU sweep with the recipe and in the two executions of the
paper's protocol (its ``eal repeat`` table), compared at round 1 and at the last round.

    python benches/adaptation_paired.py RECIPE_RUNS_CSV PROTOCOL_REPEAT_CSV [--out FILE.json]

RECIPE_RUNS_CSV is the ``runs.csv`` of ``eal report`` on the recipe's runs;
PROTOCOL_REPEAT_CSV the ``repeat.csv`` of ``eal repeat`` on the protocol's two executions
(docs/results-cpu/rerun/repeat/repeat.csv), each recipe run compared with both executions of
its configuration (two pairs a configuration and round), or the ``runs.csv`` of one
execution (docs/results-cpu/agents-rerun/runs.csv: one pair).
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
    print(json.dumps({k: v for k, v in result.items() if k != "pairs"}, indent=1))
    if args.out:
        args.out.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
