"""Collection in a simulator: an agent walks the house's lattice for T steps a round (the
:class:`eal.loop.collector.Collector` of the house and AI2-THOR backends)."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from eal.agents import AGENTS, AgentContext
from eal.config import RunConfig
from eal.detections import Detections
from eal.envs.protocol import Environment, GroundTruth
from eal.files import write_json
from eal.frames import FrameStore
from eal.loop.buffer import CollectionBuffer
from eal.loop.collector import Shared, SharedView
from eal.prediction_discrepancy import paper_thresholds
from eal.run_dir import RunDir
from eal.scoring import ScoringContext

__all__ = ["LatticeWalk"]


class LatticeWalk(SharedView):
    """An agent (``config.agent``) walking ``env``'s lattice, one frame a step.

    Args:
        config: the run's configuration.
        env: the adaptation house's environment (closed by whoever opened it).
        where: the house in words, for figures (default ``house N``).
    """

    def __init__(self, config: RunConfig, env: Environment, where: str | None = None) -> None:
        self.config = config
        self.env = env
        self.where = where or f"house {config.house}"
        self.agent_name = config.agent
        self.visited = np.zeros((env.lattice.height, env.lattice.width), bool)
        self.trajectory: list[int] = []
        self._state = 0
        self._discrepancy_kwargs = paper_thresholds(env.camera.width)
        self.agent = None

    def make_buffer(self, run_dir: RunDir) -> CollectionBuffer:
        # Frames on disk, never all in memory (a paper-budget run collects ~4,000 of 640 px).
        return CollectionBuffer(frames=FrameStore(run_dir.frames))

    def bind(self, shared: Shared) -> None:
        super().bind(shared)
        config, env = self.config, self.env
        ctx = AgentContext(lattice=env.lattice, camera=env.camera, visited=self.visited,
                           buffer_states=shared.unannotated_states,
                           feedback=lambda: shared.scores(shared.unannotated()),
                           rng=np.random.default_rng([config.seed, 0xA6E]))
        kwargs = ({"candidates": config.candidates, "kappa": config.kappa,
                   "n_estimators": config.forest_trees, "surrogate": config.surrogate}
                  if config.agent == "adaptive" else {})
        self.agent = AGENTS[config.agent](ctx, **kwargs)

    def begin(self) -> None:
        self._shared.buffer.frames.clear()
        self._state = self.env.reset(seed=self.config.seed).state

    def collect(self, round_index: int) -> None:
        from tqdm.auto import tqdm

        shared, lattice = self._shared, self.env.lattice
        state = self._state
        for _ in tqdm(range(self.config.steps), desc=f"round {round_index} collect",
                      leave=False, mininterval=1.0):
            action = self.agent.next_action(state)
            obs = self.env.step(action).observation
            state = obs.state
            i, j, _, _ = lattice.state(state)
            self.visited[i, j] = True
            self.trajectory.append(state)
            pred = shared.detector.predict([obs.rgb])[0]
            shared.buffer.add(obs.rgb, state, pred)
        self._state = state

    def scoring_context(self) -> ScoringContext:
        shared = self._shared
        return ScoringContext(lattice=self.env.lattice, camera=self.env.camera,
                              states=shared.buffer.states,
                              predictions=shared.buffer.predictions, rng=shared.rng,
                              discrepancy_kwargs=self._discrepancy_kwargs)

    def ground_truth(self, frames: list[int]) -> list[GroundTruth]:
        here = self.env.state  # the Oracle score asks mid-walk too
        out = []
        for f in frames:
            self.env.teleport(self._shared.buffer.states[f])
            out.append(self.env.ground_truth())
        self.env.teleport(here)
        return out

    def frame_record(self, frame: int) -> dict:
        return {"state": list(self.env.lattice.state(self._shared.buffer.states[frame]))}

    def steps_done(self, round_index: int) -> int:
        return round_index * self.config.steps

    def after_retrain(self) -> None:
        self.agent.on_retrain()

    def state(self) -> dict:
        return {"env_state": self._state, "trajectory": self.trajectory,
                "visited": np.flatnonzero(self.visited).tolist(),
                "agent": self.agent.state_dict()}

    def state_problem(self, state: dict) -> str | None:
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

    def restore_buffer(self, state: dict) -> None:
        buffer = self._shared.buffer
        states = [int(s) for s in state["buffer_states"]]
        if buffer.adopt(states):  # the frames the interrupted attempt wrote
            return
        buffer.frames.clear()
        for s in states:  # else rendered again: a simulator's view is its state
            obs = self.env.teleport(s)
            buffer.add(obs.rgb, obs.state, Detections.empty())

    def restore(self, state: dict) -> None:
        self.trajectory = [int(s) for s in state["trajectory"]]
        self.visited.flat[np.asarray(state["visited"], np.int64)] = True
        self.agent.load_state_dict(state["agent"])
        self.agent.on_retrain()
        self._state = self.env.teleport(int(state["env_state"])).state

    def write_records(self, run_dir: RunDir) -> None:
        write_json(run_dir.trajectory_file, {"states": self.trajectory})

    def draw_map(self, plt, annotated: Iterable[int]):
        """The house's lattice with the walked trajectory, the last UCB heatmap (the
        Adaptive agent) and the annotated frames (``house_map.png``)."""
        lattice = self.env.lattice
        annotated = list(annotated)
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
        if annotated:
            states = self._shared.buffer.states
            sel = lattice.states_of(np.asarray([states[f] for f in annotated]))
            ax.scatter(sel[:, 1], sel[:, 0], marker="*", s=80, color="gold", edgecolor="k",
                       zorder=3, label="annotated frames")
        ax.set_xlabel("j (x, 25 cm cells)")
        ax.set_ylabel("i (y, 25 cm cells)")
        ax.legend(loc="upper right", fontsize=8)
        fig.tight_layout()
        return "house_map.png", fig
