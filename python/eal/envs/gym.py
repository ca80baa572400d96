"""The embedded house simulator as a Gymnasium environment, for training exploration
policies on the suite (``pip install 'eal[gym]'``).

Importing this module registers ``eal/House-v0``::

    import gymnasium
    import eal.envs.gym  # noqa: F401  (registers the environment)

    env = gymnasium.make("eal/House-v0", house=1000, image_size=320)
    frame, info = env.reset(seed=0)
    frame, reward, terminated, truncated, info = env.step(0)  # MoveAhead

- Actions: ``Discrete(8)``, eal's action ids (0 MoveAhead, 1 MoveBack, 2 MoveLeft,
  3 MoveRight, 4 RotateLeft, 5 RotateRight, 6 LookUp, 7 LookDown); an illegal move leaves
  the agent where it is (``info["legal"]`` is False).
- Observations: the RGB frame, ``Box(0, 255, (image_size, image_size, 3), uint8)``.
- ``info``: the lattice state (``state``: the flat index, ``pose``: ``(i, j, yaw, pitch)``),
  ``legal``, ``new_cell`` and, with ``labels=True``, the frame's ground truth (``boxes``,
  ``classes``), which costs a segmentation pass per step.
- Reward: 1 for entering a cell not visited since the reset, else 0 (a plain exploration
  reward; wrap the environment for another one, e.g. a detector's Prediction Discrepancy).
- An episode is truncated after ``max_steps`` steps (default: the paper's T = 400); it never
  terminates on its own.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

try:
    import gymnasium
    from gymnasium import spaces
except ImportError as err:  # pragma: no cover - depends on the install
    from eal.errors import EalError

    raise EalError("eal.envs.gym needs Gymnasium: pip install 'eal[gym]'") from err

from eal.envs.suite import suite_env
from eal.errors import InputError

__all__ = ["ENV_ID", "HouseGymEnv"]

ENV_ID = "eal/House-v0"


class HouseGymEnv(gymnasium.Env):
    """A suite house (:func:`eal.envs.suite.suite_env`) behind Gymnasium's API.

    Args:
        house: the house seed (the 64 pretraining houses are 0-63, the 10 adaptation houses
            1000-1009; other seeds are houses outside the suite).
        image_size: the frame side in pixels (a multiple of 32, as the detector needs).
        max_steps: steps per episode before truncation.
        labels: add the frame's ground truth to ``info`` at every step.
        render_mode: ``None`` or ``"rgb_array"`` (``render()`` returns the current frame).
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(self, house: int = 1000, image_size: int = 320, max_steps: int = 400,
                 labels: bool = False, render_mode: str | None = None) -> None:
        for name, value, low in (("house", house, 0), ("image_size", image_size, 32),
                                 ("max_steps", max_steps, 1)):
            if isinstance(value, bool) or not isinstance(value, int | np.integer) \
                    or value < low:
                raise InputError(f"gym: {name} must be an int >= {low}, got {value!r}")
        if image_size % 32:
            raise InputError(f"gym: image_size must be a multiple of 32, got {image_size}")
        if render_mode not in (None, "rgb_array"):
            raise InputError(f"gym: render_mode must be None or 'rgb_array', got "
                             f"{render_mode!r}")
        self.render_mode = render_mode
        self.max_steps = int(max_steps)
        self.labels = bool(labels)
        self._env = suite_env(int(house), image_size=int(image_size))
        self.action_space = spaces.Discrete(8)
        self.observation_space = spaces.Box(0, 255, (image_size, image_size, 3), np.uint8)
        self._visited = np.zeros((self._env.lattice.height, self._env.lattice.width), bool)
        self._steps = 0
        self._frame: np.ndarray | None = None
        self._closed = False

    def _check_open(self, what: str) -> None:
        if self._closed:
            raise InputError(f"gym: {what}() after close(); make a new environment")

    def _info(self, state: int, legal: bool, new_cell: bool) -> dict[str, Any]:
        info: dict[str, Any] = {"state": int(state),
                                "pose": tuple(int(v) for v in self._env.lattice.state(state)),
                                "legal": legal, "new_cell": new_cell}
        if self.labels:
            truth = self._env.ground_truth()
            info["boxes"], info["classes"] = truth.boxes, truth.classes
        return info

    def _enter(self, state: int) -> bool:
        i, j, _, _ = self._env.lattice.state(state)
        new = not self._visited[i, j]
        self._visited[i, j] = True
        return bool(new)

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        self._check_open("reset")
        super().reset(seed=seed)
        self._visited[:] = False
        self._steps = 0
        obs = self._env.reset(seed=int(self.np_random.integers(2**63)))
        self._enter(obs.state)
        self._frame = obs.rgb
        return obs.rgb, self._info(obs.state, True, True)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        self._check_open("step")
        if self._frame is None:
            raise InputError("gym: call reset() before step()")
        # A bool is an int to Python and to gymnasium's Discrete, but no action id.
        if isinstance(action, bool | np.bool_) or not self.action_space.contains(action):
            raise InputError(f"gym: action must be an int in 0..7, got {action!r}")
        result = self._env.step(int(action))
        state = result.observation.state
        new_cell = self._enter(state)
        self._steps += 1
        self._frame = result.observation.rgb
        info = self._info(state, bool(result.info.get("legal", True)), new_cell)
        return self._frame, float(new_cell), False, self._steps >= self.max_steps, info

    def render(self) -> np.ndarray | None:
        return None if self.render_mode is None else self._frame

    def close(self) -> None:
        if not self._closed:
            self._env.close()
            self._closed = True
        super().close()


if ENV_ID not in gymnasium.registry:
    gymnasium.register(ENV_ID, entry_point="eal.envs.gym:HouseGymEnv")
