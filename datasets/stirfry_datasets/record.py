"""Execute bimanual trajectories in a task of the suite (StirFry-v1, WokServe-v1) and write them as LeRobot v3 datasets (LeRobot's own API).

One episode = one trajectory of commanded 12-D tool poses executed from a reset. Each frame t holds the
observation before action t (achieved tool poses, joint state, top image, content state) and action t.
The top camera is rendered at `image_hz` (the paper's camera runs at 10 Hz) and held in between, which is
what a 10 Hz camera gives a 50 Hz controller.

With `workers` > 1 the episodes are simulated in that many processes (`rollout.worker_pool`: forkserver, one
torch thread each) and their frames written in order by this one, so the dataset is the same as with one worker.

Writes are atomic: the dataset is built in a temporary folder beside `root` and renamed into place only when
complete; an existing `root` is refused unless `overwrite=True`. Each simulated episode's frames are kept, as
it finishes, in `<root>.partial/` (one atomically written .npz per episode, named by its index and a hash of
what made it), which a completed write removes. A stopped write (Ctrl-C, SIGTERM, SIGKILL, a full disk) leaves
it, and `resume=True` (`--resume`) re-simulates only the episodes it lacks: the frames are the ones the
simulation gave, so the dataset is the one an uninterrupted write gives.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import shutil
import sys
import tempfile
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np
from tqdm import tqdm

from stirfry_tasks.files import LockedError, atomic_write, file_lock, raise_if_stopped, terminate_raises
from stirfry_tasks.motions import TASK_PHASES
from stirfry_tasks.rollout import TaskRollout, torch_threads, worker_pool
from stirfry_tasks.spec import (ACTION, ARM_OF_TOOL, CONTROL_FREQ, DEFAULT_TASK, ENV_STATE, ENV_STATE_NAMES, IMAGE,
                                POSE_NAMES, SIM_FREQ, SPATULA, STATE, WOK)

ROBOT_TYPE = "bimanual_panda_wok_spatula"
JOINT_NAMES = [f"{arm}_joint{i}" for arm in ("left", "right") for i in range(1, 8)]
SPLITS_FILE = "meta/stirfry_episodes.json"


def features(image_size: int) -> dict:
    f32 = "float32"
    return {
        STATE: dict(dtype=f32, shape=(len(POSE_NAMES),), names=list(POSE_NAMES)),
        IMAGE: dict(dtype="video", shape=(image_size, image_size, 3), names=["height", "width", "channels"]),
        ENV_STATE: dict(dtype=f32, shape=(len(ENV_STATE_NAMES),), names=list(ENV_STATE_NAMES)),
        ACTION: dict(dtype=f32, shape=(len(POSE_NAMES),), names=list(POSE_NAMES)),
        "joints.position": dict(dtype=f32, shape=(14,), names=JOINT_NAMES),
        "joints.velocity": dict(dtype=f32, shape=(14,), names=JOINT_NAMES),
        "phase": dict(dtype="int64", shape=(1,), names=["phase"]),
        "cycle": dict(dtype="int64", shape=(1,), names=["cycle"]),
        "scale": dict(dtype=f32, shape=(1,), names=["scale"]),
    }


@dataclass
class EpisodeSpec:
    """What to execute, and the metadata a loader picks splits by."""

    actions: np.ndarray          # (T, 12) commanded world-frame tool poses
    phase: np.ndarray            # (T,) index into TASK_PHASES[task]
    cycle: np.ndarray            # (T,)
    content: str = "rice"
    env_seed: int = 0
    scale: float = 1.0
    split: str = "train"
    source: str = "demonstrator"
    extra: dict = field(default_factory=dict)
    task: str = DEFAULT_TASK     # the suite's task it is executed in (stirfry_tasks.TASKS)
    particles: int | None = None  # the content's pieces (None: the writer's num_particles)

    def meta(self) -> dict:
        portion = {} if self.particles is None else dict(particles=self.particles)
        return dict(content=self.content, env_seed=self.env_seed, scale=self.scale, split=self.split,
                    source=self.source, frames=len(self.actions), task=self.task, **portion, **self.extra)


def validate_actions(actions: np.ndarray, where: str) -> None:
    """One clear error for NaN, wrong shape or poses the arms cannot reach, naming the row."""
    actions = np.asarray(actions)
    if actions.ndim != 2 or actions.shape[1] != 12:
        raise ValueError(f"{where}: expected (T, 12) poses [left xyz rpy | right xyz rpy], got shape {actions.shape}")
    bad = np.nonzero(~np.isfinite(actions).all(axis=1))[0]
    if len(bad):
        raise ValueError(f"{where}: row {bad[0]} contains NaN/inf")
    from stirfry_tasks.agents import LEFT_BASE, RIGHT_BASE

    for tool, base, pose in (("wok", LEFT_BASE, WOK), ("spatula", RIGHT_BASE, SPATULA)):
        xyz = actions[:, pose][:, :3]
        reach = np.linalg.norm(xyz - base.p, axis=1)
        out = np.nonzero((reach > 0.80) | (xyz[:, 2] < 0.02))[0]
        if len(out):
            r = out[0]
            raise ValueError(f"{where}: row {r}: {ARM_OF_TOOL[tool]} tool pose ({tool}) {np.round(xyz[r], 3).tolist()} "
                             f"is unreachable ({reach[r]:.2f} m from its arm base, limit 0.80 m; z must be >= 0.02 m "
                             "above the table)")


def execute(spec: EpisodeSpec, image_size: int, image_hz: int, num_particles: int) -> Iterator[dict]:
    """Run one episode in its task and yield LeRobot frames: the observation before action t, and action t."""
    num_particles = num_particles if spec.particles is None else spec.particles
    rollout = TaskRollout(task=spec.task, content=spec.content, num_particles=num_particles, camera_size=image_size,
                          camera_hz=image_hz, max_episode_steps=len(spec.actions) + 1)
    with rollout:
        obs, _ = rollout.reset(seed=spec.env_seed)
        for t, action in enumerate(spec.actions):
            qpos, qvel = rollout.joints()
            # action t is stepped before obs's frame is read: the camera renders it beside the step's physics
            next_obs, _ = rollout.step(action)
            yield {
                STATE: obs.tool_poses,
                IMAGE: obs.image,
                ENV_STATE: obs.environment_state,
                ACTION: np.asarray(action, dtype=np.float32),
                "joints.position": qpos.astype(np.float32),
                "joints.velocity": qvel.astype(np.float32),
                "phase": np.array([spec.phase[t]], dtype=np.int64),
                "cycle": np.array([spec.cycle[t]], dtype=np.int64),
                "scale": np.array([spec.scale], dtype=np.float32),
                "task": task_string(spec.content, spec.task),
            }
            obs = next_obs


@torch_threads(1)
def execute_all(spec: EpisodeSpec, image_size: int, image_hz: int, num_particles: int) -> list[dict]:
    """`execute`'s frames as a list (what a worker process sends back), on one torch thread in this process too, as
    in a worker: ManiSkill's tensors are too small to split, and a second thread's OpenMP spinning holds the core the
    camera draws on (the states are the same bit for bit with one thread or two)."""
    return list(execute(spec, image_size, image_hz, num_particles))


LANGUAGE_TASKS = {"StirFry-v1": "stir-fry {content}", "WokServe-v1": "serve the {content} onto the plate",
                  "WokFlip-v1": "toss the {content}"}
DATASET_TASKS = ("StirFry-v1", "WokServe-v1")  # the tasks whose bimanual episodes the datasets hold


def require_dataset_task(task: str, what: str) -> None:
    """One clear error for a task of the suite that `what` (a CLI) has nothing for yet: WokFlip-v1 is one arm,
    with no demonstrator or policy (docs/design.md, "WokFlip-v1")."""
    if task not in DATASET_TASKS:
        raise ValueError(f"{what} has nothing for {task} yet: it is one arm, with no demonstrator, dataset or policy "
                         f"(docs/design.md, \"WokFlip-v1\"; run it with gym.make({task!r})); it handles "
                         f"{' and '.join(DATASET_TASKS)}")


def task_string(content: str, task: str = DEFAULT_TASK) -> str:
    """The language task of an episode (LeRobot's `task`), the same in datasets and the LeRobot env."""
    return LANGUAGE_TASKS[task].format(content=content)


def task_of_string(language: str) -> str | None:
    """The suite's task whose language task (`task_string`) this is, or None."""
    import re

    return next((task for task, template in LANGUAGE_TASKS.items()
                 if re.fullmatch(re.escape(template).replace(re.escape("{content}"), r"\w+"), language)), None)


def write_stirfry_metadata(root: Path, repo_id: str, task: str, records: list[dict], made: dict,
                           shard: tuple[int, int, int] | None = None) -> None:
    """`meta/stirfry_episodes.json` (the task, the splits, each episode's metadata, how the episodes were made
    and, for a shard, which) and the dataset card, into the dataset at `root`."""
    splits = {s: [r["episode_index"] for r in records if r["split"] == s] for s in ("train", "val", "test")}
    meta = dict(task=task, splits=splits, episodes=records, made=made)
    if shard is not None:
        meta["shard"] = dict(zip(("index", "count", "episodes_in_all"), shard))
    (root / SPLITS_FILE).write_text(json.dumps(meta, indent=2) + "\n")
    counts = sorted({r["particles"] for r in records if "particles" in r})  # episodes of their own portion
    particles = (str(made["num_particles"]) if not counts else
                 f"{counts[0]}-{counts[-1]} (each episode's count in `{SPLITS_FILE}`)")
    dataset_card(repo_id, task, records, made["image_size"], made["image_hz"], particles,
                 made["card"]).save(root / "README.md")


def partial_folder(root: Path) -> Path:
    """Where a write of `root` keeps its finished episodes until it completes."""
    root = Path(root)
    return root.with_name(root.name + ".partial")


def episode_key(spec: EpisodeSpec, image_size: int, image_hz: int, num_particles: int) -> str:
    """A hash of everything an episode's frames depend on: a kept episode is reused only for the same episode."""
    digest = hashlib.sha256()
    for array in (spec.actions, spec.phase, spec.cycle):
        digest.update(np.ascontiguousarray(array).tobytes())
    digest.update(json.dumps([spec.meta(), image_size, image_hz, num_particles], sort_keys=True, default=str).encode())
    return digest.hexdigest()[:16]


def save_frames(path: Path, frames: list[dict]) -> None:
    """An episode's frames as one .npz (each feature stacked over time), written atomically."""
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **{k: np.stack([f[k] for f in frames]) for k in frames[0] if k != "task"},
                        task=np.array(frames[0]["task"]))
    atomic_write(path, buffer.getvalue())


def load_frames(path: Path) -> list[dict] | None:
    """The frames `save_frames` wrote, or None when the file cannot be read (it is then simulated again)."""
    try:
        with np.load(path, allow_pickle=False) as data:
            columns = {k: data[k] for k in data.files}
    except (OSError, ValueError, EOFError):
        return None
    task = str(columns.pop("task"))
    return [{**{k: v[t] for k, v in columns.items()}, "task": task} for t in range(len(columns[ACTION]))]


def write_dataset(root: Path, repo_id: str, episodes: Iterable[EpisodeSpec], *,
                  image_size: int = 96, image_hz: int = 10, num_particles: int = 200, overwrite: bool = False,
                  card: str = "", workers: int = 1, resume: bool = False,
                  shard: tuple[int, int, int] | None = None, blade_height: str = "scaled") -> Path:
    """Execute `episodes` (in `workers` processes) and write them as one LeRobot dataset at `root`, atomically;
    `resume`: reuse the episodes an interrupted write of `root` kept (module docstring); `shard`: (k, n, the
    whole run's episodes) when these are shard k of n of a bigger run (stirfry_datasets.shards); `blade_height`:
    how its scaled copies hold the blade over the bowl (demonstrator.scale_demo), kept in `made`."""
    if workers < 1:
        raise ValueError(f"workers={workers}: give 1 or more processes")
    root = Path(root).resolve()
    if root.exists() and not overwrite:
        raise FileExistsError(f"{root} exists; pass --overwrite to replace it")
    root.parent.mkdir(parents=True, exist_ok=True)
    kept_folder = partial_folder(root)
    kept_folder.mkdir(exist_ok=True)
    try:
        with file_lock(kept_folder / ".lock", wait=False, what="(another write of this dataset)"):
            try:
                return _write_locked(root, repo_id, list(episodes), kept_folder, image_size=image_size,
                                     image_hz=image_hz, num_particles=num_particles, overwrite=overwrite, card=card,
                                     workers=workers, resume=resume, shard=shard, blade_height=blade_height)
            finally:  # a completed write, or one that kept no episode, leaves no partial folder
                if not any(kept_folder.glob("*.npz")):
                    shutil.rmtree(kept_folder, ignore_errors=True)
    except LockedError as exc:
        raise FileExistsError(f"{root} is being written by another process ({exc}); wait for it, or write "
                              "another --root") from None


def _write_locked(root: Path, repo_id: str, specs: list[EpisodeSpec], kept_folder: Path, *, image_size: int,
                  image_hz: int, num_particles: int, overwrite: bool, card: str, workers: int, resume: bool,
                  shard: tuple[int, int, int] | None, blade_height: str) -> Path:
    """write_dataset's work, with the write's lock held."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    kept_files = sorted(kept_folder.glob("*.npz"))
    if kept_files and not resume:
        if not overwrite:
            raise FileExistsError(f"{kept_folder} holds {len(kept_files)} finished episode(s) of an interrupted write "
                                  f"of {root}; pass --resume to keep them, or --overwrite to discard them")
        for path in kept_files:
            path.unlink()
    tasks = sorted({spec.task for spec in specs})
    if len(tasks) > 1:
        raise ValueError(f"one dataset holds one task; these episodes are of {tasks}: write one dataset each")
    for index, spec in enumerate(specs):  # all checked before any simulation
        validate_actions(spec.actions, f"episode {index} ({spec.source})")
    if not specs:
        raise ValueError("no episodes to write")
    kept_paths = [kept_folder / f"{i:05d}-{episode_key(s, image_size, image_hz, num_particles)}.npz"
                  for i, s in enumerate(specs)]
    kept = {i: frames for i, path in enumerate(kept_paths) if path.is_file() and (frames := load_frames(path))}
    if resume:
        print(f"stirfry-data: resuming: {len(kept)} of {len(specs)} episodes kept in {kept_folder}", file=sys.stderr)
    for path in kept_folder.glob("*.npz"):  # episodes of another write (other specs): not this dataset's
        if path not in kept_paths:
            path.unlink()
    ds = None
    with terminate_raises(), staged(root) as tmp_root:
        try:
            ds = LeRobotDataset.create(repo_id=repo_id, fps=CONTROL_FREQ, features=features(image_size),
                                       root=tmp_root, robot_type=ROBOT_TYPE, use_videos=True)
            records = []
            todo = [s for i, s in enumerate(specs) if i not in kept]
            run = partial(execute_all, image_size=image_size, image_hz=image_hz, num_particles=num_particles)
            with worker_pool(workers, __name__) if workers > 1 and len(todo) > 1 else _InProcess() as pool:
                simulated = pool.map(run, todo)
                for index, spec in enumerate(tqdm(specs, desc="episodes", unit="ep")):
                    frames = kept.get(index)
                    if frames is None:
                        frames = next(simulated)
                        save_frames(kept_paths[index], frames)
                    for frame in frames:
                        ds.add_frame(frame)
                    ds.save_episode()
                    records.append(dict(episode_index=index, **spec.meta()))
                    raise_if_stopped()
            ds.finalize()
            images = tmp_root / "images"  # LeRobot's frame staging folder, empty once videos are encoded
            if images.exists() and not any(p.is_file() for p in images.rglob("*")):
                shutil.rmtree(images)
            write_stirfry_metadata(tmp_root, repo_id, tasks[0], records,
                                   dict(image_size=image_size, image_hz=image_hz, num_particles=num_particles,
                                        blade_height=blade_height, card=card),
                                   shard)
        except BaseException:
            finished = len(list(kept_folder.glob("*.npz")))
            if finished:
                print(f"stirfry-data: stopped; {finished} finished episode(s) kept in {kept_folder}: run the same "
                      "command with --resume to continue", file=sys.stderr)
            raise
        finally:
            if ds is not None:
                ds.finalize()  # idempotent; closes LeRobot's writers so nothing writes into staging after removal
    for path in kept_paths:  # the dataset holds them now
        path.unlink(missing_ok=True)
    return root


class _InProcess:
    """The executor interface over this process (one worker): lazy `map`, nothing to shut down."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    @staticmethod
    def map(fn, items):
        return map(fn, items)


STAGING_OWNER = "owner.pid"  # in each staging folder: the writing process


@contextmanager
def staged(root: Path) -> Iterator[Path]:
    """A staging folder beside `root` (holding its writer's pid; the stale ones of killed writers removed first):
    yields the path to build the dataset at inside it, renames that over `root` when the block completes, and
    removes the folder in every case."""
    stale = remove_stale_staging(root)
    if stale:
        print(f"stirfry-data: removed {len(stale)} staging folder(s) of {root} left by interrupted writes: "
              + ", ".join(p.name for p in stale), file=sys.stderr)
    staging = Path(tempfile.mkdtemp(prefix=f".{root.name}.", dir=root.parent))
    try:
        (staging / STAGING_OWNER).write_text(str(os.getpid()))
        yield staging / "dataset"
        if root.exists():
            root.rename(staging / "replaced")
        (staging / "dataset").rename(root)
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def remove_stale_staging(root: Path) -> list[Path]:
    """Remove the staging folders of `root` whose writer is gone (killed, e.g. by SIGKILL); -> those removed.
    A folder without an owner file counts as stale once it is a minute old."""
    stale = []
    for folder in root.parent.glob(f".{root.name}.*"):
        if not folder.is_dir():
            continue
        try:
            alive = _process_alive(int((folder / STAGING_OWNER).read_text()))
        except (OSError, ValueError):
            alive = time.time() - folder.stat().st_mtime < 60
        if not alive:
            shutil.rmtree(folder, ignore_errors=True)
            stale.append(folder)
    return stale


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def require_dataset(root: Path) -> Path:
    """`root` if it holds a LeRobot dataset (meta/info.json), else one clear error, locally: LeRobot's own
    reader would try the Hugging Face Hub for a folder that is not a dataset, and fail offline."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: no such folder; give the --root a stirfry-data command wrote")
    if not (root / "meta" / "info.json").is_file():
        raise FileNotFoundError(f"{root}: not a LeRobot dataset (no meta/info.json); give the --root a stirfry-data "
                                "command wrote, or write one with `stirfry-data generate --root DIR`")
    return root


def read_episodes(root: Path, columns: tuple[str, ...] = (ACTION, "phase", "cycle")) -> dict[int, dict[str, np.ndarray]]:
    """{episode_index: {column: (T, ...) array in frame order}} straight from the dataset's parquet files."""
    import pandas as pd

    from .check import damaged, damaged_dataset

    files = sorted(require_dataset(root).glob("data/*/*.parquet"))
    tables = []
    for f in files:
        try:
            tables.append(pd.read_parquet(f))
        except Exception as exc:  # pyarrow raises several types for a damaged file
            raise damaged(f, root, exc) from None
    frames = pd.concat(tables, ignore_index=True) if tables else pd.DataFrame(columns=["episode_index", *columns])
    missing = [c for c in columns if c not in frames.columns]
    if missing:
        raise ValueError(f"{root}: the dataset has no {', '.join(f'`{c}`' for c in missing)} feature")
    out = {}
    for episode, group in frames.groupby("episode_index"):
        group = group.sort_values("frame_index")
        out[int(episode)] = {c: np.stack(group[c].to_numpy()).reshape(len(group), -1) for c in columns}
    total = json.loads((Path(root) / "meta" / "info.json").read_text()).get("total_episodes", len(out))
    if len(out) != total:
        raise damaged_dataset(root, f"{root}: its data files hold {len(out)} of its {total} episodes (a data file is "
                                    "missing)")
    return out


def read_splits(root: Path) -> dict:
    """The dataset's task, splits and per-episode metadata (`meta/stirfry_episodes.json`), checked against
    LeRobot's `meta/info.json`: a damaged or mismatched file is one error that says to run `stirfry-data check`."""
    from .check import damaged, damaged_dataset

    path = require_dataset(root) / SPLITS_FILE
    if not path.exists():
        raise FileNotFoundError(f"{path} missing: not a stirfry dataset (write it with stirfry-data)")
    info = Path(root) / "meta" / "info.json"
    try:
        splits = json.loads(path.read_text())
    except ValueError as exc:
        raise damaged(path, root, exc) from None
    try:
        total = json.loads(info.read_text())["total_episodes"]
    except (ValueError, KeyError) as exc:
        raise damaged(info, root, exc) from None
    if len(splits.get("episodes", [])) != total:
        raise damaged_dataset(root, f"{path} lists {len(splits.get('episodes', []))} episodes, {info} says {total}")
    return splits


def dataset_task(root: Path) -> str | None:
    """The suite's task a stirfry dataset was executed in (datasets written before the suite had more than one
    task are StirFry-v1's); None for a LeRobot dataset stirfry-data did not write (no meta/stirfry_episodes.json)."""
    if not (require_dataset(root) / SPLITS_FILE).exists():
        return None
    return read_splits(root).get("task", "StirFry-v1")  # written before the suite had more than one task


def require_task(root: Path, task: str, what: str) -> None:
    """One clear error when the dataset at `root` is of another task than `task` (`what` names the asker). A
    dataset without the suite's metadata passes: the reader that needs its features says what is missing."""
    found = dataset_task(root)
    if found is not None and found != task:
        raise ValueError(f"{root} holds {found} demonstrations, but {what} is for {task}: give a {task} dataset "
                         f"(stirfry-data generate --task {task}) or pass --task {found}")


def dataset_card(repo_id: str, task: str, records: list[dict], image_size: int, image_hz: int, particles: str,
                 extra: str):
    """The dataset's card (huggingface_hub.DatasetCard): front matter from its DatasetCardData, the body below."""
    from huggingface_hub import DatasetCard, DatasetCardData

    frames = sum(r["frames"] for r in records)
    rows = "\n".join(f"| {r['episode_index']} | {r['split']} | {r['scale']:.2f} | {r['content']} | {r['source']} | "
                     f"{r['env_seed']} | {r['frames']} |" for r in records)
    phases = TASK_PHASES[task]
    data = DatasetCardData(license="apache-2.0", task_categories=["robotics"],
                           tags=["LeRobot", "robotics", "stir-fry", "bimanual", "maniskill", task])
    body = f"""# {repo_id}

Bimanual robot cooking demonstrations (after Liu et al., RA-L 2022) executed in the ManiSkill task `{task}`
(package `stirfry`): a Franka Panda holding a wok (left) and one holding a spatula (right), semi-fluid content
of {particles} particles. LeRobot v3 format, {CONTROL_FREQ} fps, robot type `{ROBOT_TYPE}`.

## How it was made
{extra}
Every episode was executed from a seeded reset of `{task}` (sim {SIM_FREQ} Hz, control
{CONTROL_FREQ} Hz). `action` is the commanded 12-D world-frame tool pose [left | right]
(x, y, z, roll, pitch, yaw; R = Rz(yaw) Ry(pitch) Rx(roll)); `observation.state` the achieved one before the
action. `observation.images.top`: the top-down camera at (0.5, 0, 1.3) m, {image_size}x{image_size},
rendered at {image_hz} Hz and held in between. `observation.environment_state`: {", ".join(ENV_STATE_NAMES)}
(privileged, from the simulator). `phase`: index into {list(phases)}; `cycle`: 0 in the static phase, then
1..K (always 0 in a serve). `scale`: the augmentation scale (each pose dimension of both arms scaled about that
arm's time-averaged pose, time kept, then re-executed). Task, splits and per-episode metadata:
`{SPLITS_FILE}`.

## Episodes ({len(records)}, {frames} frames)
| episode | split | scale | content | source | env seed | frames |
| --- | --- | --- | --- | --- | --- | --- |
{rows}
"""
    return DatasetCard(f"---\n{data.to_yaml()}\n---\n{body}")
