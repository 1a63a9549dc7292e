"""Gymnasium registration and env checker."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import sim.env  # noqa: F401  (registers the ids)
from sim.maps import MAPS


def test_all_ids_registered():
    for spec in MAPS.values():
        assert spec.env_id in gym.registry


def test_check_env_passes():
    env = gym.make("oavat/ParkingLot-v0")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the "normalize your Box" advice
            check_env(env.unwrapped)
    finally:
        env.close()


@pytest.mark.parametrize("env_id", ["oavat/OcclusionDouble-v0", "oavat/OcclusionCorridor-v0", "oavat/UrbanCity-v0"])
def test_reset_step_shapes(env_id):
    env = gym.make(env_id, image_width=96, image_height=72)
    try:
        obs, info = env.reset(seed=0)
        assert obs.shape == (72, 96, 3) and obs.dtype == np.uint8 and env.observation_space.contains(obs)
        assert info["labels"].shape == (72, 96) and info["visible"]
        obs, r, te, tr, info = env.step(env.action_space.sample())
        assert obs.shape == (72, 96, 3) and isinstance(r, float) and info["step"] == 1
    finally:
        env.close()
