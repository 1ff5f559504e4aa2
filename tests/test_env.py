"""The Gymnasium environment passes the official checker with no warning."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
from gymnasium.utils.env_checker import check_env

import c3d_asv.envs  # noqa: F401  (registers the id)


def test_check_env_passes_without_warnings():
    env = gym.make("c3d_asv/StationKeeping-v0")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert [str(w.message) for w in caught] == []


def test_reward_is_minus_vrx_pose_error_and_seed_reproduces():
    env = gym.make("c3d_asv/StationKeeping-v0").unwrapped
    o1, _ = env.reset(seed=4, options={"scenario": "motor"})
    r1 = [env.step(np.array([0.5, 0.4], dtype=np.float32))[1] for _ in range(20)]
    o2, _ = env.reset(seed=4)
    r2 = [env.step(np.array([0.5, 0.4], dtype=np.float32))[1] for _ in range(20)]
    np.testing.assert_array_equal(o1, o2)
    assert r1 == r2
    # the vessel starts 15 m from the goal: the reward is about -15 m * 0.1 s per step
    assert -1.7 < r1[0] < -1.3
