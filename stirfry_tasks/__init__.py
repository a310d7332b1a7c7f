"""stirfry ManiSkill task suite. Importing it registers its tasks with ManiSkill and gymnasium.

`TASKS` is the suite's one task list, which every CLI reads; `task_class(name)` looks one up with one error
that lists them. `stirfry_tasks.spec` holds the constants every layer shares (rates, pose layout, feature keys).
"""

from . import agents  # noqa: F401  registers the panda_wok / panda_spatula agents
from .envs.stir_fry import StirFryEnv  # registers StirFry-v1
from .envs.wok_scene import WokSceneEnv
from .envs.wok_flip import WokFlipEnv  # registers WokFlip-v1
from .envs.wok_serve import WokServeEnv  # registers WokServe-v1
from .spec import CONTROL_FREQ, DEFAULT_TASK, SIM_FREQ

TASKS: dict[str, type[WokSceneEnv]] = {cls.TASK_ID: cls for cls in (StirFryEnv, WokServeEnv, WokFlipEnv)}


def task_class(name: str) -> type[WokSceneEnv]:
    """The task registered as `name`, or one ValueError that lists the suite's tasks."""
    try:
        return TASKS[name]
    except KeyError:
        raise ValueError(f"unknown task {name!r}; the suite's tasks are {', '.join(TASKS)}") from None


def episode_length(name: str) -> int:
    """The control steps of one episode of task `name`, as registered."""
    import gymnasium as gym

    task_class(name)
    return gym.spec(name).max_episode_steps


__all__ = ["episode_length", "StirFryEnv", "WokServeEnv", "WokFlipEnv", "WokSceneEnv", "TASKS", "DEFAULT_TASK", "task_class", "SIM_FREQ", "CONTROL_FREQ"]
