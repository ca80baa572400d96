"""The house simulator as a Gymnasium environment: registered, and passing Gymnasium's own
environment checker."""

from __future__ import annotations

import numpy as np
import pytest

import eal

gymnasium = pytest.importorskip("gymnasium")
pytest.importorskip("mujoco")


def test_house_env_passes_gymnasiums_checker():
    from gymnasium.utils.env_checker import check_env

    import eal.envs.gym  # noqa: F401  (registers eal/House-v0)

    env = gymnasium.make("eal/House-v0", house=1000, image_size=64, max_steps=5)
    check_env(env.unwrapped, skip_render_check=True)
    frame, info = env.reset(seed=3)
    assert frame.shape == (64, 64, 3) and frame.dtype == np.uint8
    assert env.action_space.n == 8 and len(info["pose"]) == 4
    again, info_again = env.reset(seed=3)
    np.testing.assert_array_equal(frame, again)  # seeded
    assert info_again["state"] == info["state"]
    rewards, truncated = [], False
    for _ in range(5):
        frame, reward, terminated, truncated, info = env.step(5)  # RotateRight: same cell
        rewards.append(reward)
        assert not terminated
    assert truncated and rewards == [0.0] * 5  # turning in place finds no new cell
    env.close()


def test_house_env_labels_and_bad_input():
    from eal.envs.gym import HouseGymEnv

    env = HouseGymEnv(house=1001, image_size=64, labels=True)
    _, info = env.reset(seed=0)
    assert info["boxes"].shape[1] == 4 and len(info["classes"]) == len(info["boxes"])
    with pytest.raises(eal.InputError, match="action"):
        env.step(9)
    env.close()
    with pytest.raises(eal.InputError, match="multiple of 32"):
        HouseGymEnv(image_size=100)
    with pytest.raises(eal.InputError, match="render_mode"):
        HouseGymEnv(render_mode="human")
