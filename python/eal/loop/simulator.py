"""Algorithm 1 in a simulator: an agent walks the house's lattice for T steps a round."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from eal.agents import AGENTS, AgentContext
from eal.config import RunConfig
from eal.consistency import paper_thresholds
from eal.detections import Detections
from eal.detector import Detector
from eal.envs.protocol import Environment, GroundTruth
from eal.frames import FrameStore
from eal.loop.buffer import CollectionBuffer
from eal.loop.rounds import ActiveLearningRounds
from eal.scoring import ScoringContext
from eal.store import write_json

__all__ = ["RoundLoop"]


class RoundLoop(ActiveLearningRounds):
    """Algorithm 1 in a simulator: an agent walks the house's lattice for T steps a round.

    Args:
        config: the run's configuration.
        env: the adaptation house's environment.
        where: the house in words, for figures (default ``house N``).
        detector, eval_frames, eval_truths, out, oracle, progress: as
            :class:`ActiveLearningRounds` takes them (the default oracle is the environment's
            ground truth at the frame's state).
    """

    def __init__(self, config: RunConfig, env: Environment, detector: Detector,
                 eval_frames: np.ndarray, eval_truths: list[GroundTruth], out: Path, *,
                 oracle: Callable[[list[int]], list[GroundTruth]] | None = None,
                 progress: Callable[[str], None] = print, where: str | None = None) -> None:
        super().__init__(config, detector, eval_frames, eval_truths, out, oracle=oracle,
                         progress=progress)
        self.env = env
        self._where = where or f"house {config.house}"
        # Frames on disk, never all in memory (a paper-budget run collects ~4,000 of 640 px).
        self.buffer = CollectionBuffer(frames=FrameStore(self.out / "frames"))
        self.visited = np.zeros((env.lattice.height, env.lattice.width), bool)
        self.trajectory: list[int] = []
        self._state = 0
        self._discrepancy_kwargs = paper_thresholds(env.camera.width)
        ctx = AgentContext(lattice=env.lattice, camera=env.camera, visited=self.visited,
                           buffer_states=self._unannotated_states, feedback=self._feedback,
                           rng=np.random.default_rng([config.seed, 0xA6E]))
        agent_cls = AGENTS[config.agent]
        kwargs = ({"candidates": config.candidates, "kappa": config.kappa,
                   "n_estimators": config.forest_trees, "surrogate": config.surrogate}
                  if config.agent == "adaptive" else {})
        self.agent = agent_cls(ctx, **kwargs)

    def _begin(self) -> None:
        self.buffer.frames.clear()
        self._state = self.env.reset(seed=self.config.seed).state

    def _scoring_context(self) -> ScoringContext:
        return ScoringContext(lattice=self.env.lattice, camera=self.env.camera,
                              states=self.buffer.states, predictions=self.buffer.predictions,
                              rng=self.rng, discrepancy_kwargs=self._discrepancy_kwargs)

    def _ground_truth(self, frames: list[int]) -> list[GroundTruth]:
        here = self.env.state  # the Oracle score asks mid-walk too
        out = []
        for f in frames:
            self.env.teleport(self.buffer.states[f])
            out.append(self.env.ground_truth())
        self.env.teleport(here)
        return out

    def _frame_record(self, frame: int) -> dict:
        return {"state": list(self.env.lattice.state(self.buffer.states[frame]))}

    def _steps_done(self, round_index: int) -> int:
        return round_index * self.config.steps

    def _after_retrain(self) -> None:
        self.agent.on_retrain()

    def _collect(self, round_index: int) -> None:
        from tqdm.auto import tqdm

        lattice = self.env.lattice
        state = self._state
        for _ in tqdm(range(self.config.steps), desc=f"round {round_index} collect",
                      leave=False, mininterval=1.0):
            action = self.agent.next_action(state)
            obs = self.env.step(action).observation
            state = obs.state
            i, j, _, _ = lattice.state(state)
            self.visited[i, j] = True
            self.trajectory.append(state)
            pred = self.detector.predict([obs.rgb])[0]
            self.buffer.add(obs.rgb, state, pred)
        self._state = state

    def _write_records(self) -> None:
        super()._write_records()
        write_json(self.out / "trajectory.json", {"states": self.trajectory})

    def _checkpoint_extra(self) -> dict:
        return {"env_state": self._state, "trajectory": self.trajectory,
                "visited": np.flatnonzero(self.visited).tolist(),
                "agent": self.agent.state_dict()}

    def _extra_problem(self, state: dict) -> str | None:
        n_states = self.env.lattice.n_states
        n_cells = self.visited.size

        def states(value, high) -> bool:
            return isinstance(value, list) and all(
                isinstance(v, int) and not isinstance(v, bool) and 0 <= v < high
                for v in value)

        if not states(state["buffer_states"], n_states):
            return "its buffer names states outside the lattice"
        if not {"env_state", "trajectory", "visited", "agent"} <= state.keys():
            return "fields are missing"
        if not states([state["env_state"]], n_states) or not states(state["trajectory"],
                                                                     n_states):
            return "its trajectory names states outside the lattice"
        if not states(state["visited"], n_cells):
            return "its visited cells are outside the house"
        if not isinstance(state["agent"], dict):
            return "its agent state is not a mapping"
        return None

    def _restore_buffer(self, state: dict) -> None:
        states = [int(s) for s in state["buffer_states"]]
        if self.buffer.adopt(states):  # the frames the interrupted attempt wrote
            return
        self.buffer.frames.clear()
        for s in states:  # else rendered again: a simulator's view is its state
            obs = self.env.teleport(s)
            self.buffer.add(obs.rgb, obs.state, Detections.empty())

    def _restore_extra(self, state: dict) -> None:
        self.trajectory = [int(s) for s in state["trajectory"]]
        self.visited.flat[np.asarray(state["visited"], np.int64)] = True
        self.agent.load_state_dict(state["agent"])
        self.agent.on_retrain()
        self._state = self.env.teleport(int(state["env_state"])).state

    # ------------------------------------------------------------------ figures

    @property
    def where(self) -> str:
        return self._where

    def draw_map(self, plt):
        """The house's lattice with the walked trajectory, the last UCB heatmap (the
        Adaptive agent) and the annotated frames (``house_map.png``)."""
        lattice = self.env.lattice
        fig, ax = plt.subplots(figsize=(6, 6 * lattice.height / max(lattice.width, 1) + 0.5))
        ax.imshow(~lattice.reachable, cmap="Greys", alpha=0.6, origin="lower")
        ucb = getattr(self.agent, "last_ucb", None)
        if ucb is not None:
            heat = np.where(lattice.reachable, ucb.max(axis=(2, 3)), np.nan)
            im = ax.imshow(heat, cmap="viridis", origin="lower", alpha=0.75)
            fig.colorbar(im, ax=ax, shrink=0.7, label="max UCB over yaw and pitch")
        if self.trajectory:
            cells = lattice.states_of(np.asarray(self.trajectory))
            ax.plot(cells[:, 1], cells[:, 0], color="tab:red", lw=1, alpha=0.8,
                    label="trajectory")
        if self.annotated:
            sel = lattice.states_of(np.asarray([self.buffer.states[f] for f in self.annotated]))
            ax.scatter(sel[:, 1], sel[:, 0], marker="*", s=80, color="gold", edgecolor="k",
                       zorder=3, label="annotated frames")
        ax.set_xlabel("j (x, 25 cm cells)")
        ax.set_ylabel("i (y, 25 cm cells)")
        ax.legend(loc="upper right", fontsize=8)
        fig.tight_layout()
        return "house_map.png", fig
