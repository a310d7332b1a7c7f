"""`stirfry-data`: stir-fry demonstrations -> LeRobot v3 datasets.

  stirfry-data generate --root DIR [--task T]  demonstrator demos (StirFry-v1: x the paper's scales) in task T
  stirfry-data import hands FILE... --root DIR   two-hand IMU recordings (CSV / .npy)
  stirfry-data import mvnx FILE... --root DIR    Xsens MVN Analyze exports (MVNX 4, the paper's capture)
  stirfry-data import maniskill FILE.h5 --root DIR   ManiSkill RecordEpisode trajectories of StirFry-v1
  stirfry-data augment --source DIR --root DIR   re-execute a dataset's episodes at the paper's scales
  stirfry-data merge DIR... --root DIR           join shards (--shard K/N) with LeRobot's merge_datasets
  stirfry-data info DIR                          episodes, splits, frames, features
  stirfry-data check DIR                         read every file; name the damaged ones and their episodes
  stirfry-data push DIR --repo-id USER/NAME      share it on the Hugging Face Hub (card, licence, tags, videos)
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

from stirfry_tasks.content import CONTENT_TYPES
from stirfry_tasks.portions import USUAL_PORTION
from stirfry_tasks.spec import DEFAULT_TASK, SPATULA, WOK

from . import demonstrator, importers, mvnx, serve_demonstrator
from .shards import merge_shards, shard_arg, shard_block
from .record import EpisodeSpec, dataset_task, read_episodes, read_splits, write_dataset

TRAIN_SCALES = tuple(round(0.5 + 0.1 * i, 2) for i in range(11))  # 0.5 .. 1.5 step 0.1
VAL_SCALES = (0.65, 0.75)
TEST_SCALES = (0.85,)
PAPER_SPLITS = [("train", s) for s in TRAIN_SCALES] + [("val", s) for s in VAL_SCALES] + [("test", s) for s in TEST_SCALES]


def scaled_specs(base: list[EpisodeSpec], splits, contents: list[str], blade_height: str = "scaled") -> list[EpisodeSpec]:
    """Every base episode at every (split, scale) (`demonstrator.scale_demo`, its `blade_height`); env seeds and
    contents vary per episode."""
    out = []
    for b, spec in enumerate(base):
        demo = demonstrator.Demo(spec.actions[:, WOK], spec.actions[:, SPATULA], spec.phase, spec.cycle)
        for k, (split, scale) in enumerate(splits):
            scaled = demonstrator.scale_demo(demo, scale, blade_height)
            out.append(EpisodeSpec(scaled.actions, spec.phase, spec.cycle,
                                   content=contents[(b * len(splits) + k) % len(contents)],
                                   env_seed=spec.env_seed * 1000 + k, scale=scale, split=split,
                                   source=spec.source, extra=spec.extra, task=spec.task))
    return out


def scales_arg(value: str) -> list[tuple[str, float]]:
    """'paper' or comma-separated split:scale pairs, e.g. 'train:0.9,train:1.1,test:0.85'."""
    if value == "paper":
        return PAPER_SPLITS
    try:
        pairs = [(split, float(scale)) for split, scale in (item.split(":") for item in value.split(","))]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r}: expected 'paper' or split:scale pairs like train:0.9,test:0.85") from None
    bad = [split for split, _ in pairs if split not in ("train", "val", "test")]
    if bad:
        raise argparse.ArgumentTypeError(f"unknown split(s) {bad}; use train, val or test")
    return pairs


def contents_arg(value: str) -> list[str]:
    kinds = sorted(CONTENT_TYPES) if value == "mixed" else value.split(",")
    for k in kinds:
        if k not in CONTENT_TYPES:
            raise argparse.ArgumentTypeError(f"unknown content {k!r}; choose from {sorted(CONTENT_TYPES)} or 'mixed'")
    return kinds


def add_writer_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--root", type=Path, required=True, help="dataset folder to create")
    p.add_argument("--repo-id", default="local/stirfry", help="LeRobot repo id stored in the dataset")
    p.add_argument("--image-size", type=int, default=96, help="top camera resolution (square)")
    p.add_argument("--image-hz", type=int, default=10, help="top camera rate (the paper: 10 Hz), held in between")
    p.add_argument("--particles", type=int, default=200, help="content particles")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --root")
    p.add_argument("--workers", type=int, default=1, help="simulate episodes in this many processes (same dataset)")
    p.add_argument("--shard", type=shard_arg, default=None, metavar="K/N",
                   help="write only the K-th of N contiguous blocks of the episodes (K from 0), e.g. one per machine; "
                        "join them with `stirfry-data merge`")
    p.add_argument("--resume", action="store_true",
                   help="finish a stopped write of --root: reuse the episodes it kept in <root>.partial/ and simulate "
                        "only the rest (the same dataset as an uninterrupted write)")


def add_blade_height_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--blade-height", choices=demonstrator.BLADE_HEIGHTS, default="scaled",
                   help="the scaled copies' spatula height over the bowl: scaled about its mean like every other pose "
                        "dimension (the paper's augmentation, the default), or kept at the demonstration's at every "
                        "step, so every copy presses the blade into the bowl as the cook did (demonstrator.scale_demo)")


def blade_height_flag(args) -> str:
    """The card's words for a non-default --blade-height."""
    return "" if args.blade_height == "scaled" else f" --blade-height {args.blade_height}"


def write(args, specs: list[EpisodeSpec], card: str) -> None:
    shard = None
    if args.shard is not None:
        shard = (*args.shard, len(specs))
        specs = shard_block(specs, args.shard)
        card += f"Shard {args.shard[0]}/{args.shard[1]} of the command's {shard[2]} episodes.\n"
    root = write_dataset(args.root, args.repo_id, specs, image_size=args.image_size,
                         image_hz=args.image_hz, num_particles=args.particles, overwrite=args.overwrite, card=card,
                         workers=args.workers, resume=args.resume, shard=shard, blade_height=args.blade_height)
    print(f"wrote {len(specs)} episodes to {root}")


def cmd_merge(args) -> None:
    root = merge_shards(args.shards, args.root, args.repo_id, overwrite=args.overwrite)
    print(f"merged {len(args.shards)} datasets into {root}")


def task_arg(value: str) -> str:
    """A task of the suite (stirfry_tasks.TASKS, read without loading the simulator's scenes)."""
    from stirfry_tasks import task_class

    from .record import require_dataset_task

    try:
        task_class(value)
        require_dataset_task(value, "stirfry-data")
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return value


SCALED_TASKS = ("StirFry-v1",)  # tasks whose demonstrations the paper's scaled augmentation applies to


def refuse_scaling(task: str, what: str, fix: str = "takes --splits none (every demo at scale 1)") -> None:
    """One clear error for scaled augmentation of a task it does not apply to: scaled about its mean pose, a
    serve's pour misses the plate."""
    if task not in SCALED_TASKS:
        raise ValueError(f"{what} scales each demonstration about its mean pose, which carries a serve's pour off the "
                         f"plate; {task} {fix}")


def portion_draws(demos: int, portion: tuple[int, int], seed: int) -> np.ndarray:
    """(demos,) a portion per demonstration, drawn uniformly in `portion` (rice grains' volume, as stirfry-eval
    draws them)."""
    return np.random.default_rng(seed).uniform(portion[0], portion[1], demos)


def with_portions(specs: list[EpisodeSpec], per_demo: int, grains: np.ndarray) -> list[EpisodeSpec]:
    """`specs` (`per_demo` consecutive episodes per base demonstration) with their demonstration's portion
    `grains[demo]`, and each episode's piece count for its own content (`stirfry_tasks.portions`)."""
    from stirfry_tasks.portions import portion_particles

    return [dataclasses.replace(spec, particles=portion_particles(spec.content, grains[j // per_demo]),
                                extra={**spec.extra, "portion_grains": float(grains[j // per_demo])})
            for j, spec in enumerate(specs)]


def portion_arg(values: list[str]) -> tuple[int, int]:
    """(LO, HI) rice grains' volume, within what the wok holds (stirfry_tasks.portions.check_portion)."""
    from stirfry_tasks.portions import check_portion

    return tuple(int(v) for v in check_portion(tuple(values)))


def cmd_generate(args) -> None:
    if args.portion is not None:
        portion_arg(args.portion)
    splits_choice = args.splits or ("paper" if args.task in SCALED_TASKS else "none")
    if splits_choice == "paper":
        refuse_scaling(args.task, "--splits paper")
    grains = None if args.portion is None else portion_draws(args.demos, args.portion, args.seed)
    base = []
    for i in range(args.demos):
        if args.task == "WokServe-v1":
            demo, model = serve_demonstrator.sample_serve_demo(args.seed + i), "stirfry_datasets.serve_demonstrator"
        else:  # the cook reads the portion (`demonstrator.portion_push`, `portion_tilt`)
            fill = 1.0 if grains is None else grains[i] / USUAL_PORTION
            demo, model = demonstrator.sample_demo(args.seed + i, n_cycles=args.cycles, fill=fill), "stirfry_datasets.demonstrator"
        base.append(EpisodeSpec(demo.actions, demo.phase, demo.cycle, env_seed=args.seed + i, task=args.task,
                                source="demonstrator", extra=dict(demo_seed=args.seed + i)))
    splits = PAPER_SPLITS if splits_choice == "paper" else [("train", 1.0)]
    specs = scaled_specs(base, splits, args.content, args.blade_height)
    portion = ""
    if args.portion is not None:
        specs = with_portions(specs, len(splits), grains)
        portion = f" --portion {args.portion[0]} {args.portion[1]}"
    cycles = f" --cycles {args.cycles}" if args.task in SCALED_TASKS else ""
    card = (f"`stirfry-data generate --task {args.task} --demos {args.demos}{cycles} --seed {args.seed} "
            f"--splits {splits_choice}{portion}{blade_height_flag(args)}`: the stochastic demonstrator of `{model}` "
            "(module docstring: the wok and spatula models), each demo at every scale of its split"
            + (", its portion drawn per demonstration in rice grains' volume" if portion else "") + ".\n")
    write(args, specs, card)


def cmd_import(args) -> None:
    rotation = None if args.rotation is None else tuple(args.rotation)
    if args.kind == "hands":
        mapping = importers.HandMapping(scale=args.scale, rotation_rpy=rotation or (0.0, 0.0, 0.0))
        base = [importers.hands_to_episode(f, mapping, args.content[0], env_seed=args.seed + i, time_unit=args.time_unit,
                                           task=args.task) for i, f in enumerate(args.files)]
        card = f"Imported from two-hand recordings {[Path(f).name for f in args.files]} with {mapping}.\n"
    elif args.kind == "mvnx":
        mapping = importers.HandMapping(scale=args.scale, rotation_rpy=rotation)
        grips = dict(wok=args.grip_wok, spatula=args.grip_spatula)
        base = [mvnx.mvnx_to_episode(f, mapping, args.content[0], env_seed=args.seed + i, task=args.task,
                                     wok_hand=args.wok_hand, grips=grips) for i, f in enumerate(args.files)]
        grip_text = ", ".join(f"{tool} {np.round(g, 3).tolist() if g is not None else 'default'}" for tool, g in grips.items())
        card = (f"Imported from Xsens MVNX recordings {[Path(f).name for f in args.files]} (the wok in the {args.wok_hand} "
                f"hand; grips in the hand frame: {grip_text}) with {mapping} (rotation None: fitted from the pelvis "
                "over the first second).\n")
    else:
        base = []
        for f in args.files:
            specs, kwargs = importers.maniskill_episodes(f, args.task)
            base += specs
            args.particles = kwargs.get("num_particles", args.particles)
        card = f"Imported from ManiSkill RecordEpisode files {[Path(f).name for f in args.files]}, re-executed.\n"
    if args.splits == "paper":
        refuse_scaling(args.task, "--splits paper")
    specs = scaled_specs(base, PAPER_SPLITS, args.content, args.blade_height) if args.splits == "paper" else base
    if args.splits == "paper" and (flag := blade_height_flag(args)):
        card += f"At the paper's scales,{flag}.\n"
    write(args, specs, card)


def cmd_augment(args) -> None:
    source = read_splits(args.source)
    refuse_scaling(dataset_task(args.source), f"augment of {args.source}", "is not augmented by scale: use its dataset as it is")
    columns = read_episodes(args.source)
    base = [EpisodeSpec(columns[r["episode_index"]]["action"].astype(np.float64), columns[r["episode_index"]]["phase"][:, 0],
                        columns[r["episode_index"]]["cycle"][:, 0], content=r["content"], env_seed=r["env_seed"],
                        source=r["source"])
            for r in source["episodes"] if r["scale"] == 1.0]
    if not base:
        raise ValueError(f"{args.source}: no scale-1.0 episodes to augment")
    write(args, scaled_specs(base, args.scales, args.content or [b.content for b in base], args.blade_height),
          f"`stirfry-data augment` of {args.source} ({len(base)} base episodes) at scales {args.scales}"
          f"{blade_height_flag(args)}.\n")


def cmd_info(args) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    splits = read_splits(args.root)  # checks locally that it is a dataset before LeRobot reads it
    meta = LeRobotDatasetMetadata(args.repo_id, root=args.root)
    print(f"{args.root}: {splits.get('task', 'StirFry-v1')}, {meta.total_episodes} episodes, {meta.total_frames} "
          f"frames at {meta.fps} fps, robot {meta.robot_type} (metadata only: `stirfry-data check` reads every file)")
    for name, eps in splits["splits"].items():
        scales = sorted({splits["episodes"][e]["scale"] for e in eps})
        print(f"  {name:<5} {len(eps):>3} episodes, scales {scales}")
    for key, ft in meta.features.items():
        print(f"  {key:<32} {ft['dtype']:<8} {tuple(ft['shape'])}")


def cmd_check(args) -> int:
    from .check import check_dataset
    from .record import require_dataset

    damages, read = check_dataset(require_dataset(args.root))
    if damages:
        print(f"{args.root}: {len(damages)} damaged or missing file(s):")
        for d in damages:
            print(f"  {d}")
        print("Write the dataset again (its stirfry-data command, with --overwrite), or restore these files.")
        return 1
    print(f"{args.root}: healthy: {read['episodes']} episodes, {read['frames']} frames; {read['data_files']} data "
          f"file(s) read and {read['videos']} video feature(s) decoded whole")
    return 0


def cmd_push(args) -> None:
    from .share import push

    url = push(args.root, args.repo_id, private=args.private, branch=args.branch)
    print(f"pushed {args.root} to {url}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="stirfry-data", description=__doc__.splitlines()[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    g = sub.add_parser("generate", help="demonstrator demos (StirFry-v1: at the paper's scales), executed in the task")
    add_writer_args(g)
    g.add_argument("--task", type=task_arg, default=DEFAULT_TASK, help="the suite's task: StirFry-v1 | WokServe-v1")
    g.add_argument("--demos", type=int, default=1, help="base demonstrations (each is executed at every scale)")
    g.add_argument("--cycles", type=int, default=4, help="stir-fry cycles per demonstration")
    g.add_argument("--content", type=contents_arg, default=["rice"], help="rice | vegetables | sauce | a,b | mixed")
    g.add_argument("--splits", choices=["paper", "none"], default=None,
                   help="paper (StirFry-v1's default): train 0.5-1.5 step 0.1, val 0.65/0.75, test 0.85; none "
                        "(WokServe-v1's): scale 1 only")
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--portion", type=int, nargs=2, default=None, metavar=("LO", "HI"),
                   help="draw each demonstration's portion in LO-HI rice grains' volume, as stirfry-eval --portion "
                        "does (default: every episode --particles pieces)")
    add_blade_height_arg(g)
    g.set_defaults(func=cmd_generate)

    i = sub.add_parser("import", help="import recordings")
    i.add_argument("kind", choices=["hands", "mvnx", "maniskill"])
    i.add_argument("files", nargs="+", type=Path)
    add_writer_args(i)
    i.add_argument("--task", type=task_arg, default=DEFAULT_TASK,
                   help="the suite's task the recordings are executed in and labelled for (StirFry-v1 | WokServe-v1)")
    i.add_argument("--scale", type=float, default=None, help="hands, mvnx: human->robot scale (default: fitted)")
    i.add_argument("--rotation", type=float, nargs=3, default=None, metavar=("ROLL", "PITCH", "YAW"),
                   help="hands, mvnx: recording frame -> world rotation (default: hands none; mvnx fitted from the "
                        "pelvis' heading over the first second)")
    i.add_argument("--wok-hand", choices=["left", "right"], default="left",
                   help="mvnx: the cook's hand that holds the wok (default left, as in the paper); the other holds the spatula")
    for tool in ("wok", "spatula"):
        i.add_argument(f"--grip-{tool}", type=float, nargs=3, default=None, metavar=("X", "Y", "Z"),
                       help=f"mvnx: the {tool} frame's origin in its hand segment's frame [m] (default: "
                            "stirfry_datasets.mvnx.default_grip, from the tool model)")
    i.add_argument("--time-unit", choices=sorted(importers.TIME_UNITS), default="s",
                   help="hands: unit of the `t` column (default s). In seconds, a recording must last "
                        "{:.0f}-{:.0f} s and be sampled at {:.0f}-{:.0f} Hz; others are refused before simulation"
                        .format(*importers.DURATION_RANGE_S, *importers.RATE_RANGE_HZ))
    i.add_argument("--content", type=contents_arg, default=["rice"])
    i.add_argument("--splits", choices=["paper", "none"], default="none")
    i.add_argument("--seed", type=int, default=0)
    add_blade_height_arg(i)
    i.set_defaults(func=cmd_import)

    a = sub.add_parser("augment", help="re-execute a dataset's scale-1 episodes at other scales")
    a.add_argument("--source", type=Path, required=True)
    add_writer_args(a)
    a.add_argument("--content", type=contents_arg, default=None)
    a.add_argument("--scales", type=scales_arg, default=PAPER_SPLITS,
                   help="'paper' (default: train 0.5-1.5 step 0.1, val 0.65/0.75, test 0.85) or split:scale pairs")
    add_blade_height_arg(a)
    a.set_defaults(func=cmd_augment)

    m = sub.add_parser("merge", help="join the shards of one command (--shard K/N) into one dataset",
                       description="Join datasets with LeRobot's merge_datasets and write stirfry's metadata for the "
                                   "whole: the shards of one command (all N, any order given), or datasets of one task "
                                   "made with the same camera and content settings, in the order given.")
    m.add_argument("shards", nargs="+", type=Path)
    m.add_argument("--root", type=Path, required=True, help="the merged dataset to create")
    m.add_argument("--repo-id", default="local/stirfry")
    m.add_argument("--overwrite", action="store_true", help="replace an existing --root")
    m.set_defaults(func=cmd_merge)

    n = sub.add_parser("info", help="summarise a dataset")
    n.add_argument("root", type=Path)
    n.add_argument("--repo-id", default="local/stirfry")
    n.set_defaults(func=cmd_info)

    c = sub.add_parser("check", help="read every data file and decode every video; name the damaged ones",
                       description="Read every data parquet whole and decode every video frame by frame, and check "
                                   "meta/stirfry_episodes.json against meta/info.json and the episode index. Each damaged "
                                   "or missing file is named with the episodes it holds; the exit status is 1 if any.")
    c.add_argument("root", type=Path)
    c.set_defaults(func=cmd_check)

    u = sub.add_parser("push", help="share a dataset on the Hugging Face Hub through LeRobot's push_to_hub",
                       description="Upload a stirfry dataset (data, videos, metadata) to the Hugging Face Hub with "
                                   "its card (how it was made, the episodes, the paper), the Apache-2.0 licence and "
                                   "tags, through LeRobot's own push_to_hub. Needs a token: `hf auth login` or HF_TOKEN.")
    u.add_argument("root", type=Path)
    u.add_argument("--repo-id", required=True, help="USER/NAME or ORG/NAME on the Hub")
    u.add_argument("--private", action="store_true", help="create the repository private")
    u.add_argument("--branch", default=None, help="push to this branch (created if missing)")
    u.set_defaults(func=cmd_push)

    args = parser.parse_args(argv)
    try:
        status = args.func(args)
    except (ValueError, OSError, ConnectionError) as exc:  # OSError: exists, not found, a full disk
        print(f"stirfry-data: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    return status or 0


if __name__ == "__main__":
    sys.exit(main())
