import gymnasium as gym
import pytest
import torch

import stirfry_tasks  # noqa: F401  registers StirFry-v1

requires_cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device (none on this machine)")


@pytest.fixture
def make_env():
    """gym.make("StirFry-v1", ...) with CPU rendering; closes what it made."""
    made = []

    def make(**kwargs):
        kwargs.setdefault("render_backend", "cpu")
        kwargs.setdefault("obs_mode", "state")
        env = gym.make("StirFry-v1", **kwargs)
        made.append(env)
        return env

    yield make
    for env in made:
        env.close()
