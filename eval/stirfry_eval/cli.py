"""`stirfry-eval`: the displacement-success evaluation of Liu et al. sec. VI over randomised contents
(`--task WokServe-v1`: the serve evaluation, stirfry_eval.serve).

Every method (closed_loop, its two spatula ablations, open_loop, act, replay: stirfry_eval.methods) runs the same N contents (material
in turn rice / vegetables / sauce, portion drawn in --portion, the material's physical properties drawn by
the env from its seed) for one long episode each, and is scored as stirfry_eval.scoring describes.

Writes the table to --out/results.json and merges it into --results (benchmarks/results/closed_loop.json),
with plots, and for the first --videos contents rollout videos and per-frame segmentation-overlay videos to
--out. Each finished episode is kept in --out/journal as it finishes; `--resume` finishes a stopped run
(stirfry_eval.journal). `--num-envs N` steps N contents of a method together, with one batched policy call a
step: on the CPU one simulator each (the table is the one-by-one run's), with `--sim-backend physx_cuda` one
GPU simulation of all N (whose contents come in blocks of N that share material and portion).
  Usage: stirfry-eval --policy CKPT --dataset DIR [--act CKPT] [--contents 20 --seed 0 --workers 2] [--resume]
"""

from __future__ import annotations

import argparse
import dataclasses
import shutil
import sys
import time
from pathlib import Path

from stirfry_datasets.shards import shard_arg
from stirfry_tasks.files import raise_if_stopped, terminate_raises
from stirfry_tasks.provenance import commit_stamp
from stirfry_tasks.render_meshes import VISUAL_MESHES
from stirfry_tasks.rollout import SIM_BACKENDS
from stirfry_tasks.spec import CAMERA_HZ, CONTROL_FREQ, DEFAULT_TASK, DISPLACEMENT_TOLERANCE, EPISODE_LENGTH, IMAGE

from .cases import batches, sample_cases
from .methods import METHODS, checkpoint_fingerprint, follower_command, load_policy, portion_target_setup
from .plots import plot_cycles, plot_feedback, save_video
from .journal import FOLDER, JournalError, RunJournal, covered_cases, finish_run, journal_setup
from .results import print_table
from .running import VIDEO_EVERY, RunSettings, episodes_in_turn, run_batch
from .scoring import score, spatula_range, summarise

PAPER_NDTW = 0.0049  # the paper's nDTW of commanded vs achieved spatula poses


def _job(job):
    return run_batch(*job)


def parse_overrides(parser: argparse.ArgumentParser, items: list[str]) -> tuple[tuple[str, float], ...]:
    """`FIELD=VALUE` strings -> ((field, float), ...); an unknown field or a non-number is a parser error."""
    from stirfry_policy.structured_transformer.configuration_structured_transformer import StructuredTransformerConfig

    fields = {f.name for f in dataclasses.fields(StructuredTransformerConfig)}
    out = []
    for item in items:
        name, _, value = item.partition("=")
        if name not in fields:
            parser.error(f"--set {item}: {name!r} is not a structured_transformer config field")
        try:
            out.append((name, float(value)))
        except ValueError:
            parser.error(f"--set {item}: {value!r} is not a number")
    return tuple(out)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="stirfry-eval", description=__doc__.splitlines()[0])
    p.add_argument("--task", default=DEFAULT_TASK, help=f"the suite's task (stirfry_tasks.TASKS); default {DEFAULT_TASK}")
    p.add_argument("--policy", type=Path, required=True, help="structured_transformer checkpoint (pretrained_model)")
    p.add_argument("--dataset", type=Path, required=True, help="the stirfry dataset it was trained on")
    p.add_argument("--act", type=Path, default=None, help="ACT checkpoint trained on the same dataset")
    p.add_argument("--target-margin", type=float, default=None,
                   help="how far below the target the closed loop aims (default: the checkpoint's; 0 = the paper's rule)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a numeric field of the checkpoint's config, e.g. --set initial_push=-0.03 (repeatable)")
    p.add_argument("--methods", default=None,
                   help=f"comma-separated (default: all of the task's), from {', '.join(METHODS)} (stirfry_eval.methods; "
                        "WokServe-v1: stirfry_eval.serve.SERVE_METHODS)")
    p.add_argument("--contents", type=int, default=20)
    p.add_argument("--portion", type=int, nargs=2, default=(150, 250),
                   help="portion range, in rice grains' volume (default: 150-250, the datasets' 200 in the middle)")
    p.add_argument("--episode-length", type=int, default=None,
                   help=f"control steps (default: the task's registered length; StirFry-v1 {EPISODE_LENGTH}: static + 12 cycles)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--num-envs", type=int, default=1, metavar="N",
                   help="contents of a method stepped together, with one batched policy call a step (default 1)")
    p.add_argument("--sim-backend", choices=SIM_BACKENDS, default="physx_cpu",
                   help="ManiSkill's simulation: physx_cpu (default: one simulator per content) or physx_cuda (one GPU "
                        "simulation of --num-envs contents; needs a CUDA GPU)")
    p.add_argument("--videos", type=int, default=2, help="contents recorded as videos (closed and open loop)")
    p.add_argument("--out", type=Path, default=Path("outputs/closed_loop"))
    p.add_argument("--results", type=Path, default=None,
                   help="also merge the table into this file (benchmarks/results/...): the rows of methods this run "
                        "did not evaluate are kept when its setup is this run's")
    p.add_argument("--resume", action="store_true",
                   help="finish a stopped run into the same --out: run only the episodes its journal lacks")
    p.add_argument("--overwrite", action="store_true",
                   help="discard the journal of an unfinished run in --out instead of refusing")
    p.add_argument("--shard", type=shard_arg, default=None, metavar="K/N",
                   help="run only the K-th of N blocks of the contents (K from 0), e.g. one per machine, each into "
                        "its own --out; then --merge their --out folders into one table")
    p.add_argument("--merge", type=Path, nargs="+", default=None, metavar="OUT",
                   help="take the finished episodes of these runs' --out (the shards of this same command) and "
                        "write the whole table, running whatever episodes none of them has")
    return p


def main(argv: list[str] | None = None) -> int:
    import signal

    p = build_parser()
    args = p.parse_args(argv)
    try:
        with terminate_raises():
            return evaluate(p, args, argv)
    except (JournalError, OSError) as exc:
        print(f"stirfry-eval: error: {exc}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, SystemExit) as exc:
        stopped = isinstance(exc, KeyboardInterrupt) or exc.code == 128 + signal.SIGTERM
        if stopped and (args.out / FOLDER).is_dir():
            print(f"\n[stirfry-eval] stopped: the finished episodes are kept in {args.out / FOLDER}; run the same "
                  "command with --resume to finish", file=sys.stderr)
        raise


def evaluate(p: argparse.ArgumentParser, args, argv: list[str] | None) -> int:
    """The run `main` guards: checks its arguments, then evaluates StirFry-v1 here or WokServe-v1 (serve.evaluate_serve)."""
    from stirfry_datasets.record import require_dataset, require_dataset_task, require_task
    from stirfry_tasks import episode_length, task_class
    from stirfry_tasks.portions import check_portion

    from .serve import SERVE_METHODS, TASK as SERVE_TASK, evaluate_serve

    try:
        task_class(args.task)
        require_dataset_task(args.task, "stirfry-eval")
    except ValueError as exc:
        p.error(f"--task: {exc}")
    task_methods = SERVE_METHODS if args.task == SERVE_TASK else METHODS
    methods = [m for m in (args.methods or ",".join(task_methods)).split(",") if m]
    unknown = set(methods) - set(task_methods)
    if unknown:
        p.error(f"unknown methods {sorted(unknown)} for {args.task}; choose from {list(task_methods)}")
    if "act" in methods and args.act is None:
        print("[stirfry-eval] no --act checkpoint: ACT is left out")
        methods.remove("act")
    if args.episode_length is None:
        args.episode_length = episode_length(args.task)
    try:
        check_portion(args.portion)
    except ValueError as exc:
        p.error(str(exc))
    if args.num_envs < 1:
        p.error(f"--num-envs {args.num_envs}: give a number of contents >= 1")
    gpu = args.sim_backend == "physx_cuda"
    if gpu:
        import torch

        if not torch.cuda.is_available():
            p.error("--sim-backend physx_cuda needs a CUDA GPU, and torch sees none here; on the CPU leave it out "
                    "(physx_cpu), with --num-envs N to step N contents together")
        if args.workers > 1:
            p.error("--sim-backend physx_cuda steps its batch in one process on the GPU: drop --workers")
    if args.task == SERVE_TASK and (args.num_envs > 1 or gpu):
        p.error(f"--num-envs and --sim-backend are StirFry-v1's: {args.task} runs one CPU env per episode")
    if args.shard is not None and (args.results is not None or args.merge):
        p.error("--shard runs a share of the contents: give it no --results or --merge; merge the shards' --out "
                "folders afterwards with --merge (and --results there)")
    try:
        require_dataset(args.dataset)
    except (FileNotFoundError, ValueError) as exc:
        p.error(f"--dataset {exc}")
    for flag, path in (("--policy", args.policy), ("--act", args.act)):
        if path is not None and not (path / "config.json").is_file():
            p.error(f"{flag} {path}: no config.json; give a checkpoint's pretrained_model folder, e.g. "
                    "outputs/st/checkpoints/last/pretrained_model")
    overrides = parse_overrides(p, args.overrides) + ((("target_margin", args.target_margin),)
                                                      if args.target_margin is not None else ())
    policy, _, _ = load_policy(str(args.policy), True, overrides)
    if policy.task != args.task:
        p.error(f"--policy {args.policy} is a {policy.task} policy (trained on {policy.task} demonstrations); evaluate "
                f"it with --task {policy.task}, or give a {args.task} checkpoint")
    try:
        require_task(args.dataset, args.task, f"stirfry-eval --task {args.task}")
    except ValueError as exc:
        p.error(f"--dataset {exc}")
    if args.task == SERVE_TASK:
        return evaluate_serve(args, methods, overrides, policy, argv)
    target_camera, target = policy.target
    if target <= 0:
        p.error(f"{args.policy} has no learned displacement target (train it with lerobot-train on a stirfry dataset)")
    tol = DISPLACEMENT_TOLERANCE  # StirFry-v1's default, which the env is run with
    pose_range = spatula_range(args.dataset)
    settings = RunSettings(policy=str(args.policy), act=str(args.act), dataset=str(args.dataset),
                           length=args.episode_length, target=target,
                           image_size=policy.config.input_features[IMAGE].shape[-1], overrides=overrides)
    cases = sample_cases(args.contents, args.seed, tuple(args.portion), batch=args.num_envs if gpu else 1)
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    start = time.time()
    commit = commit_stamp()
    setup = dict(seed=args.seed, contents=args.contents, portion=list(args.portion), episode_length=args.episode_length,
                 target_displacement=round(target, 4), target_displacement_camera=round(target_camera, 4), tolerance=tol,
                 policy_sha256=checkpoint_fingerprint(args.policy), visual_meshes=VISUAL_MESHES,
                 follower_command=follower_command(policy), portion_target=portion_target_setup(policy))
    if gpu or args.num_envs > 1:  # a GPU table's contents come in blocks of num_envs (sample_cases) and its physics
        # is the GPU's; a batched policy call rounds its floats unlike one call per env (the content amplifies it)
        setup["simulation"] = dict(sim_backend=args.sim_backend, num_envs=args.num_envs)
    with RunJournal(out, journal_setup(args, setup, overrides), args.resume, args.overwrite) as journal:
        cases = covered_cases(journal, args, methods, cases)
        jobs = [(m, batch, settings, [c.index < args.videos and METHODS[m].checkpoint == "policy" for c in batch],
                 args.sim_backend)
                for m in methods
                for batch in batches([c for c in cases if (m, c.index) not in journal.done], args.num_envs, gpu)]
        for batch in episodes_in_turn(_job, jobs, args.workers, "batch" if args.num_envs > 1 else "episode"):
            for ep in batch:
                journal.record(ep.method, ep.case.index, score(ep, target, pose_range))
                name = f"{ep.method}_{ep.case.index:02d}_{ep.case.material}"
                if ep.frames:
                    save_video(ep.frames, out / f"{name}.mp4", fps=CONTROL_FREQ // VIDEO_EVERY)
                if ep.overlays:  # every measured frame with its segmentation (at the analysed size), at the camera's rate
                    save_video(ep.overlays, out / f"{name}_segmentation.mp4", fps=CAMERA_HZ)
                    if ep.method == "closed_loop" and ep.case.index == 0:
                        plot_feedback(ep, target_camera, out / "feedback_overlays.png")
            raise_if_stopped()  # after the batch's files: a resumed run does not run it again
        table = finish_run(journal, args, argv, setup, methods, cases, METHODS, summarise, commit, start,
                           paper_coordination_ndtw=PAPER_NDTW)
    plot_cycles(table["episodes"], target, tol, out / "cycle_maxima.png")
    if args.results:  # the committed table's two figures beside it
        shutil.copy(out / "cycle_maxima.png", args.results.with_name(args.results.stem + "_cycle_maxima.png"))
        if (out / "feedback_overlays.png").exists():
            shutil.copy(out / "feedback_overlays.png", args.results.with_name(args.results.stem + "_feedback.png"))
    print_table(table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
