"""Collection on the real-robot path (paper §V): recorded trajectories, chosen by a
trajectory agent (:mod:`eal.agents.trajectories`) and replayed into the buffer (the
:class:`eal.loop.collector.Collector` of the replay backend).

Each round the agent appends ``trajectories`` stored trajectories, one at a time (paper:
R = 5 rounds of 10 trajectories of T = 200 steps, A = 20). Consecutive frames of a trajectory
overlap by homography (ORB + RANSAC), which gives Prediction Discrepancy its pairs and
regions. The oracle is the dataset's labels, or OWLv2 proposals that a person corrects
(:mod:`eal.oracle`, :mod:`eal.review`).
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np

from eal.agents.trajectories import TRAJECTORY_AGENTS, SurrogateTrajectories
from eal.config import RunConfig
from eal.detections import Detections
from eal.envs.protocol import GroundTruth
from eal.envs.replay import ReplayDataset, ReplayEnv
from eal.errors import InputError
from eal.files import write_json
from eal.frames import FrameStore
from eal.loop.buffer import CollectionBuffer
from eal.loop.collector import SharedView
from eal.overlap import homography_regions
from eal.prediction_discrepancy import paper_thresholds
from eal.run_dir import RunDir
from eal.scoring import ScoringContext

__all__ = ["TrajectoryReplay"]


class TrajectoryReplay(SharedView):
    """Recorded trajectories replayed, chosen by ``config.agent`` (``adaptive``: the summed
    UCB of the paper; ``random``).

    Args:
        config: the run's configuration (``trajectories`` per round, ``kappa``,
            ``forest_trees``, ``surrogate``).
        dataset: the loaded replay dataset.
    """

    def __init__(self, config: RunConfig, dataset: ReplayDataset) -> None:
        if config.agent not in TRAJECTORY_AGENTS:
            raise InputError(f"replay: agent {config.agent!r} does not choose trajectories; "
                             f"the replay path's agents are {sorted(TRAJECTORY_AGENTS)}")
        self.config = config
        self.dataset = dataset
        self.where = f"replay {Path(config.data or '').name}"
        self.agent_name = "replay" if config.agent == "adaptive" else f"replay-{config.agent}"
        self.env = ReplayEnv(dataset)
        self.lattice = dataset.lattice
        self.chosen: list[int] = []
        self.picks: list[dict] = []
        self.frame_refs: list[tuple[int, int]] = []  # buffer frame -> (trajectory, step)
        self._pairs: list[np.ndarray] = []
        self._regions_a: list[np.ndarray] = []
        self._regions_b: list[np.ndarray] = []
        self.skipped_pairs = 0
        self._discrepancy_kwargs = paper_thresholds(dataset.camera.width)
        rng = np.random.default_rng([config.seed, 0xA6E])
        if config.agent == "adaptive":
            self.agent = SurrogateTrajectories(
                rng, self.lattice.features,
                lambda t: self.lattice.states(self.dataset.trajectories[t].poses), self._seen,
                kappa=config.kappa, surrogate=config.surrogate,
                forest_trees=config.forest_trees)
        else:
            self.agent = TRAJECTORY_AGENTS[config.agent](rng)

    def make_buffer(self, run_dir: RunDir) -> CollectionBuffer:
        # The recorded frames are read from the dataset when needed, never copied.
        return CollectionBuffer(frames=FrameStore(reader=self.dataset.read_frame))

    def _seen(self) -> tuple[np.ndarray, np.ndarray]:
        """The buffer's unannotated states and their scores (none scored when there are
        none: the random score draws from the run's generator)."""
        shared = self._shared
        frames = shared.unannotated()
        if not frames:
            return np.zeros(0, np.int64), np.zeros(0)
        states = np.asarray([shared.buffer.states[f] for f in frames], np.int64)
        return states, shared.scores(frames)

    def begin(self) -> None:
        """Nothing: a replay starts from no trajectory."""

    def collect(self, round_index: int) -> None:
        from tqdm.auto import tqdm

        for _ in tqdm(range(self.config.trajectories), desc=f"round {round_index} replay",
                      leave=False):
            left = [t for t in range(len(self.dataset.trajectories)) if t not in self.chosen]
            if not left:
                self._shared.progress(f"round {round_index}: every stored trajectory is used")
                break
            pick, value = self.agent.choose(left)
            self.picks.append({"round": round_index, "trajectory": pick,
                               "name": self.dataset.trajectories[pick].name,
                               "value": value, "candidates": len(left)})
            self._append(pick, predict=True)

    def _append(self, t: int, predict: bool, overlaps: bool = True) -> None:
        """Replays trajectory ``t`` into the buffer (frames read from disk)."""
        shared = self._shared
        trajectory = self.dataset.trajectories[t]
        first = len(shared.buffer)
        obs = self.env.reset(t)
        for k in range(len(trajectory)):
            if k:
                obs = self.env.step().observation
            pred = shared.detector.predict([obs.rgb])[0] if predict else Detections.empty()
            shared.buffer.add(obs.rgb, obs.state, pred, key=(t, k), ref=trajectory.frames[k])
            self.frame_refs.append((t, k))
        self.chosen.append(t)
        if overlaps:
            pairs = np.array([(first + k, first + k + 1) for k in range(len(trajectory) - 1)],
                             np.int64).reshape(-1, 2)
            kept, ra, rb, _, skipped = homography_regions(shared.buffer.frames, pairs)
            self._add_overlaps(kept, ra, rb)
            self.skipped_pairs += skipped

    def _add_overlaps(self, pairs: np.ndarray, ra: np.ndarray, rb: np.ndarray) -> None:
        self._pairs.append(np.asarray(pairs, np.int64).reshape(-1, 2))
        self._regions_a.append(np.asarray(ra, np.float64).reshape(-1, 4))
        self._regions_b.append(np.asarray(rb, np.float64).reshape(-1, 4))

    def overlaps(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The consecutive frame pairs that matched, and their regions in each frame."""
        if not self._pairs:
            return np.zeros((0, 2), np.int64), np.zeros((0, 4)), np.zeros((0, 4))
        return (np.concatenate(self._pairs), np.concatenate(self._regions_a),
                np.concatenate(self._regions_b))

    def scoring_context(self) -> ScoringContext:
        shared = self._shared
        return ScoringContext(lattice=None, camera=self.dataset.camera,
                              states=shared.buffer.states,
                              predictions=shared.buffer.predictions, rng=shared.rng,
                              discrepancy_kwargs=self._discrepancy_kwargs,
                              overlaps=self.overlaps())

    def ground_truth(self, frames: list[int]) -> list[GroundTruth]:
        out = []
        for f in frames:
            t, k = self.frame_refs[f]
            labels = self.dataset.trajectories[t].labels[k]
            if labels is None:
                raise InputError(f"replay: trajectory {self.dataset.trajectories[t].name!r} "
                                 f"step {k} has no labels; use the OWLv2 oracle "
                                 f"(--oracle owl) or label the dataset")
            out.append(labels)
        return out

    def frame_record(self, frame: int) -> dict:
        t, k = self.frame_refs[frame]
        return {"trajectory": self.dataset.trajectories[t].name, "step": k,
                "state": self.lattice.coords([self._shared.buffer.states[frame]])[0].tolist()}

    def steps_done(self, round_index: int) -> int:
        return sum(len(self.dataset.trajectories[t]) for t in self.chosen)

    def after_retrain(self) -> None:
        """Nothing: the agent refits its forest at each choice."""

    def state(self) -> dict:
        pairs, ra, rb = self.overlaps()
        return {"chosen": self.chosen, "picks": self.picks, "skipped_pairs": self.skipped_pairs,
                "overlap_pairs": pairs, "regions_a": ra, "regions_b": rb,
                "agent_rng": self.agent.state_dict()["rng"]}

    def state_problem(self, state: dict) -> str | None:
        return None

    def restore_buffer(self, state: dict) -> None:
        for t in state["chosen"]:
            self._append(int(t), predict=False, overlaps=False)
        self._add_overlaps(np.asarray(state["overlap_pairs"], np.int64),
                           np.asarray(state["regions_a"], np.float64),
                           np.asarray(state["regions_b"], np.float64))

    def restore(self, state: dict) -> None:
        self.picks = list(state["picks"])
        self.skipped_pairs = int(state["skipped_pairs"])
        self.agent.load_state_dict({"rng": state["agent_rng"]})

    def write_records(self, run_dir: RunDir) -> None:
        write_json(run_dir.trajectories_file,
                   {"picks": self.picks, "skipped_overlaps": self.skipped_pairs})

    def draw_map(self, plt, annotated: Iterable[int]):
        """The replayed trajectories in pick order (world x, y) with the annotated frames
        (``replay_map.png``)."""
        annotated = list(annotated)
        fig, ax = plt.subplots(figsize=(6, 5))
        cmap = plt.get_cmap("viridis")
        for order, t in enumerate(self.chosen):
            poses = self.dataset.trajectories[t].poses
            ax.plot(poses[:, 0], poses[:, 1], lw=1,
                    color=cmap(order / max(len(self.chosen), 1)),
                    label="replayed (first to last)" if order == 0 else None)
        if annotated:
            refs = [self.frame_refs[f] for f in annotated]
            xy = np.array([self.dataset.trajectories[t].poses[k, :2] for t, k in refs])
            ax.scatter(xy[:, 0], xy[:, 1], marker="*", s=80, color="gold", edgecolor="k",
                       zorder=3, label="annotated frames")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_aspect("equal")
        ax.legend(loc="upper right", fontsize=8)
        fig.tight_layout()
        return "replay_map.png", fig
