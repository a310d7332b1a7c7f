import os

# `make test` runs two workers on two cores: each worker, and every process it starts (the CLIs under test),
# keeps to one thread (torch, OpenMP, lavapipe's rasteriser), so the two do not contend for the cores. Set
# before torch or the renderer is loaded; a user's own setting is kept.
if int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")) > 1:
    for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "LP_NUM_THREADS"):
        os.environ.setdefault(name, "1")

import gymnasium as gym  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

import stirfry_tasks  # noqa: F401  registers StirFry-v1

# The modules that take longest, run first: `make test` hands whole modules to two workers in collection order
# (`-n 2 --dist loadfile`), and starting the long ones first lets both workers finish at about the same time.
LONGEST_FIRST = ("test_lerobot.py", "test_datasets.py", "test_serve_policy.py", "test_task.py", "test_serve.py")


def pytest_collection_modifyitems(items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: the rest keep their order


requires_cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device (none on this machine)")


@pytest.fixture
def make_env():
    """gym.make(task, ...) (StirFry-v1 unless told) with CPU rendering and state observations; closes what it made."""
    made = []

    def make(task: str = "StirFry-v1", **kwargs):
        kwargs.setdefault("render_backend", "cpu")
        kwargs.setdefault("obs_mode", "state")
        env = gym.make(task, **kwargs)
        made.append(env)
        return env

    yield make
    for env in made:
        env.close()
