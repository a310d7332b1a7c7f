"""`stirfry-data check DIR`: read every file of a LeRobot v3 dataset and name each damaged or missing one,
with the episodes it holds.

What is read: `meta/info.json`; the episode index (`meta/episodes/*/*.parquet`) and `meta/tasks.parquet`;
every data parquet whole (its rows against the episodes the index puts in it); every video decoded frame by
frame (PyAV, the decoder LeRobot's `pyav` backend uses), its frame count and size against the episodes in it;
and stirfry's `meta/stirfry_episodes.json` against the index (the same episodes, the same lengths). The
readers of the suite (`record.read_episodes`, `read_splits`, the policy's fitting) turn a failure to read a
file into one error that names it and says to run this check (`damaged`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Damage:
    """One damaged or missing file of a dataset."""

    path: Path
    problem: str
    episodes: tuple[int, ...] = ()

    def __str__(self) -> str:
        held = f" (episodes {_ranges(self.episodes)})" if self.episodes else ""
        return f"{self.path}{held}: {self.problem}"


def _ranges(episodes) -> str:
    episodes, out = sorted(episodes), []
    for e in episodes:
        if out and e == out[-1][1] + 1:
            out[-1][1] = e
        else:
            out.append([e, e])
    return ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in out)


def damaged_dataset(root: Path, problem: str) -> ValueError:
    """The one error a reader raises for a dataset at `root` it finds damaged: the problem, and the check to run."""
    return ValueError(f"{problem}; the dataset is damaged: run `stirfry-data check {root}` to list its damaged files")


def damaged(path: Path, root: Path, exc: BaseException) -> ValueError:
    """The one error a reader raises for a file of the dataset at `root` it cannot read."""
    return damaged_dataset(root, f"{path}: cannot be read ({type(exc).__name__}: {exc})")


def check_dataset(root: Path, progress: bool = True) -> tuple[list[Damage], dict]:
    """(the damaged files, what was read: episodes, frames, data files, videos)."""
    import pandas as pd

    root = Path(root)
    info_path = root / "meta" / "info.json"
    try:
        info = json.loads(info_path.read_text())
        total_episodes, total_frames = int(info["total_episodes"]), int(info["total_frames"])
        data_path, video_path = info["data_path"], info.get("video_path")
    except (OSError, ValueError, KeyError, TypeError) as exc:
        return [Damage(info_path, f"not a LeRobot v3 info file ({type(exc).__name__}: {exc})")], {}
    damages: list[Damage] = []
    index_files = sorted((root / "meta" / "episodes").glob("*/*.parquet"))
    tables = []
    for path in index_files:
        try:
            tables.append(pd.read_parquet(path))
        except Exception as exc:  # pyarrow raises several types for a damaged file
            damages.append(Damage(path, f"the episode index cannot be read ({type(exc).__name__}: {exc})"))
    if not index_files:
        damages.append(Damage(root / "meta" / "episodes", "missing: no episode index (meta/episodes/*/*.parquet)"))
    try:
        pd.read_parquet(root / "meta" / "tasks.parquet")
    except Exception as exc:
        damages.append(Damage(root / "meta" / "tasks.parquet", f"cannot be read ({type(exc).__name__}: {exc})"))
    if damages:  # without the index no file can be matched to its episodes
        return damages, {}
    episodes = pd.concat(tables, ignore_index=True).sort_values("episode_index")
    length = dict(zip(episodes["episode_index"].astype(int), episodes["length"].astype(int)))
    if len(episodes) != total_episodes or sum(length.values()) != total_frames:
        damages.append(Damage(info_path, f"says {total_episodes} episodes of {total_frames} frames, the episode index "
                                         f"holds {len(episodes)} of {sum(length.values())}"))
    damages += _check_data(root, data_path, episodes, length)
    videos = [k for k, f in info["features"].items() if f.get("dtype") == "video"]
    for key in videos:
        damages += _check_video(root, video_path, key, info["features"][key]["shape"], episodes, length, progress)
    damages += _check_stirfry_episodes(root, length)
    read = dict(episodes=len(length), frames=sum(length.values()),
                data_files=len(episodes.groupby(["data/chunk_index", "data/file_index"])), videos=len(videos))
    return damages, read


def _check_data(root: Path, data_path: str, episodes, length: dict[int, int]) -> list[Damage]:
    import pyarrow.parquet as pq

    out = []
    for (chunk, file), group in episodes.groupby(["data/chunk_index", "data/file_index"]):
        path = root / data_path.format(chunk_index=int(chunk), file_index=int(file))
        held = tuple(int(e) for e in group["episode_index"])
        if not path.is_file():
            out.append(Damage(path, "missing", held))
            continue
        try:
            table = pq.read_table(path)
        except Exception as exc:
            out.append(Damage(path, f"cannot be read ({type(exc).__name__}: {exc})", held))
            continue
        counts = table.column("episode_index").to_pandas().value_counts().to_dict()
        wrong = [e for e in held if counts.get(e, 0) != length[e]]
        if wrong:
            out.append(Damage(path, f"holds {sum(counts.values())} rows; the index puts {sum(length[e] for e in held)} "
                                    f"there (episodes {_ranges(wrong)} differ)", held))
    return out


def _check_video(root: Path, video_path: str, key: str, shape, episodes, length: dict[int, int],
                 progress: bool) -> list[Damage]:
    import av
    from tqdm import tqdm

    out = []
    groups = list(episodes.groupby([f"videos/{key}/chunk_index", f"videos/{key}/file_index"]))
    for (chunk, file), group in tqdm(groups, desc=f"decoding {key}", unit="video", disable=not progress):
        path = root / video_path.format(video_key=key, chunk_index=int(chunk), file_index=int(file))
        held = tuple(int(e) for e in group["episode_index"])
        if not path.is_file():
            out.append(Damage(path, "missing", held))
            continue
        expected = sum(length[e] for e in held)
        try:
            with av.open(str(path)) as container:
                frames = 0
                for frame in container.decode(video=0):
                    if (frame.height, frame.width) != tuple(shape[:2]):
                        raise ValueError(f"a {frame.height}x{frame.width} frame; the feature is {shape[0]}x{shape[1]}")
                    frames += 1
        except Exception as exc:
            out.append(Damage(path, f"cannot be decoded ({type(exc).__name__}: {exc})", held))
            continue
        if frames < expected:
            out.append(Damage(path, f"decodes to {frames} frames; its episodes need {expected}", held))
    return out


def _check_stirfry_episodes(root: Path, length: dict[int, int]) -> list[Damage]:
    from .record import SPLITS_FILE

    path = root / SPLITS_FILE
    if not path.exists():
        return []  # a LeRobot dataset stirfry-data did not write
    try:
        records = {int(r["episode_index"]): int(r["frames"]) for r in json.loads(path.read_text())["episodes"]}
    except (OSError, ValueError, KeyError, TypeError) as exc:
        return [Damage(path, f"cannot be read ({type(exc).__name__}: {exc})")]
    if records == length:
        return []
    missing, extra = sorted(set(length) - set(records)), sorted(set(records) - set(length))
    differ = sorted(e for e in set(records) & set(length) if records[e] != length[e])
    parts = ([f"lacks episodes {_ranges(missing)}"] if missing else []) + \
        ([f"lists episodes {_ranges(extra)} the dataset does not hold"] if extra else []) + \
        ([f"gives other lengths for episodes {_ranges(differ)}"] if differ else [])
    return [Damage(path, "does not match meta/info.json and the episode index: " + "; ".join(parts),
                   tuple(missing + extra + differ))]
