"""Algorithm 1: R rounds of collection (T steps), selection (A annotations), retraining from
the initial weights, prediction refresh and evaluation, on one house.

The collection buffer holds one frame per visited state (frames seen from one state are the
same view) with the current model's predictions; selected frames move to the annotation
buffer once the oracle has labelled them.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from eal.agents import AGENTS, AgentContext
from eal.config import RunConfig
from eal.detections import Detections, flatten
from eal.detector import Detector, write_yolo_dataset
from eal.envs.protocol import Environment, GroundTruth
from eal.evaluation import class_entropy, f1_score
from eal.features import make_encoder
from eal.scoring import ScoringContext, score
from eal.selection import FrameObjects, select, stage_one
from eal.store import atomic_write_bytes, read_json, write_csv, write_json

__all__ = ["CollectionBuffer", "RoundLoop"]


@dataclass
class CollectionBuffer:
    """Frames (uint8 RGB), their flat states and current predictions; ``index`` maps a state
    to its frame id. Frame ids are stable: a frame keeps its id in both buffers."""

    frames: list[np.ndarray] = field(default_factory=list)
    states: list[int] = field(default_factory=list)
    predictions: list[Detections] = field(default_factory=list)
    index: dict[int, int] = field(default_factory=dict)

    def add(self, rgb: np.ndarray, state: int, prediction: Detections) -> int:
        frame = self.index.get(state)
        if frame is None:
            frame = len(self.frames)
            self.index[state] = frame
            self.frames.append(rgb)
            self.states.append(state)
            self.predictions.append(prediction)
        else:
            self.frames[frame], self.predictions[frame] = rgb, prediction
        return frame

    def __len__(self) -> int:
        return len(self.frames)


class RoundLoop:
    """One run of Algorithm 1.

    Args:
        config: the run's configuration.
        env: the adaptation house's environment.
        detector: a detector with its initial weights loaded (``detector.pretrain``).
        eval_frames, eval_truths: the held-out set.
        out: the run directory.
        oracle: labels frames by id (default: the environment's ground truth at the frame's
            state).
        progress: called with a line of text at each phase.
    """

    def __init__(self, config: RunConfig, env: Environment, detector: Detector,
                 eval_frames: np.ndarray, eval_truths: list[GroundTruth], out: Path, *,
                 oracle: Callable[[list[int]], list[GroundTruth]] | None = None,
                 progress: Callable[[str], None] = print) -> None:
        self.config = config
        self.env = env
        self.detector = detector
        self.eval_frames = eval_frames
        self.eval_truths = eval_truths
        self.out = Path(out)
        self.progress = progress
        self.rng = np.random.default_rng([config.seed, 0xEA1])
        self.buffer = CollectionBuffer()
        self.annotated: dict[int, GroundTruth] = {}
        self.truth_cache: dict[int, GroundTruth] = {}
        self.oracle = oracle or self._simulator_oracle
        self.visited = np.zeros((env.lattice.height, env.lattice.width), bool)
        self.trajectory: list[int] = []
        self.metrics: list[dict] = []
        self.class_ap = np.zeros(len(detector.class_names))
        # The paper's thresholds are for 640 px frames: scale them with the frame.
        scale = env.camera.width / 640
        self._discrepancy_kwargs = {"min_size": 24.0 * scale, "border": 16.0 * scale}
        self.encoder = make_encoder(config.resnet_weights, detector.detection_model,
                                    config.detector.model)
        ctx = AgentContext(lattice=env.lattice, camera=env.camera, visited=self.visited,
                           buffer_states=self._unannotated_states, feedback=self._feedback,
                           rng=np.random.default_rng([config.seed, 0xA6E]))
        agent_cls = AGENTS[config.agent]
        kwargs = ({"candidates": config.candidates, "kappa": config.kappa,
                   "n_estimators": config.forest_trees} if config.agent == "adaptive" else {})
        self.agent = agent_cls(ctx, **kwargs)

    # ------------------------------------------------------------------ helpers

    def _unannotated(self) -> list[int]:
        return [f for f in range(len(self.buffer)) if f not in self.annotated]

    def _unannotated_states(self) -> np.ndarray:
        return np.asarray([self.buffer.states[f] for f in self._unannotated()], np.int64)

    def _truths(self, frames: list[int]) -> list[GroundTruth]:
        """Ground truth of buffer frames, for the Oracle score only (never for agents)."""
        missing = [f for f in frames if f not in self.truth_cache]
        if missing:
            for f, t in zip(missing, self._simulator_oracle(missing), strict=True):
                self.truth_cache[f] = t
        return [self.truth_cache[f] for f in frames]

    def _scores(self, frames: list[int]) -> np.ndarray:
        """The configured score of the given buffer frames (discrepancy sees the whole
        buffer, since neighbours may be annotated frames)."""
        every = list(range(len(self.buffer)))
        ctx = ScoringContext(
            lattice=self.env.lattice, camera=self.env.camera, states=self.buffer.states,
            predictions=self.buffer.predictions, rng=self.rng,
            truths=self._truths(every) if self.config.score == "oracle" else None,
            class_ap=self.class_ap, discrepancy_kwargs=self._discrepancy_kwargs)
        values = score(self.config.score, ctx)
        return values[np.asarray(frames, np.int64)] if frames else np.zeros(0)

    def _feedback(self) -> np.ndarray:
        return self._scores(self._unannotated())

    def _simulator_oracle(self, frames: list[int]) -> list[GroundTruth]:
        here = self.env.state
        out = []
        for f in frames:
            self.env.teleport(self.buffer.states[f])
            out.append(self.env.ground_truth())
        self.env.teleport(here)
        return out

    def _objects(self, frames: list[int]) -> dict[int, FrameObjects]:
        preds = [self.buffer.predictions[f] for f in frames]
        feats = self.encoder.encode([self.buffer.frames[f] for f in frames],
                                    [p.boxes for p in preds])
        return {f: FrameObjects(p.classes, p.scores, x)
                for f, p, x in zip(frames, preds, feats, strict=True)}

    def _evaluate(self) -> tuple[float, np.ndarray]:
        m = self.detector.evaluate(list(self.eval_frames), self.eval_truths)
        self.class_ap = np.nan_to_num(m.ap50, nan=0.0)
        return m.map50, m.ap50

    # ------------------------------------------------------------------ the run

    def run(self, resume: bool = False) -> list[dict]:
        """Runs every round; with ``resume``, continues from the last finished round saved in
        the run directory (a partial round is redone, with the oracle's saved answers)."""
        cfg = self.config
        restored = self._restore() if resume else None
        if restored is None:
            obs = self.env.reset(seed=cfg.seed)
            t0 = time.perf_counter()
            map50, ap50 = self._evaluate()
            self._record(0, map50, ap50, [], float("nan"),
                         {"evaluate": time.perf_counter() - t0})
            self.progress(f"round 0: mAP50 {map50:.4f} (initial model)")
            self._save_weights(0)
            self._checkpoint(0, obs.state)
            first = 1
        else:
            last, obs = restored
            self.progress(f"resuming after round {last}")
            self._write_records()
            first = last + 1
        for r in range(first, cfg.rounds + 1):
            times: dict[str, float] = {}
            t = time.perf_counter()
            obs = self._collect(obs, r)
            times["collect"] = time.perf_counter() - t

            t = time.perf_counter()
            candidates = self._unannotated()
            scores = self._scores(candidates)
            pool, _ = stage_one(candidates, scores, list(self.annotated), cfg.annotations,
                                cfg.pool_factor)
            frames = sorted(set(pool.tolist()) | set(self.annotated))
            selection = select(candidates, scores, list(self.annotated), self._objects(frames),
                               cfg.annotations, pool_factor=cfg.pool_factor,
                               seed=int(self.rng.integers(2**63)))
            chosen = [int(f) for f in selection.selected]
            times["select"] = time.perf_counter() - t

            t = time.perf_counter()
            labels = self._answers(chosen)
            times["annotate"] = time.perf_counter() - t
            f1 = f1_score([self.buffer.predictions[f] for f in chosen], labels)
            for f, gt in zip(chosen, labels, strict=True):
                self.annotated[f] = gt
            self._write_selection(r, selection, chosen, labels, scores, candidates)

            t = time.perf_counter()
            data = self._write_annotations()
            self.progress(f"round {r}: retraining on {len(self.annotated)} annotated frames")
            self.detector.retrain(data, f"round{r:02d}")
            times["retrain"] = time.perf_counter() - t

            t = time.perf_counter()
            self.buffer.predictions = self.detector.predict(self.buffer.frames)
            self.agent.on_retrain()
            times["refresh"] = time.perf_counter() - t

            t = time.perf_counter()
            map50, ap50 = self._evaluate()
            times["evaluate"] = time.perf_counter() - t
            self._record(r, map50, ap50, labels, f1, times)
            self._save_weights(r)
            self._checkpoint(r, obs.state)
            self.progress(f"round {r}: mAP50 {map50:.4f}, {len(chosen)} frames annotated, "
                          f"F1 on them {f1:.3f}")
        return self.metrics

    # ------------------------------------------------------------------ persistence

    def _answers(self, frames: list[int]) -> list[GroundTruth]:
        """The oracle's labels of ``frames``: each answer is saved (atomically) as soon as it
        is given and never asked for again, also across an interruption."""
        folder = self.out / "oracle"
        answers: dict[int, GroundTruth] = {}
        for f in frames:
            path = folder / f"frame_{f:06d}.json"
            if path.exists():
                saved = read_json(path)
                answers[f] = GroundTruth(np.asarray(saved["boxes"], np.float32).reshape(-1, 4),
                                         np.asarray(saved["classes"], np.int64))
        missing = [f for f in frames if f not in answers]
        if missing:
            for f, gt in zip(missing, self.oracle(missing), strict=True):
                write_json(folder / f"frame_{f:06d}.json",
                           {"frame": f, "state": self.buffer.states[f], "boxes": gt.boxes,
                            "classes": gt.classes})
                answers[f] = gt
        return [answers[f] for f in frames]

    def _checkpoint(self, r: int, state: int) -> None:
        """Everything a resumed run needs, at the end of round ``r``: the buffer's states (the
        frames' references: they are re-rendered from them) and predictions, the annotated
        frames, the generators' states, the agent's state (weights: ``_save_weights``)."""
        import io

        boxes, classes, scores, offsets = flatten(self.buffer.predictions)
        probs = [p.probs for p in self.buffer.predictions]
        n_classes = len(self.detector.class_names)
        buf = io.BytesIO()
        np.savez_compressed(buf, boxes=boxes, classes=classes, scores=scores, offsets=offsets,
                            probs=np.concatenate([p if p is not None else
                                                  np.zeros((0, n_classes), np.float32)
                                                  for p in probs]).reshape(-1, n_classes)
                            if probs else np.zeros((0, n_classes), np.float32))
        atomic_write_bytes(self.out / "state" / f"predictions_{r:02d}.npz", buf.getvalue())
        write_json(self.out / "state" / f"round_{r:02d}.json", {
            "round": r, "env_state": state, "trajectory": self.trajectory,
            "buffer_states": self.buffer.states, "annotated": sorted(self.annotated),
            "visited": np.flatnonzero(self.visited).tolist(),
            "rng": self.rng.bit_generator.state, "agent": self.agent.state_dict(),
            "class_ap": self.class_ap, "metrics": self.metrics,
        })

    def _load_predictions(self, r: int) -> list[Detections] | None:
        path = self.out / "state" / f"predictions_{r:02d}.npz"
        if not path.exists():
            return None
        with np.load(path) as data:
            offsets = data["offsets"]
            if len(offsets) != len(self.buffer) + 1:
                return None
            return [Detections(data["boxes"][a:b], data["classes"][a:b], data["scores"][a:b],
                               data["probs"][a:b])
                    for a, b in itertools.pairwise(offsets)]

    def _restore(self):
        saved = sorted((self.out / "state").glob("round_*.json"))
        if not saved:
            return None
        state = read_json(saved[-1])
        r = int(state["round"])
        weights = self.out / "weights" / f"round_{r:02d}.pt"
        if r > 0:
            self.detector.load(weights)
        for s in state["buffer_states"]:
            obs = self.env.teleport(int(s))
            self.buffer.add(obs.rgb, obs.state, Detections.empty())
        saved_predictions = self._load_predictions(r)
        if saved_predictions is not None:
            self.buffer.predictions = saved_predictions
        elif len(self.buffer):
            self.buffer.predictions = self.detector.predict(self.buffer.frames)
        self.trajectory = [int(s) for s in state["trajectory"]]
        self.visited.flat[np.asarray(state["visited"], np.int64)] = True
        self.annotated = dict(zip(state["annotated"],
                                  self._answers([int(f) for f in state["annotated"]]),
                                  strict=True))
        self.class_ap = np.asarray(state["class_ap"], np.float64)
        self.metrics = state["metrics"]
        self.agent.load_state_dict(state["agent"])
        self.agent.on_retrain()  # may draw from self.rng (the random score): restore it after
        self.rng.bit_generator.state = state["rng"]
        return r, self.env.teleport(int(state["env_state"]))

    def _collect(self, obs, round_index: int):
        from tqdm.auto import tqdm

        lattice = self.env.lattice
        for _ in tqdm(range(self.config.steps), desc=f"round {round_index} collect",
                      leave=False, mininterval=1.0):
            action = self.agent.next_action(obs.state)
            obs = self.env.step(action).observation
            i, j, _, _ = lattice.state(obs.state)
            self.visited[i, j] = True
            self.trajectory.append(obs.state)
            pred = self.detector.predict([obs.rgb])[0]
            self.buffer.add(obs.rgb, obs.state, pred)
        return obs

    # ------------------------------------------------------------------ records

    def _record(self, r: int, map50: float, ap50: np.ndarray, labels: list[GroundTruth],
                f1: float, times: dict[str, float]) -> None:
        all_classes = np.concatenate([g.classes for g in self.annotated.values()]) \
            if self.annotated else np.zeros(0, np.int64)
        row = {
            "round": r, "map50": map50, "steps": r * self.config.steps,
            "buffer_frames": len(self.buffer), "annotated_frames": len(self.annotated),
            "object_annotations": sum(len(g) for g in labels),
            "object_annotations_total": len(all_classes),
            "class_entropy_bits": class_entropy(all_classes), "f1_annot": f1,
            **{f"time_{k}_s": v for k, v in times.items()},
        }
        self.metrics.append({**row, "ap50": ap50.tolist()})
        self._write_records()

    def _write_records(self) -> None:
        write_json(self.out / "metrics.json", {"class_names": self.detector.class_names,
                                               "rounds": self.metrics})
        write_csv(self.out / "metrics.csv", [{k: v for k, v in m.items() if k != "ap50"}
                                             for m in self.metrics])
        write_json(self.out / "trajectory.json", {"states": self.trajectory})

    def _write_selection(self, r, selection, chosen, labels, scores, candidates) -> None:
        lattice = self.env.lattice
        write_json(self.out / "selections" / f"round_{r:02d}.json", {
            "round": r,
            "selected": [{"frame": f, "state": list(lattice.state(self.buffer.states[f])),
                          "objects": len(g)} for f, g in zip(chosen, labels, strict=True)],
            "pool": [{"frame": int(f), "score": float(s), "cluster": int(c)}
                     for f, s, c in zip(selection.pool, selection.pool_scores,
                                        selection.clusters, strict=True)],
            "candidates": len(candidates), "score_method": self.config.score,
            "feature_encoder": self.encoder.source,
        })

    def _write_annotations(self) -> Path:
        frames = sorted(self.annotated)
        return write_yolo_dataset(self.out / "annotations",
                                  [self.buffer.frames[f] for f in frames],
                                  [self.annotated[f] for f in frames], self.detector.class_names,
                                  names=[f"frame{f:06d}" for f in frames])

    def _save_weights(self, r: int) -> None:
        if self.detector.weights is not None:
            dest = self.out / "weights" / f"round_{r:02d}.pt"
            atomic_write_bytes(dest, Path(self.detector.weights).read_bytes())
