"""One `stirfry-eval` episode: one method on one case, on the one task loop (stirfry_tasks.rollout), with the
per-step series the scores are computed from."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stirfry_tasks.rollout import RolloutBatch, torch_threads
from stirfry_tasks.spec import SPATULA, VIDEO_EVERY, WOK

from .cases import EvalCase
from .methods import METHODS, Actor, replay_actions

RENDER_SIZE = 256
EPISODE_TORCH_THREADS = 1  # every episode's, as in a worker process (run_batch)


@dataclass(frozen=True)
class RunSettings:
    """What every episode of a run shares."""

    policy: str                  # structured_transformer checkpoint
    act: str | None              # ACT checkpoint
    dataset: str                 # the dataset both were trained on (replay reads it)
    length: int                  # control steps per episode
    target: float                # the env's success target (simulator measure)
    image_size: int              # the top camera's, as the checkpoint was trained
    overrides: tuple[tuple[str, float], ...] = ()


@dataclass
class EpisodeRun:
    """What one episode leaves: per-step series, the completed cycles' maxima, the feedback rounds, and the
    frames when recorded."""

    method: str
    case: EvalCase
    cycle_maxima: list[float]
    spill: int
    rounds: list = field(default_factory=list)  # closed loop: the policy's FeedbackRound records
    series: dict[str, list] = field(default_factory=dict)
    frames: list[np.ndarray] = field(default_factory=list)
    overlays: list[np.ndarray] = field(default_factory=list)
    quality: dict[str, float] = field(default_factory=dict)  # the task's cooking-quality measures at the end
    spill_exits: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # wok-frame, where particles left


SERIES = ("displacement", "vision", "frame_displacement", "commanded_spatula", "achieved_spatula", "achieved_wok", "force",
          "success", "spill", "cycle", "unreached")


def episodes_in_turn(job, jobs: list, workers: int, unit: str = "episode"):
    """`job(j)` for each of `jobs`, in `workers` processes when more than one (`rollout.worker_pool`: forkserver,
    one torch thread each), yielded in the jobs' order as they finish, with a progress bar counting `unit`s
    (episodes, or batches of them). A stop (Ctrl-C, SIGTERM) cancels the jobs not yet started."""
    from tqdm import tqdm

    from stirfry_tasks.rollout import worker_pool

    pool = worker_pool(workers, job.__module__) if workers > 1 and len(jobs) > 1 else None
    try:
        yield from tqdm(pool.map(job, jobs) if pool else map(job, jobs), total=len(jobs), desc=f"{unit}s", unit=unit)
    finally:
        if pool:
            pool.shutdown(wait=False, cancel_futures=True)


def run_episode(method: str, case: EvalCase, settings: RunSettings, record: bool) -> EpisodeRun:
    """One episode of one method on one case (a batch of one, on the CPU)."""
    return run_batch(method, [case], settings, [record])[0]


@torch_threads(EPISODE_TORCH_THREADS)
def run_batch(method: str, cases: list[EvalCase], settings: RunSettings, record: list[bool],
              sim_backend: str = "physx_cpu") -> list[EpisodeRun]:
    """One method's episodes on `cases`, stepped together (stirfry_tasks.rollout.RolloutBatch: one GPU env of
    them all, or one CPU env each), its policy called once a step for the batch; `record[i]`: keep case i's
    frames. Each episode is what it is alone: the envs and each env's closed loop share nothing. It runs on one
    torch thread, as it does in a worker process (rollout.one_torch_thread), so that its rows are the same
    whatever --workers, --shard or --resume gave it: a policy's matmuls round differently on two threads, and
    the contact turns that rounding into another episode (a peak force 4 N apart)."""
    from stirfry_datasets.record import task_string
    from stirfry_policy.vision import measure, overlay

    how = METHODS[method]
    replay = replay_actions(Path(settings.dataset), settings.length) if how.checkpoint == "replay" else None
    actor = Actor(how, settings.policy, settings.act, settings.overrides, replay, settings.length,
                  [task_string(c.material) for c in cases])
    series = [{k: [] for k in SERIES} for _ in cases]
    frames, overlays = [[] for _ in cases], [[] for _ in cases]
    with RolloutBatch([(c.material, c.particles) for c in cases], sim_backend=sim_backend,
                      camera_size=settings.image_size, max_episode_steps=settings.length, render_size=RENDER_SIZE) as batch:
        observations, infos = batch.reset([c.seed for c in cases], target_displacement=settings.target)
        actor.reset(cases[0].seed)
        for t in range(settings.length):
            actions = actor(t, observations)
            seen = list(zip(observations, infos))
            observations, infos = batch.step(actions)  # a frame the actor did not read renders beside this step
            for i, (obs, info) in enumerate(seen):
                if obs.new_frame:  # the vision measure beside the simulator's
                    m = measure(obs.image)
                    series[i]["vision"].append(np.nan if m is None else m.displacement)
                    series[i]["frame_displacement"].append(info.displacement)
                    if record[i]:
                        overlays[i].append(overlay(obs.image, m))
            for i, (obs, info, action) in enumerate(zip(observations, infos, actions)):
                s = series[i]
                s["displacement"].append(info.displacement)
                s["commanded_spatula"].append(np.asarray(action[SPATULA], np.float64))
                s["achieved_spatula"].append(obs.tool_poses[SPATULA].astype(np.float64))
                s["achieved_wok"].append(obs.tool_poses[WOK].astype(np.float64))
                s["force"].append(info.spatula_wok_force)
                s["success"].append(info.success)
                s["spill"].append(info.spill_count)
                s["cycle"].append(info.cycle)
                s["unreached"].append(info.ik_failed or info.action_clipped)
                if record[i] and t % VIDEO_EVERY == 0:
                    frames[i].append(batch.render(i))
        runs = []
        for i, (case, info) in enumerate(zip(cases, infos)):
            band = actor.blade_band_moves(i)
            if band is not None:
                series[i]["blade_band_move"] = band
            quality = {k: round(v, 4) for k, v in batch.cooking_quality(i).items()}
            rounds = list(actor.policy.feedback_rounds(i)) if how.feedback else []
            runs.append(EpisodeRun(method, case, batch.completed_cycle_maxima(i, info), info.spill_count, rounds,
                                   series[i], frames[i], overlays[i], quality, batch.spill_exits(i)))
    return runs
