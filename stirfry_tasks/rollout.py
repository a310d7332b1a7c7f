"""The one loop that runs the suite's tasks (StirFry-v1 by default) for every caller: dataset recording, the LeRobot env adapter,
`stirfry-eval`, `make demo` and the benchmarks.

`TaskRollout` makes the task's env (`task=`, one of `stirfry_tasks.TASKS`), resets it with a seed (and optionally a target), steps it with 12-D world-frame
tool poses and reads back one `Observation` and one `StepInfo` per control step, as numpy, for one env
(`reset`/`step`) or for each env of a GPU-simulated batch (`reset_all`/`step_all`, `num_envs`,
`sim_backend="physx_cuda"`). The top camera is rendered only at `camera_hz` and held in between (what a 10 Hz
camera gives a 50 Hz controller), and read back when `Observation.image` is first read, so that it renders beside
the caller's work until then; `camera_hz=None` renders none. `RolloutBatch` steps several contents
together: one GPU env of them all, or one CPU env each (ManiSkill's CPU simulation holds one env).
`run_actions` executes a fixed action sequence with a `TaskRollout` and keeps the per-step series.
"""

from __future__ import annotations

import gc
import os
from contextlib import contextmanager
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np

from . import spec


class TopFrame:
    """A top-camera frame of a rollout's envs: its picture (`WokSceneEnv.start_top_image`), read back and made numpy
    on first use, so that the rendering runs beside whatever the caller does until then."""

    def __init__(self, picture):
        self._picture, self._images = picture, None

    def images(self) -> np.ndarray:
        """(num_envs, H, W, 3) uint8, waiting for the rendering on the first call."""
        if self._images is None:
            self._images = self._picture.read().cpu().numpy()
            self._picture = None
        return self._images


@dataclass
class Observation:
    """What the robot and the privileged observer see before a control step."""

    tool_poses: np.ndarray          # (12,) float32 achieved [wok | spatula] poses (spec.WOK, spec.SPATULA)
    environment_state: np.ndarray   # (5,) float32, spec.ENV_STATE_NAMES
    frame: TopFrame | None          # the top camera's frame (held between frames), None without a camera
    new_frame: bool                 # the frame was rendered for this step (not held from an earlier one)
    env: int = 0                    # which of the frame's envs this observation is of

    @property
    def image(self) -> np.ndarray | None:
        """(H, W, 3) uint8 top-camera image, None without a camera. The first read of a new frame waits for its
        rendering: a caller that reads it later (after stepping on) lets it render beside its work."""
        return None if self.frame is None else self.frame.images()[self.env]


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
    def from_info(cls, info: dict, reward=None, terminated=None, truncated=None, env: int = 0) -> "StepInfo":
        """Env `env`'s entries of the task's batched `info` (torch tensors or numpy arrays)."""
        item = lambda x: x[env].item() if x is not None else None  # noqa: E731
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
SIM_BACKENDS = ("physx_cpu", "physx_cuda")  # ManiSkill's: one env on the CPU, a batch of them on a GPU


HEAP = os.environ.get("STIRFRY_HEAP", "frozen")  # "scanned": every collection scans the whole heap (a baseline)
if HEAP not in ("frozen", "scanned"):
    raise ValueError(f"STIRFRY_HEAP={HEAP!r}: use 'frozen' (the default) or 'scanned' (the heap left to every "
                     "collection, as before: a benchmark's baseline)")
_heap_frozen = False
TOP_FRAME = os.environ.get("STIRFRY_TOP_FRAME", "beside")  # "within_step": TaskRollout's default render_beside=False
if TOP_FRAME not in ("beside", "within_step"):
    raise ValueError(f"STIRFRY_TOP_FRAME={TOP_FRAME!r}: use 'beside' (the default: the top camera renders beside the "
                     "caller's work until the image is read) or 'within_step' (rendered and read back within the "
                     "step, as before; a benchmark's baseline)")


def freeze_imported_heap() -> None:
    """Once per process, before its first env: every object alive (the imported torch, LeRobot, ManiSkill and
    SAPIEN, ~0.5 M objects) moved out of the garbage collector's scans (gc.freeze, after one collection so that
    no garbage is kept). ManiSkill clears a scene with gc.collect(), three times an episode, and each took
    0.4-0.5 s over that heap; a frozen heap's takes a millisecond. Nothing that runs changes. Nothing under
    `STIRFRY_HEAP=scanned`."""
    global _heap_frozen
    if not _heap_frozen and HEAP == "frozen":
        gc.collect()
        gc.freeze()
        _heap_frozen = True


class TaskRollout:
    """The env of the suite's task `task` (state observations) stepped by its caller: one env on ManiSkill's CPU
    simulation, or `num_envs` of the same content on its GPU simulation (`sim_backend="physx_cuda"`, GPU
    rendering). The env is made on first reset, so the object can be built in one process and used in another
    (LeRobot's forkserver workers)."""

    def __init__(self, *, task: str = spec.DEFAULT_TASK, content: str = "rice", num_particles: int = 200, camera_size: int = spec.CAMERA_SIZE,
                 camera_hz: int | None = spec.CAMERA_HZ, max_episode_steps: int = spec.EPISODE_LENGTH,
                 render_size: int | None = None, num_envs: int = 1, sim_backend: str = "physx_cpu",
                 render_beside: bool | None = None, **env_kwargs):
        if camera_hz is not None and not 0 < camera_hz <= spec.CONTROL_FREQ:
            raise ValueError(f"camera_hz={camera_hz}: use 1..{spec.CONTROL_FREQ} (the control rate), or None for no camera")
        check_batch(num_envs, sim_backend)
        gpu = sim_backend == "physx_cuda"
        self.kwargs = dict(content=content, num_particles=num_particles, top_camera_size=camera_size,
                           max_episode_steps=max_episode_steps, render_backend="gpu" if gpu else "cpu", obs_mode="state",
                           **(dict(num_envs=num_envs, sim_backend=sim_backend) if gpu else {}), **env_kwargs)
        if render_size is not None:  # the human-view camera behind render()
            self.kwargs.update(render_mode="rgb_array", human_render_camera_configs=dict(width=render_size, height=render_size))
        self.task_id = task
        self.num_envs = num_envs
        self.hold = None if camera_hz is None else max(1, round(spec.CONTROL_FREQ / camera_hz))
        # the top camera's frame is read back when first used, so that it renders beside the caller's work until
        # then (the next step's physics, say); False: read back within its step (a benchmark's baseline); None:
        # STIRFRY_TOP_FRAME's (True unless it is "within_step")
        self.render_beside = TOP_FRAME == "beside" if render_beside is None else render_beside
        self.env = None
        self.steps = 0
        self._frame = None

    @property
    def task(self):
        """The task's env itself (e.g. `StirFryEnv`), for what the loop does not carry."""
        return self.env.unwrapped

    def reset(self, seed: int | None = None, target_displacement: float | None = None) -> tuple[Observation, StepInfo]:
        """Reset one env (`num_envs=1`) -> its observation and info."""
        obs, infos = self.reset_all(None if seed is None else [seed], target_displacement)
        return obs[0], infos[0]

    def step(self, action: np.ndarray) -> tuple[Observation, StepInfo]:
        """Step one env (`num_envs=1`) with a (12,) action -> its observation and info."""
        obs, infos = self.step_all(np.asarray(action)[None])
        return obs[0], infos[0]

    def reset_all(self, seeds: list[int] | None = None, target_displacement: float | None = None
                  ) -> tuple[list[Observation], list[StepInfo]]:
        """Reset every env, env i with seeds[i] -> each env's observation and info."""
        if seeds is not None and len(seeds) != self.num_envs:
            raise ValueError(f"{len(seeds)} seeds for {self.num_envs} envs: give one seed per env")
        if self.env is None:
            import stirfry_tasks  # registers the suite's tasks (loads SAPIEN)

            stirfry_tasks.task_class(self.task_id)  # an unknown task: one error that lists the tasks
            freeze_imported_heap()
            self.env = gym.make(self.task_id, **self.kwargs)
        options = None if target_displacement is None else {"target_displacement": target_displacement}
        seed = None if seeds is None else (int(seeds[0]) if self.num_envs == 1 else [int(s) for s in seeds])
        self.env.reset(seed=seed, options=options)
        self.steps = 0
        info = self.task.get_info()
        return self._observe(info), self._infos(info)

    def step_all(self, actions: np.ndarray) -> tuple[list[Observation], list[StepInfo]]:
        """Step every env with (num_envs, 12) actions -> each env's observation and info."""
        actions = np.asarray(actions, dtype=np.float32)
        if actions.ndim != 2 or len(actions) != self.num_envs:
            raise ValueError(f"actions of shape {actions.shape} for {self.num_envs} envs: give (num_envs, action dim)")
        _, reward, terminated, truncated, info = self.env.step(actions[0] if self.num_envs == 1 else actions)
        self.steps += 1
        return self._observe(info), self._infos(info, reward, terminated, truncated)

    def _infos(self, info: dict, *ends) -> list[StepInfo]:
        if self.num_envs > 1:  # one device-to-host copy per entry, not one per env
            info = {k: v.cpu().numpy() if hasattr(v, "cpu") else v for k, v in info.items()}
            ends = tuple(np.atleast_1d(x.cpu().numpy() if hasattr(x, "cpu") else x) for x in ends)
        return [StepInfo.from_info(info, *ends, env=i) for i in range(self.num_envs)]

    def _observe(self, info: dict) -> list[Observation]:
        new_frame = self.hold is not None and self.steps % self.hold == 0
        if new_frame:
            self._frame = TopFrame(self.task.start_top_image())
            if not self.render_beside:
                self._frame.images()
        poses = info["tool_poses"].cpu().numpy().astype(np.float32)
        state = self.task.environment_state(info).cpu().numpy().astype(np.float32)
        return [Observation(tool_poses=poses[i], environment_state=state[i], frame=self._frame, new_frame=new_frame, env=i)
                for i in range(self.num_envs)]

    def joints(self, env: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """(14,) joint positions and (14,) velocities of env `env`, [wok arm 7 | spatula arm 7]."""
        agents = self.task.agent.agents
        return (np.concatenate([a.robot.get_qpos()[env].cpu().numpy() for a in agents]),
                np.concatenate([a.robot.get_qvel()[env].cpu().numpy() for a in agents]))

    def completed_cycle_maxima(self, info: StepInfo, env: int = 0) -> list[float]:
        """The maximum delta of each completed cycle so far of env `env` (the cycle in progress has none yet)."""
        done = max(info.cycle - 1, 0)
        return self.task.completed_cycle_maxima()[env, :done].tolist()

    def spill_exits(self, env: int = 0) -> np.ndarray:
        """(n_spilled, 3) wok-frame positions where env `env`'s spilled particles left the wok (StirFryEnv.spill_exits)."""
        return self.task.spill_exits()[env].cpu().numpy()

    def cooking_quality(self, env: int = 0) -> dict[str, float]:
        """Env `env`'s cooking-quality measures now (StirFryEnv.cooking_quality; `StepInfo` has them as of the
        last cycle start)."""
        return {k: float(v[env]) for k, v in self.task.cooking_quality().items()}

    def render(self, env: int = 0) -> np.ndarray:
        return self.env.render()[env].cpu().numpy()

    def close(self) -> None:
        if self.env is not None:
            self.env.close()
            self.env = None

    def __enter__(self) -> "TaskRollout":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def check_batch(num_envs: int, sim_backend: str) -> None:
    """One error for a batch ManiSkill cannot simulate, naming the fix."""
    if sim_backend not in SIM_BACKENDS:
        raise ValueError(f"sim_backend={sim_backend!r}: choose one of {list(SIM_BACKENDS)}")
    if not isinstance(num_envs, int) or num_envs < 1:
        raise ValueError(f"num_envs={num_envs!r}: give a whole number of envs >= 1")
    if num_envs > 1 and sim_backend == "physx_cpu":
        raise ValueError(f"num_envs={num_envs}: ManiSkill's CPU simulation holds one env; use sim_backend='physx_cuda' "
                         "on a GPU, or a RolloutBatch of one CPU env per content")


class RolloutBatch:
    """Several contents, given as (material, particle count) pairs, stepped together: on the GPU one
    `TaskRollout` with an env per content (they must share material and count: ManiSkill builds one particle
    set for the whole batch, and draws the particles' size, density and friction once, from the first env's
    seed; each env draws its own cohesion, viscosity and pile), on the CPU one single-env `TaskRollout` per
    content. Either way env i is content i, and `reset`/`step` take and give one entry per content."""

    def __init__(self, contents: list[tuple[str, int]], *, sim_backend: str = "physx_cpu", **options):
        if not contents:
            raise ValueError("a RolloutBatch needs at least one content")
        check_batch(len(contents) if sim_backend == "physx_cuda" else 1, sim_backend)
        if sim_backend == "physx_cuda":
            if len(set(contents)) > 1:
                raise ValueError(f"a GPU batch holds one material and particle count, got {sorted(set(contents))}: "
                                 "batch contents that share both (stirfry_eval.cases.sample_cases(batch=...))")
            (material, particles), = set(contents)
            self.rollouts = [TaskRollout(content=material, num_particles=particles, num_envs=len(contents),
                                         sim_backend=sim_backend, **options)]
            self.slots = [(self.rollouts[0], i) for i in range(len(contents))]
        else:
            self.rollouts = [TaskRollout(content=m, num_particles=n, **options) for m, n in contents]
            self.slots = [(r, 0) for r in self.rollouts]

    def __len__(self) -> int:
        return len(self.slots)

    def reset(self, seeds: list[int], target_displacement: float | None = None) -> tuple[list[Observation], list[StepInfo]]:
        if len(seeds) != len(self):
            raise ValueError(f"{len(seeds)} seeds for a batch of {len(self)} contents: give one seed per content")
        return self._each(lambda r, rows: r.reset_all(list(seeds[rows]), target_displacement))

    def step(self, actions: np.ndarray) -> tuple[list[Observation], list[StepInfo]]:
        """(contents, 12) actions, row i for content i."""
        actions = np.asarray(actions)
        if actions.ndim != 2 or len(actions) != len(self):
            raise ValueError(f"actions of shape {actions.shape} for a batch of {len(self)} contents: give (contents, action dim)")
        return self._each(lambda r, rows: r.step_all(actions[rows]))

    def _each(self, call) -> tuple[list[Observation], list[StepInfo]]:
        """`call(rollout, its contents' slice)` for each rollout, their observations and infos joined in content order."""
        obs, infos, first = [], [], 0
        for r in self.rollouts:
            o, i = call(r, slice(first, first + r.num_envs))
            obs += o
            infos += i
            first += r.num_envs
        return obs, infos

    def completed_cycle_maxima(self, content: int, info: StepInfo) -> list[float]:
        rollout, env = self.slots[content]
        return rollout.completed_cycle_maxima(info, env)

    def spill_exits(self, content: int) -> np.ndarray:
        rollout, env = self.slots[content]
        return rollout.spill_exits(env)

    def cooking_quality(self, content: int) -> dict[str, float]:
        rollout, env = self.slots[content]
        return rollout.cooking_quality(env)

    def render(self, content: int) -> np.ndarray:
        rollout, env = self.slots[content]
        return rollout.render(env)

    def close(self) -> None:
        for r in self.rollouts:
            r.close()

    def __enter__(self) -> "RolloutBatch":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass
class RolloutSeries:
    """Per-step series of an executed action sequence."""

    infos: list[StepInfo] = field(default_factory=list)
    tool_poses: list[np.ndarray] = field(default_factory=list)  # (12,) achieved [wok | spatula] poses after each step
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
            obs, info = rollout.step(action)
            out.infos.append(info)
            out.tool_poses.append(obs.tool_poses)
            if render:
                out.frames.append(rollout.render())
        out.cycle_maxima = rollout.completed_cycle_maxima(out.infos[-1])
    return out


@contextmanager
def torch_threads(n: int):
    """torch's intra-op threads set to `n` inside the block (or the call it decorates), and back to what they
    were after it."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def worker_pool(workers: int, preload: str):
    """A pool of `workers` rollout processes: forked from a forkserver (never from a process that holds a renderer
    or torch threads), one torch thread each. The server imports `preload`, the module of the pool's jobs, once,
    so each worker starts with the stack imported instead of importing torch, ManiSkill and LeRobot itself: a
    pool of two was ready in 7.1-7.3 s against 8.6-10.1 s, though whole commands show no gain, the command's own
    process importing the same stack meanwhile (docs/design.md)."""
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    context = get_context("forkserver")
    context.set_forkserver_preload([preload])  # no effect once this process's server runs: it has it already
    return ProcessPoolExecutor(workers, mp_context=context, initializer=one_torch_thread)


def one_torch_thread() -> None:
    """Worker start-up for rollouts in parallel processes: one torch thread each. Two 2-thread torch processes
    on 2 cores spin against each other and run several times slower than one after the other."""
    import torch

    torch.set_num_threads(1)
