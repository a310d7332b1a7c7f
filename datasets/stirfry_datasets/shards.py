"""One dataset written on several machines: `--shard K/N` writes the K-th of N contiguous blocks of a command's
episodes, and `stirfry-data merge` joins the shards with LeRobot's own `merge_datasets` (its data, videos, episode
index and stats), then writes stirfry's metadata for the whole (`meta/stirfry_episodes.json`, re-indexed, and
the card). The merged dataset is, frame for frame, the one the unsharded command writes: each episode is
simulated from its own spec, and the blocks come back in their order. A stock `lerobot-edit-dataset` merge
keeps LeRobot's files but not stirfry's; the readers then refuse it (`read_splits`: the episode counts differ).
"""

from __future__ import annotations

import argparse
from pathlib import Path


def shard_arg(value: str) -> tuple[int, int]:
    """'K/N' -> (K, N), 0 <= K < N."""
    try:
        k, n = (int(x) for x in value.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r}: give K/N, e.g. 0/4 for the first of four shards") from None
    if not 0 <= k < n:
        raise argparse.ArgumentTypeError(f"{value!r}: K counts from 0 and is below N (0/{max(n, 1)} .. {max(n, 1) - 1}/{max(n, 1)})")
    return k, n


def shard_block(items: list, shard: tuple[int, int]) -> list:
    """The K-th of N contiguous blocks of `items` (sizes differing by one at most)."""
    k, n = shard
    block = items[k * len(items) // n:(k + 1) * len(items) // n]
    if not block:
        raise ValueError(f"shard {k}/{n} of {len(items)} episodes is empty: use at most {len(items)} shards")
    return block


def merge_shards(shards: list[Path], root: Path, repo_id: str, overwrite: bool = False) -> Path:
    """Merge the datasets at `shards` into one at `root` (atomically, like every write): the shards of one
    command (`--shard K/N`, all N of them, each once) in their order, or any datasets of one task made alike,
    in the order given."""
    from lerobot.datasets.dataset_tools import merge_datasets
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from .record import read_splits, staged, write_stirfry_metadata
    from stirfry_tasks.files import terminate_raises

    root = Path(root).resolve()
    if root.exists() and not overwrite:
        raise FileExistsError(f"{root} exists; pass --overwrite to replace it")
    metas = [read_splits(s) for s in shards]
    tasks = sorted({m.get("task", "StirFry-v1") for m in metas})
    if len(tasks) > 1:
        raise ValueError(f"the datasets are of {tasks}: one dataset holds one task")
    unmarked = [str(s) for s, m in zip(shards, metas) if "made" not in m]
    if unmarked:
        raise ValueError(f"{', '.join(unmarked)}: written before stirfry-data kept how a dataset was made; write it "
                         "again to merge it")
    made = [{k: v for k, v in m["made"].items() if k != "card"} for m in metas]
    if any(m != made[0] for m in made):
        raise ValueError("the datasets were made with other camera, content or copy settings: "
                         + "; ".join(f"{s}: {m}" for s, m in zip(shards, made)))
    order = list(range(len(shards)))
    marked = [m.get("shard") for m in metas]
    if any(marked):
        if not all(marked):
            raise ValueError("some of these datasets are shards (--shard) and some are not: merge the shards of one command")
        count = {m["count"] for m in marked}
        indices = sorted(m["index"] for m in marked)
        if len(count) > 1 or indices != list(range(count.pop())):
            found = ", ".join(f"{s}: {m['index']}/{m['count']}" for s, m in zip(shards, marked))
            raise ValueError(f"not the shards of one command, each once ({found}): give all N shards K/N, K = 0..N-1")
        order = sorted(order, key=lambda i: marked[i]["index"])
        total = sum(len(metas[i]["episodes"]) for i in order)
        if total != marked[0]["episodes_in_all"]:
            raise ValueError(f"the shards hold {total} episodes; their command made {marked[0]['episodes_in_all']}")
    records = []
    for i in order:
        for r in metas[i]["episodes"]:
            records.append(dict(r, episode_index=len(records)))
    first = metas[order[0]]["made"]
    card = first.get("card", "") + f"Merged by `stirfry-data merge` from {len(shards)} datasets: " \
        + ", ".join(Path(shards[i]).name for i in order) + ".\n"
    with terminate_raises(), staged(root) as tmp_root:
        merge_datasets([LeRobotDataset(repo_id, root=shards[i]) for i in order], repo_id, output_dir=tmp_root)
        write_stirfry_metadata(tmp_root, repo_id, tasks[0], records, dict(first, card=card))
    return root
