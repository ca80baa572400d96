"""One recorded trajectory played back as a robot would have seen it."""

from __future__ import annotations

from eal.camera import Camera
from eal.envs.protocol import GroundTruth, Observation, StepResult
from eal.envs.replay.dataset import ReplayDataset, RobotLattice, Trajectory
from eal.errors import InputError

__all__ = ["ReplayEnv"]


class ReplayEnv:
    """Plays one recorded trajectory back, step by step, as a robot would have seen it.

    A recording cannot go where the robot did not: ``step`` returns the next recorded frame
    whatever is asked, and there is no teleport. ``observation.state`` is the pose binned to
    the dataset's :class:`RobotLattice`; ``info`` carries the recorded action and pose.
    """

    def __init__(self, dataset: ReplayDataset) -> None:
        self.dataset = dataset
        self.trajectory: Trajectory | None = None
        self.step_index = 0

    @property
    def class_names(self) -> list[str]:
        return self.dataset.class_names

    @property
    def camera(self) -> Camera:
        return self.dataset.camera

    @property
    def lattice(self) -> RobotLattice:
        return self.dataset.lattice

    @property
    def done(self) -> bool:
        """True once the last recorded step has been returned."""
        return self.trajectory is None or self.step_index + 1 >= len(self.trajectory)

    def reset(self, trajectory: int) -> Observation:
        """The first step of trajectory number ``trajectory``."""
        if not 0 <= trajectory < len(self.dataset.trajectories):
            raise InputError(f"replay: trajectory {trajectory} out of range "
                             f"0..{len(self.dataset.trajectories) - 1}")
        self.trajectory = self.dataset.trajectories[trajectory]
        self.step_index = 0
        return self._observation()

    def step(self) -> StepResult:
        """The next recorded step (an error after the last one)."""
        if self.done:
            raise InputError("replay: the trajectory has ended (reset to start another)")
        self.step_index += 1
        k = self.step_index
        return StepResult(self._observation(), {"action": self.trajectory.actions[k],
                                                "pose": self.trajectory.poses[k].tolist()})

    def ground_truth(self) -> GroundTruth:
        """The recorded labels of the current step."""
        labels = self.trajectory.labels[self.step_index] if self.trajectory else None
        if labels is None:
            raise InputError("replay: this step has no recorded labels")
        return labels

    def _observation(self) -> Observation:
        t, k = self.trajectory, self.step_index
        rgb = self.dataset.read_frame(t.frames[k])
        return Observation(rgb, int(self.lattice.states(t.poses[k:k + 1])[0]))
