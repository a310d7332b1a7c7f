"""StirFry-v1 behind LeRobot: the `stirfry` EnvConfig (`lerobot-eval --env.type=stirfry`) and its gym env.

LeRobot's evaluation wants numpy dict observations {"pixels": {"top": HWC uint8}, "agent_pos",
"environment_state"}, `info["is_success"]` and `metadata["render_fps"]`; `StirFryLeRobotEnv` adapts the
ManiSkill task (torch, batched) to that, one simulator per env. The simulator is built lazily on the first
reset, inside the worker process when lerobot-eval uses async (forkserver) vector envs. This module stays
import-light: LeRobot imports it at start-up through our plugin, SAPIEN only loads when an env is made.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial

import gymnasium as gym
import numpy as np

from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig

CONTROL_FREQ = 50  # stirfry_tasks.CONTROL_FREQ, repeated to keep this module free of the simulator import
ENV_STATE_DIM = 5  # displacement, centroid xyz (wok frame), spill fraction: as in the datasets


class StirFryLeRobotEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": CONTROL_FREQ}

    def __init__(self, content: str = "rice", num_particles: int = 200, image_size: int = 96,
                 episode_length: int = 650, target_displacement: float = 0.35, render_size: int = 256,
                 image_hz: int = 10):
        self.kwargs = dict(content=content, num_particles=num_particles, top_camera_size=image_size,
                           max_episode_steps=episode_length, render_backend="cpu", obs_mode="state",
                           render_mode="rgb_array", human_render_camera_configs=dict(width=render_size, height=render_size))
        self.target = target_displacement
        self._max_episode_steps = episode_length  # lerobot_eval.rollout reads this
        self.task_description = self.task = f"stir-fry {content}"  # the dataset's task string; read by rollout
        self.hold = max(1, round(CONTROL_FREQ / image_hz))
        self.render_mode = "rgb_array"
        self.observation_space = gym.spaces.Dict({
            "pixels": gym.spaces.Dict({"top": gym.spaces.Box(0, 255, (image_size, image_size, 3), np.uint8)}),
            "agent_pos": gym.spaces.Box(-np.inf, np.inf, (12,), np.float32),
            "environment_state": gym.spaces.Box(-np.inf, np.inf, (ENV_STATE_DIM,), np.float32),
        })
        self.action_space = gym.spaces.Box(-np.inf, np.inf, (12,), np.float32)
        self._env = None
        self._t = 0

    def _observe(self, info) -> dict:
        u = self._env.unwrapped
        if self._t % self.hold == 0:
            self._image = u.top_image()[0].cpu().numpy()
        env_state = u.environment_state(info)[0].cpu().numpy().astype(np.float32)
        return {"pixels": {"top": self._image}, "agent_pos": info["tool_poses"][0].cpu().numpy().astype(np.float32),
                "environment_state": env_state}

    @staticmethod
    def _info(info) -> dict:
        return {"is_success": bool(info["success"][0].item()), "displacement": float(info["displacement"][0].item()),
                "spill_count": int(info["spill_count"][0].item()), "cycle": int(info["cycle"][0].item()),
                "spatula_wok_force": float(info["spatula_wok_force"][0].item())}

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        if self._env is None:
            import stirfry_tasks  # noqa: F401  registers StirFry-v1 (loads SAPIEN)

            self._env = gym.make("StirFry-v1", **self.kwargs)
        opts = {"target_displacement": self.target}
        self._env.reset(seed=seed, options=opts)
        self._t = 0
        info = self._env.unwrapped.get_info()
        return self._observe(info), self._info(info)

    def step(self, action):
        _, reward, terminated, truncated, info = self._env.step(np.asarray(action, dtype=np.float32))
        self._t += 1
        return (self._observe(info), float(reward[0]), bool(terminated[0]), bool(truncated[0]), self._info(info))

    def render(self):
        return self._env.render()[0].cpu().numpy()

    def close(self):
        if self._env is not None:
            self._env.close()
            self._env = None


@EnvConfig.register_subclass("stirfry")
@dataclass
class StirFryEnvConfig(EnvConfig):
    """`lerobot-eval --env.type=stirfry [--env.content=sauce --env.num_particles=300 ...]`."""

    task: str | None = "StirFry-v1"
    fps: int = CONTROL_FREQ
    episode_length: int = 650             # static + 12 cycles: room for several feedback rounds
    content: str = "rice"
    num_particles: int = 200
    image_size: int = 96
    image_hz: int = 10
    target_displacement: float = 0.35
    render_size: int = 256
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(default_factory=lambda: {
        "action": "action", "agent_pos": "observation.state", "environment_state": "observation.environment_state",
        "pixels/top": "observation.images.top"})

    def __post_init__(self):
        self.features = {
            "action": PolicyFeature(type=FeatureType.ACTION, shape=(12,)),
            "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(12,)),
            "environment_state": PolicyFeature(type=FeatureType.ENV, shape=(ENV_STATE_DIM,)),
            "pixels/top": PolicyFeature(type=FeatureType.VISUAL, shape=(self.image_size, self.image_size, 3)),
        }

    @property
    def gym_kwargs(self) -> dict:
        return dict(content=self.content, num_particles=self.num_particles, image_size=self.image_size,
                    episode_length=self.episode_length, target_displacement=self.target_displacement,
                    render_size=self.render_size, image_hz=self.image_hz)

    def create_envs(self, n_envs: int, use_async_envs: bool = False) -> dict[str, dict[int, gym.vector.VectorEnv]]:
        make = partial(StirFryLeRobotEnv, **self.gym_kwargs)
        if use_async_envs and n_envs > 1:
            vec = gym.vector.AsyncVectorEnv([make] * n_envs, context="forkserver",
                                            autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
        else:
            vec = gym.vector.SyncVectorEnv([make] * n_envs, autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
        return {self.type: {0: vec}}
