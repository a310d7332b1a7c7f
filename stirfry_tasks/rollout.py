"""The one loop that runs the suite's tasks (StirFry-v1 by default) for every caller: dataset recording, the LeRobot env adapter,
`stirfry-eval`, `make demo` and the benchmarks.

`TaskRollout` makes the task's env (`task=`, one of `stirfry_tasks.TASKS`), resets it with a seed (and optionally a target), steps it with 12-D world-frame
tool poses and reads back one `Observation` and one `StepInfo` per control step, as numpy, for one env. The
top camera is rendered only at `camera_hz` and held in between (what a 10 Hz camera gives a 50 Hz
controller); `camera_hz=None` renders none. `run_actions` executes a fixed action sequence with it and keeps
the per-step series.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np

from . import spec


@dataclass
class Observation:
    """What the robot and the privileged observer see before a control step."""

    tool_poses: np.ndarray          # (12,) float32 achieved [wok | spatula] poses (spec.WOK, spec.SPATULA)
    environment_state: np.ndarray   # (5,) float32, spec.ENV_STATE_NAMES
    image: np.ndarray | None        # (H, W, 3) uint8 top camera (held between frames), None without a camera
    new_frame: bool                 # the image was rendered for this step (not held from an earlier one)


@dataclass
class StepInfo:
    """The task's state after a control step, as plain Python numbers."""

    displacement: float             # content's relative displacement delta now
    content_reach: float            # outermost particle's radial distance / rim radius
    spill_count: int                # particles spilled so far
    spatula_wok_force: float        # [N] contact force between spatula and wok over the last physics step
    cycle: int                      # stir-fry cycle in progress (0: static phase; always 0 in tasks without cycles)
    success: bool                   # the task's condition holds now (the episode's success: at its last step)
    ik_failed: bool = False         # an arm could not reach its commanded pose and held its posture
    heat_exposure_cv: float = 0.0   # StirFryEnv.cooking_quality, as of the last cycle start: evenness of the pieces' time on the hot wok
    heat_touched_recent: float = 0.0  # share of pieces on the wok within the last 4 cycles
    heat_longest_contact_s: float = 0.0  # longest unbroken stay of a piece on the wok (burn risk)
    mixing_index: float = 0.0       # Lacey's index of the pile's two starting halves
    action_clipped: bool = False    # the action was outside the action space and was clipped to it
    content_reach_front: float = 0.0  # the foremost particle's x in the wok frame (the push, +x), at least 0, / rim radius
    content_reach_back: float = 0.0   # the hindmost particle's -x in the wok frame / rim radius
    plate_share: float | None = None     # WokServe-v1: particles on the plate
    plate_share_at_rest: float | None = None  # ... and at rest there
    residue_share: float | None = None   # ... still in the wok's bowl
    spilled_share: float | None = None   # ... fallen outside the wok and the plate
    reward: float = 0.0
    terminated: bool = False
    truncated: bool = False

    @classmethod
    def from_info(cls, info: dict, reward=None, terminated=None, truncated=None) -> "StepInfo":
        item = lambda x: x[0].item() if x is not None else None  # noqa: E731  env 0 of the batch
        return cls(displacement=float(item(info["displacement"])), content_reach=float(item(info["content_reach"])),
                   spill_count=int(item(info["spill_count"])), spatula_wok_force=float(item(info["spatula_wok_force"])),
                   cycle=int(item(info["cycle"])) if "cycle" in info else 0, success=bool(item(info["success"])),
                   ik_failed=bool(item(info["ik_failed"])), action_clipped=bool(item(info["action_clipped"])),
                   content_reach_front=float(item(info["content_reach_front"])),
                   content_reach_back=float(item(info["content_reach_back"])),
                   **{k: float(item(info[k])) for k in spec.QUALITY_KEYS},
                   **{k: float(item(info[k])) for k in SERVING_KEYS if k in info},
                   reward=float(item(reward)) if reward is not None else 0.0,
                   terminated=bool(item(terminated)) if terminated is not None else False,
                   truncated=bool(item(truncated)) if truncated is not None else False)


SERVING_KEYS = ("plate_share", "plate_share_at_rest", "residue_share", "spilled_share")


class TaskRollout:
    """One env of the suite's task `task` (CPU, state observations) stepped by its caller. The env is made on first `reset`,
    so the object can be built in one process and used in another (LeRobot's forkserver workers)."""

    def __init__(self, *, task: str = spec.DEFAULT_TASK, content: str = "rice", num_particles: int = 200, camera_size: int = spec.CAMERA_SIZE,
                 camera_hz: int | None = spec.CAMERA_HZ, max_episode_steps: int = spec.EPISODE_LENGTH,
                 render_size: int | None = None, **env_kwargs):
        if camera_hz is not None and not 0 < camera_hz <= spec.CONTROL_FREQ:
            raise ValueError(f"camera_hz={camera_hz}: use 1..{spec.CONTROL_FREQ} (the control rate), or None for no camera")
        self.kwargs = dict(content=content, num_particles=num_particles, top_camera_size=camera_size,
                           max_episode_steps=max_episode_steps, render_backend="cpu", obs_mode="state", **env_kwargs)
        if render_size is not None:  # the human-view camera behind render()
            self.kwargs.update(render_mode="rgb_array", human_render_camera_configs=dict(width=render_size, height=render_size))
        self.task_id = task
        self.hold = None if camera_hz is None else max(1, round(spec.CONTROL_FREQ / camera_hz))
        self.env = None
        self.steps = 0
        self._image = None

    @property
    def task(self):
        """The task's env itself (e.g. `StirFryEnv`), for what the loop does not carry."""
        return self.env.unwrapped

    def reset(self, seed: int | None = None, target_displacement: float | None = None) -> tuple[Observation, StepInfo]:
        if self.env is None:
            import stirfry_tasks  # registers the suite's tasks (loads SAPIEN)

            stirfry_tasks.task_class(self.task_id)  # an unknown task: one error that lists the tasks
            self.env = gym.make(self.task_id, **self.kwargs)
        options = None if target_displacement is None else {"target_displacement": target_displacement}
        self.env.reset(seed=seed, options=options)
        self.steps = 0
        info = self.task.get_info()
        return self._observe(info), StepInfo.from_info(info)

    def step(self, action: np.ndarray) -> tuple[Observation, StepInfo]:
        _, reward, terminated, truncated, info = self.env.step(np.asarray(action, dtype=np.float32))
        self.steps += 1
        return self._observe(info), StepInfo.from_info(info, reward, terminated, truncated)

    def _observe(self, info: dict) -> Observation:
        new_frame = self.hold is not None and self.steps % self.hold == 0
        if new_frame:
            self._image = self.task.top_image()[0].cpu().numpy()
        return Observation(tool_poses=info["tool_poses"][0].cpu().numpy().astype(np.float32),
                           environment_state=self.task.environment_state(info)[0].cpu().numpy().astype(np.float32),
                           image=self._image, new_frame=new_frame)

    def joints(self) -> tuple[np.ndarray, np.ndarray]:
        """(14,) joint positions and (14,) velocities, [wok arm 7 | spatula arm 7]."""
        agents = self.task.agent.agents
        return (np.concatenate([a.robot.get_qpos()[0].cpu().numpy() for a in agents]),
                np.concatenate([a.robot.get_qvel()[0].cpu().numpy() for a in agents]))

    def completed_cycle_maxima(self, info: StepInfo) -> list[float]:
        """The maximum delta of each completed cycle so far (the cycle in progress has none yet)."""
        done = max(info.cycle - 1, 0)
        return self.task.completed_cycle_maxima()[0, :done].tolist()

    def spill_exits(self) -> np.ndarray:
        """(n_spilled, 3) wok-frame positions where the spilled particles left the wok (StirFryEnv.spill_exits)."""
        return self.task.spill_exits()[0].cpu().numpy()

    def cooking_quality(self) -> dict[str, float]:
        """The task's cooking-quality measures now (StirFryEnv.cooking_quality; `StepInfo` has them as of the
        last cycle start)."""
        return {k: float(v[0]) for k, v in self.task.cooking_quality().items()}

    def render(self) -> np.ndarray:
        return self.env.render()[0].cpu().numpy()

    def close(self) -> None:
        if self.env is not None:
            self.env.close()
            self.env = None

    def __enter__(self) -> "TaskRollout":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass
class RolloutSeries:
    """Per-step series of an executed action sequence."""

    infos: list[StepInfo] = field(default_factory=list)
    frames: list[np.ndarray] = field(default_factory=list)   # human-view frames, when rendered
    cycle_maxima: list[float] = field(default_factory=list)  # maximum delta of each completed cycle

    def series(self, name: str) -> np.ndarray:
        return np.array([getattr(i, name) for i in self.infos])

    @property
    def success(self) -> bool:
        """The episode's success (spec.SUCCESS_RULE): the task's condition at the last step."""
        return bool(self.infos) and self.infos[-1].success

    def metrics(self) -> dict:
        return dict(
            steps=len(self.infos),
            completed_cycles=len(self.cycle_maxima),
            cycle_max_displacement=[round(x, 4) for x in self.cycle_maxima],
            max_displacement=round(float(self.series("displacement").max()), 4),
            spilled_particles=int(self.infos[-1].spill_count),
            peak_spatula_wok_force_N=round(float(self.series("spatula_wok_force").max()), 2),
            success=self.success,
        )


def run_actions(actions: np.ndarray, seed: int = 0, render: bool = False, progress: str | None = None,
                **options) -> RolloutSeries:
    """Execute (T, 12) world-frame tool poses from a seeded reset; `options` go to TaskRollout."""
    from tqdm import tqdm

    options.setdefault("camera_hz", None)
    options.setdefault("max_episode_steps", len(actions) + 1)
    if render:
        options.setdefault("render_size", 320)
    out = RolloutSeries()
    with TaskRollout(**options) as rollout:
        rollout.reset(seed=seed)
        for action in tqdm(actions, desc=progress, disable=progress is None, leave=False):
            _, info = rollout.step(action)
            out.infos.append(info)
            if render:
                out.frames.append(rollout.render())
        out.cycle_maxima = rollout.completed_cycle_maxima(out.infos[-1])
    return out


def one_torch_thread() -> None:
    """Worker start-up for rollouts in parallel processes: one torch thread each. Two 2-thread torch processes
    on 2 cores spin against each other and run several times slower than one after the other."""
    import torch

    torch.set_num_threads(1)
