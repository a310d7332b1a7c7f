"""The suite's tasks behind LeRobot: the `stirfry` EnvConfig (`lerobot-eval --env.type=stirfry
[--env.task=WokServe-v1]`) and its gym env.

LeRobot's evaluation wants numpy dict observations {"pixels": {"top": HWC uint8}, "agent_pos",
"environment_state"}, `info["is_success"]` and `metadata["render_fps"]`; `StirFryLeRobotEnv` adapts the
ManiSkill task (torch, batched) to that, one simulator per env. The simulator is built lazily on the first
reset, inside the worker process when lerobot-eval uses async (forkserver) vector envs.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial
from multiprocessing import get_context

import gymnasium as gym
import numpy as np

from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig

from stirfry_datasets.record import task_string
from stirfry_tasks import spec
from stirfry_tasks.rollout import Observation, StepInfo, TaskRollout

POSES = len(spec.POSE_NAMES)
ENV_STATE_DIM = len(spec.ENV_STATE_NAMES)


def lerobot_observation(obs: Observation) -> dict:
    """The task's observation in LeRobot's env convention, which `preprocess_observation` maps to the
    dataset keys: pixels/top -> observation.images.top, agent_pos -> observation.state,
    environment_state -> observation.environment_state."""
    return {"pixels": {"top": obs.image}, "agent_pos": obs.tool_poses, "environment_state": obs.environment_state}


def lerobot_info(info: StepInfo) -> dict:
    """LeRobot reads `is_success`; the rest is what stirfry-eval scores. The suite's success rule
    (spec.SUCCESS_RULE) is the task's condition at the episode's last step, so `is_success` is reported only
    there: lerobot-eval counts an episode a success if any step reports one, and an earlier success would end a
    cook's dish two cycles in."""
    ended = info.terminated or info.truncated
    return {"is_success": info.success and ended, "displacement": info.displacement, "spill_count": info.spill_count,
            "cycle": info.cycle, "spatula_wok_force": info.spatula_wok_force, "ik_failed": info.ik_failed,
            "action_clipped": info.action_clipped}


class StirFryLeRobotEnv(gym.Env):
    """One env of the suite's task `task` (a `TaskRollout`) as a LeRobot gym env: numpy dict observations, `info["is_success"]`,
    `metadata["render_fps"]`. The simulator is made on the first reset.

    lerobot-eval records a video frame after every control step, at `render_fps`; `render()` draws a new one
    every `spec.VIDEO_EVERY` steps and gives the last one in between, so its videos show what stirfry-eval's
    do (25 fps) in real time, at half the drawing: a 256² human-view frame costs about twice a control step."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": spec.CONTROL_FREQ}

    def __init__(self, content: str = "rice", num_particles: int = 200, image_size: int = spec.CAMERA_SIZE,
                 episode_length: int = spec.EPISODE_LENGTH, target_displacement: float = spec.TARGET_DISPLACEMENT,
                 render_size: int = 256, image_hz: int = spec.CAMERA_HZ, task: str = spec.DEFAULT_TASK):
        self.rollout = TaskRollout(task=task, content=content, num_particles=num_particles, camera_size=image_size,
                                   camera_hz=image_hz, max_episode_steps=episode_length, render_size=render_size)
        self.target = target_displacement if task == "StirFry-v1" else None  # only StirFry-v1 takes a target
        self._max_episode_steps = episode_length  # lerobot_eval.rollout reads this
        self.task_description = self.task = task_string(content, task)  # the dataset's task string; read by rollout
        self.render_mode = "rgb_array"
        self.observation_space = gym.spaces.Dict({
            "pixels": gym.spaces.Dict({"top": gym.spaces.Box(0, 255, (image_size, image_size, 3), np.uint8)}),
            "agent_pos": gym.spaces.Box(-np.inf, np.inf, (POSES,), np.float32),
            "environment_state": gym.spaces.Box(-np.inf, np.inf, (ENV_STATE_DIM,), np.float32),
        })
        self.action_space = gym.spaces.Box(-np.inf, np.inf, (POSES,), np.float32)
        self._frame: np.ndarray | None = None  # the video frame render() last drew

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self._frame = None
        obs, info = self.rollout.reset(seed=seed, target_displacement=self.target)
        return lerobot_observation(obs), lerobot_info(info)

    def step(self, action):
        obs, info = self.rollout.step(action)
        return lerobot_observation(obs), info.reward, info.terminated, info.truncated, lerobot_info(info)

    def render(self):
        if self._frame is None or self.rollout.steps % spec.VIDEO_EVERY == 0:
            self._frame = self.rollout.render()
        return self._frame

    def close(self):
        self.rollout.close()


@EnvConfig.register_subclass("stirfry")
@dataclass
class StirFryEnvConfig(EnvConfig):
    """`lerobot-eval --env.type=stirfry [--env.task=WokServe-v1 --env.content=sauce --env.num_particles=300 ...]`.
    `episode_length` defaults to the task's own (the length it registers with)."""

    task: str | None = spec.DEFAULT_TASK
    fps: int = spec.CONTROL_FREQ
    episode_length: int | None = None
    content: str = "rice"
    num_particles: int = 200
    image_size: int = spec.CAMERA_SIZE
    image_hz: int = spec.CAMERA_HZ
    target_displacement: float = spec.TARGET_DISPLACEMENT
    render_size: int = 256
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(default_factory=lambda: {
        "action": spec.ACTION, "agent_pos": spec.STATE, "environment_state": spec.ENV_STATE, "pixels/top": spec.IMAGE})

    def __post_init__(self):
        import stirfry_tasks

        from stirfry_datasets.record import require_dataset_task

        length = stirfry_tasks.episode_length(self.task)  # an unknown task: one error that lists the suite's tasks
        require_dataset_task(self.task, "the stirfry LeRobot env")
        if self.episode_length is None:
            self.episode_length = length
        self.features = {
            "action": PolicyFeature(type=FeatureType.ACTION, shape=(POSES,)),
            "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(POSES,)),
            "environment_state": PolicyFeature(type=FeatureType.ENV, shape=(ENV_STATE_DIM,)),
            "pixels/top": PolicyFeature(type=FeatureType.VISUAL, shape=(self.image_size, self.image_size, 3)),
        }

    @property
    def gym_kwargs(self) -> dict:
        return dict(content=self.content, num_particles=self.num_particles, image_size=self.image_size,
                    episode_length=self.episode_length, target_displacement=self.target_displacement,
                    render_size=self.render_size, image_hz=self.image_hz, task=self.task)

    def create_envs(self, n_envs: int, use_async_envs: bool = False) -> dict[str, dict[int, gym.vector.VectorEnv]]:
        make = partial(StirFryLeRobotEnv, **self.gym_kwargs)
        if use_async_envs and n_envs > 1:  # each env in a process forked with the stack imported (rollout.worker_pool)
            get_context("forkserver").set_forkserver_preload([__name__])
            vec = gym.vector.AsyncVectorEnv([make] * n_envs, context="forkserver",
                                            autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
        else:
            vec = gym.vector.SyncVectorEnv([make] * n_envs, autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
        return {self.type: {0: vec}}
