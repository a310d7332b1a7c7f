"""`stirfry-eval`: the displacement-success evaluation of Liu et al. sec. VI over randomised contents.

Every method runs the same N contents (content type in turn rice / vegetables / sauce, portion drawn in
--portion, the type's physical properties drawn by the env from its seed) for one long episode each:

  closed_loop   the structured_transformer policy with visual feedback (adjusts its push every round)
  open_loop     the same checkpoint with --policy.feedback=false (the demonstrated motion, unadjusted)
  act           LeRobot's ACT, trained with stock lerobot-train on the same dataset (--act)
  replay        the first scale-1 training demonstration's commanded motion, its cycles repeated

An episode succeeds when its last two completed cycles each peak within the env's tolerance (0.08) of the
demonstrations' displacement (the policy's learned target, simulator measure) and nothing spilled; rounds to
success counts the closed loop's push changes before the first step the env reports success. Coordination:
nDTW (lerobot_policy_stirfry.metrics) of the commanded vs the achieved spatula poses, with the train split's
range (paper: 0.0049).

Writes the table to --results (benchmarks/results/closed_loop.json), per-episode records, plots, and for
the first --videos contents rollout videos and per-frame segmentation-overlay videos to --out.
  Usage: stirfry-eval --policy CKPT --dataset DIR [--act CKPT] [--contents 20 --seed 0 --workers 2]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from functools import lru_cache
from multiprocessing import get_context
from pathlib import Path

import numpy as np
from tqdm import tqdm

from .lerobot_env import CONTROL_FREQ, StirFryLeRobotEnv
from .rollout import save_json, save_video

METHODS = ("closed_loop", "open_loop", "act", "replay")
KINDS = ("rice", "vegetables", "sauce")
PAPER_NDTW = 0.0049
VIDEO_EVERY = 2  # render every 2nd control step: 25 fps videos


@dataclass(frozen=True)
class Content:
    index: int
    kind: str
    particles: int
    seed: int


def contents(n: int, seed: int, portion: tuple[int, int]) -> list[Content]:
    """N contents: the type in turn, the portion drawn as a volume (in rice grains' worth, so a portion of
    bigger vegetable pieces has fewer of them: the same fill of the wok), properties drawn by the env."""
    from stirfry_tasks.content import CONTENT_TYPES

    size = {k: np.mean(CONTENT_TYPES[k].radius) ** 3 for k in KINDS}
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        kind = KINDS[i % len(KINDS)]
        grains = rng.uniform(portion[0], portion[1])
        out.append(Content(i, kind, max(1, int(round(grains * size["rice"] / size[kind]))), seed * 1000 + i))
    return out


@lru_cache(maxsize=4)
def load_policy(path: str, feedback: bool | None, overrides: tuple[tuple[str, float], ...] = ()):
    """(policy, preprocessor, postprocessor) from a lerobot-train checkpoint, as lerobot-eval builds them;
    `feedback` (when given) and `overrides`, (config field, value) pairs, override the checkpoint's config."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    import lerobot_policy_stirfry  # noqa: F401  registers structured_transformer (lerobot's CLIs do it by plugin)

    cfg = PreTrainedConfig.from_pretrained(path)
    cfg.device = "cpu"
    policy = get_policy_class(cfg.type).from_pretrained(path, config=cfg)
    if feedback is not None:
        policy.config.feedback = feedback
    for name, value in overrides:
        setattr(policy.config, name, value)
    policy.eval()
    pre, post = make_pre_post_processors(cfg, pretrained_path=path,
                                         preprocessor_overrides={"device_processor": {"device": "cpu"}})
    return policy, pre, post


def policy_action(policy, pre, post, obs: dict, task: str) -> np.ndarray:
    """One control step of a LeRobot policy on one StirFryLeRobotEnv observation, as lerobot-eval runs it."""
    import torch
    from lerobot.envs.utils import preprocess_observation

    batch = preprocess_observation({"pixels": {"top": obs["pixels"]["top"][None]}, "agent_pos": obs["agent_pos"][None],
                                    "environment_state": obs["environment_state"][None]})
    batch["task"] = [task]
    with torch.inference_mode():
        return post(policy.select_action(pre(batch)))[0].numpy().astype(np.float64)


@lru_cache(maxsize=2)  # the same demonstration for every content of a run
def replay_actions(dataset: Path, length: int) -> np.ndarray:
    """The first scale-1 train demonstration's commanded actions, its cycles repeated up to `length` steps."""
    from stirfry_datasets.record import read_episodes, read_splits

    meta = read_splits(dataset)
    train = set(meta["splits"]["train"])
    demo = next(r["episode_index"] for r in meta["episodes"] if r["episode_index"] in train and abs(r["scale"] - 1) < 1e-6)
    cols = read_episodes(dataset, ("action", "cycle"))[demo]
    actions, cycle = cols["action"].astype(np.float64), cols["cycle"][:, 0]
    head, cycles = actions[cycle == 0], actions[cycle >= 1]
    reps = int(np.ceil(max(length - len(head), 0) / len(cycles))) + 1
    return np.concatenate([head, *[cycles] * reps])[:length]


def right_arm_range(dataset: Path) -> tuple[np.ndarray, np.ndarray]:
    """The train split's spatula pose range, as nDTW defines it."""
    from stirfry_datasets.record import read_episodes, read_splits

    train = read_splits(dataset)["splits"]["train"]
    right = np.concatenate([cols["action"][:, 6:] for e, cols in read_episodes(dataset, ("action",)).items() if e in train])
    return right.min(0).astype(np.float64), right.max(0).astype(np.float64)


def run_episode(method: str, content: Content, args: dict, record: bool) -> dict:
    """One episode of one method on one content; the per-step series it returns are what the table is made of."""
    import torch

    from lerobot_policy_stirfry.vision import measure, overlay

    env = StirFryLeRobotEnv(content=content.kind, num_particles=content.particles, episode_length=args["length"],
                            target_displacement=args["target"], image_size=args["image_size"])
    policy = None
    if method in ("closed_loop", "open_loop"):
        policy, pre, post = load_policy(args["policy"], method == "closed_loop", args["overrides"])
    elif method == "act":
        policy, pre, post = load_policy(args["act"], None)
    else:
        actions = replay_actions(Path(args["dataset"]), args["length"])
    series = {k: [] for k in ("displacement", "vision", "frame_displacement", "commanded_right", "achieved_right",
                              "force", "success", "spill", "cycle")}
    frames, overlays = [], []
    try:
        obs, info = env.reset(seed=content.seed)
        if policy is not None:
            policy.reset()
        torch.manual_seed(content.seed)
        for t in range(args["length"]):
            if policy is not None:
                action = policy_action(policy, pre, post, obs, env.task_description)
            else:
                action = actions[t]
            if t % env.hold == 0:  # a new camera frame: the vision measure beside the simulator's
                m = measure(obs["pixels"]["top"])
                series["vision"].append(np.nan if m is None else m.displacement)
                series["frame_displacement"].append(info["displacement"])
                if record:
                    overlays.append(overlay(obs["pixels"]["top"], m))
            obs, _, _, _, info = env.step(action)
            series["displacement"].append(info["displacement"])
            series["commanded_right"].append(np.asarray(action[6:], np.float64))
            series["achieved_right"].append(obs["agent_pos"][6:].astype(np.float64))
            series["force"].append(info["spatula_wok_force"])
            series["success"].append(info["is_success"])
            series["spill"].append(info["spill_count"])
            series["cycle"].append(info["cycle"])
            if record and t % VIDEO_EVERY == 0:
                frames.append(env.render())
        done = max(info["cycle"] - 1, 0)  # the cycle in progress has no maximum yet
        cycle_maxima = env._env.unwrapped.completed_cycle_maxima()[0, :done].tolist()
        spill = info["spill_count"]
    finally:
        env.close()
    log = policy.feedback_log[0] if method == "closed_loop" else []
    return dict(method=method, content=content.__dict__, cycle_maxima=cycle_maxima, spill=spill, log=log,
                series=series, frames=frames, overlays=overlays)


def score(ep: dict, target: float, right_range) -> dict:
    from lerobot_policy_stirfry.metrics import ndtw

    s = ep["series"]
    success_steps = np.flatnonzero(s["success"])
    success = bool(s["success"][-1])
    rounds = None
    if len(success_steps):
        first = success_steps[0]
        rounds = sum(1 for r in ep["log"] if r["changed"] and r["step"] < first)
    last = np.asarray(ep["cycle_maxima"][-2:])
    commanded, achieved = np.stack(s["commanded_right"])[:-1], np.stack(s["achieved_right"])[1:]
    vision, privileged = np.asarray(s["vision"]), np.asarray(s["frame_displacement"])
    seen = np.isfinite(vision)
    spilled = np.flatnonzero(np.asarray(s["spill"]) > 0)
    return dict(
        content=ep["content"]["kind"], particles=ep["content"]["particles"], seed=ep["content"]["seed"],
        success=success, rounds_to_success=rounds, success_within_3_rounds=success and rounds is not None and rounds <= 3,
        final_abs_error=round(float(np.abs(last - target).mean()), 4) if len(last) else None,
        cycle_maxima=[round(x, 3) for x in ep["cycle_maxima"]], spilled_particles=int(ep["spill"]),
        first_spill_cycle=int(s["cycle"][spilled[0]]) if len(spilled) else None,
        max_spatula_wok_force_N=round(float(max(s["force"])), 2),
        coordination_ndtw=round(ndtw(commanded, achieved, *right_range), 5),
        vision_mae=round(float(np.abs(vision[seen] - privileged[seen]).mean()), 4) if seen.any() else None,
        feedback_rounds=[{k: r[k] for k in ("cycle", "measured", "push", "changed")} for r in ep["log"]])


def summarise(rows: list[dict]) -> dict:
    def mean(key):
        vals = [r[key] for r in rows if r[key] is not None]
        return round(float(np.mean(vals)), 4) if vals else None

    from scipy.stats import binomtest

    rounds = [r["rounds_to_success"] for r in rows if r["success"] and r["rounds_to_success"] is not None]
    successes = sum(r["success"] for r in rows)
    ci = binomtest(successes, len(rows)).proportion_ci(0.95, method="wilson")  # 20 contents: +-15 points or so
    return dict(episodes=len(rows), success_pc=round(100 * successes / len(rows), 1),
                success_pc_ci95=[round(100 * ci.low, 1), round(100 * ci.high, 1)],
                success_within_3_rounds_pc=round(100 * np.mean([r["success_within_3_rounds"] for r in rows]), 1),
                mean_rounds_to_success=round(float(np.mean(rounds)), 2) if rounds else None,
                final_abs_error=mean("final_abs_error"), spill_episodes=sum(r["spilled_particles"] > 0 for r in rows),
                spilled_particles=sum(r["spilled_particles"] for r in rows),
                max_spatula_wok_force_N=mean("max_spatula_wok_force_N"), coordination_ndtw=mean("coordination_ndtw"),
                vision_mae=mean("vision_mae"),
                success_pc_by_content={k: round(100 * np.mean([r["success"] for r in rows if r["content"] == k]), 1)
                                       for k in KINDS if any(r["content"] == k for r in rows)})


def _job(job):
    method, content, args, record = job
    return run_episode(method, content, args, record)


def _one_thread() -> None:
    """Worker start-up: one torch thread each. Two 2-thread torch processes on 2 cores spin against each other
    and run several times slower than one after the other (measured)."""
    import torch

    torch.set_num_threads(1)


def plot_cycles(rows: dict[str, list[dict]], target: float, tol: float, path: Path) -> None:
    """Per-cycle maximum displacement of every episode, one panel per method, coloured by content type."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(rows), figsize=(4 * len(rows), 3.2), sharey=True, squeeze=False)
    colours = dict(rice="tab:olive", vegetables="tab:orange", sauce="tab:brown")
    for ax, (method, episodes) in zip(axes[0], rows.items()):
        ax.axhspan(target - tol, target + tol, color="g", alpha=0.15, label="target ± tolerance")
        for r in episodes:
            ax.plot(np.arange(1, len(r["cycle_maxima"]) + 1), r["cycle_maxima"], color=colours[r["content"]], alpha=0.6, lw=1)
        ax.set(title=method, xlabel="cycle")
    axes[0, 0].set_ylabel("per-cycle max $\\delta$")
    for kind, c in colours.items():
        axes[0, -1].plot([], [], color=c, label=kind)
    axes[0, -1].legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_feedback(ep: dict, target_vision: float, path: Path) -> None:
    """Like the paper's Fig. 8: segmentation overlays across the episode over the displacement curves."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = ep["series"]
    picks = np.linspace(0, len(ep["overlays"]) - 1, 8).astype(int)
    fig = plt.figure(figsize=(12, 5))
    for i, k in enumerate(picks):
        ax = fig.add_subplot(2, 8, i + 1)
        ax.imshow(ep["overlays"][k])
        ax.set_title(f"{k / 10:.1f} s", fontsize=8)
        ax.axis("off")
    ax = fig.add_subplot(2, 1, 2)
    t = np.arange(len(s["displacement"])) / CONTROL_FREQ
    ax.plot(t, s["displacement"], lw=1, label="simulator $\\delta$")
    ax.plot(np.arange(len(s["vision"])) / 10, s["vision"], ".", ms=3, label="camera $\\delta$ (10 Hz)")
    ax.axhline(target_vision, color="k", ls="--", lw=1, label="target (camera, from the demonstrations)")
    if ep["log"]:  # the controller's aim: the target less the policy's target_margin
        ax.axhline(ep["log"][0]["target"], color="k", ls=":", lw=1, label="aim of the closed loop")
    for r in ep["log"]:
        if r["changed"]:
            ax.axvline(r["step"] / CONTROL_FREQ, color="r", lw=0.8, alpha=0.6)
    ax.set(xlabel="time [s] (red: push adjusted)", ylabel="$\\delta$", ylim=(0, 1))
    ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", type=Path, required=True, help="structured_transformer checkpoint (pretrained_model)")
    p.add_argument("--dataset", type=Path, required=True, help="the stirfry dataset it was trained on")
    p.add_argument("--act", type=Path, default=None, help="ACT checkpoint trained on the same dataset")
    p.add_argument("--target-margin", type=float, default=None,
                   help="how far below the target the closed loop aims (default: the checkpoint's; 0 = the paper's rule)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a numeric field of the checkpoint's config, e.g. --set initial_push=-0.03 (repeatable)")
    p.add_argument("--methods", default=",".join(METHODS))
    p.add_argument("--contents", type=int, default=20)
    p.add_argument("--portion", type=int, nargs=2, default=(150, 250),
                   help="portion range, in rice grains' volume (default: 150-250, the datasets' 200 in the middle)")
    p.add_argument("--episode-length", type=int, default=650, help="control steps (650: static + 12 cycles)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--videos", type=int, default=2, help="contents recorded as videos (closed and open loop)")
    p.add_argument("--out", type=Path, default=Path("outputs/closed_loop"))
    p.add_argument("--results", type=Path, default=None, help="also write the table here (benchmarks/results/...)")
    args = p.parse_args(argv)

    methods = [m for m in args.methods.split(",") if m]
    unknown = set(methods) - set(METHODS)
    if unknown:
        p.error(f"unknown methods {sorted(unknown)}; choose from {list(METHODS)}")
    if "act" in methods and args.act is None:
        print("[stirfry-eval] no --act checkpoint: ACT is left out")
        methods.remove("act")
    overrides = parse_overrides(p, args.overrides) + ((("target_margin", args.target_margin),)
                                                      if args.target_margin is not None else ())
    policy, _, _ = load_policy(str(args.policy), True, overrides)
    target_vision, target = (float(x) for x in policy.displacement_target)
    if target <= 0:
        p.error(f"{args.policy} has no learned displacement target (train it with lerobot-train on a stirfry dataset)")
    tol = 0.08  # StirFry-v1's displacement_tolerance default
    right_range = right_arm_range(args.dataset)
    shared = dict(policy=str(args.policy), act=str(args.act), dataset=str(args.dataset), length=args.episode_length,
                  overrides=overrides,
                  target=target, image_size=policy.config.input_features["observation.images.top"].shape[-1])
    cases = contents(args.contents, args.seed, tuple(args.portion))
    jobs = [(m, c, shared, c.index < args.videos and m in ("closed_loop", "open_loop")) for m in methods for c in cases]
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    start = time.time()
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()  # the code that runs
    episodes = {m: [] for m in methods}
    pool = ProcessPoolExecutor(args.workers, mp_context=get_context("forkserver"), initializer=_one_thread) if args.workers > 1 else None
    results = pool.map(_job, jobs) if pool else map(_job, jobs)
    for ep in tqdm(results, total=len(jobs), desc="episodes", unit="ep"):
        episodes[ep["method"]].append(ep)
        c = ep["content"]
        if ep["frames"]:
            save_video(ep["frames"], out / f"{ep['method']}_{c['index']:02d}_{c['kind']}.mp4", fps=CONTROL_FREQ // VIDEO_EVERY)
        if ep["overlays"]:  # every measured frame with its segmentation (at the analysed size), at the camera's 10 Hz
            save_video(ep["overlays"], out / f"{ep['method']}_{c['index']:02d}_{c['kind']}_segmentation.mp4", fps=10)
            if ep["method"] == "closed_loop" and c["index"] == 0:
                plot_feedback(ep, target_vision, out / "feedback_overlays.png")
    if pool:
        pool.shutdown()
    rows = {m: [score(ep, target, right_range) for ep in eps] for m, eps in episodes.items()}
    setup = dict(seed=args.seed, contents=args.contents, portion=list(args.portion), episode_length=args.episode_length,
                 target_displacement=round(target, 4), target_displacement_camera=round(target_vision, 4), tolerance=tol)
    kept, kept_commands = previous_rows(args.results, setup, methods)
    rows = {m: kept.get(m) or rows[m] for m in METHODS if m in kept or m in rows}
    command = "stirfry-eval " + " ".join(argv if argv is not None else sys.argv[1:])
    table = dict(commands=kept_commands + [command], commit=commit, **setup,
                 paper_coordination_ndtw=PAPER_NDTW, minutes=round((time.time() - start) / 60, 1),
                 methods={m: summarise(r) for m, r in rows.items()})
    save_json(dict(table, episodes=rows), out / "results.json")
    plot_cycles(rows, target, tol, out / "cycle_maxima.png")
    if args.results:  # the committed table, and its two figures beside it (the README shows them)
        save_json(dict(table, episodes=rows), args.results)
        shutil.copy(out / "cycle_maxima.png", args.results.with_name(args.results.stem + "_cycle_maxima.png"))
        if (out / "feedback_overlays.png").exists():
            shutil.copy(out / "feedback_overlays.png", args.results.with_name(args.results.stem + "_feedback.png"))
    print_table(table)
    return 0


def parse_overrides(parser: argparse.ArgumentParser, items: list[str]) -> tuple[tuple[str, float], ...]:
    """`FIELD=VALUE` strings -> ((field, float), ...); an unknown field or a non-number is a parser error."""
    from lerobot_policy_stirfry.structured_transformer.configuration_structured_transformer import StructuredTransformerConfig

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


def previous_rows(path: Path | None, setup: dict, methods: list[str]) -> tuple[dict[str, list[dict]], list[str]]:
    """Rows of the methods this run did not evaluate, and the commands that made them, from an earlier
    --results file with the same setup (so `--methods act` adds ACT to a table without rerunning the others)."""
    if path is None or not path.exists():
        return {}, []
    old = json.loads(path.read_text())
    if any(old.get(k) != v for k, v in setup.items()):
        return {}, []
    kept = {m: [{**r, "from_commit": r.get("from_commit", old["commit"])} for r in rows]
            for m, rows in old["episodes"].items() if m not in methods}
    return kept, old.get("commands", []) if kept else []


def print_table(table: dict) -> None:
    print(f"[stirfry-eval] {table['contents']} contents, target delta {table['target_displacement']} "
          f"+- {table['tolerance']} (camera {table['target_displacement_camera']}), {table['minutes']} min")
    print(f"  {'method':<12} {'success':>8} {'95% CI':>11} {'<=3 rnds':>8} {'rounds':>6} {'|d-t|':>6} {'spill':>5} "
          f"{'force N':>7} {'nDTW':>7}")
    for m, s in table["methods"].items():
        ci = "{:.0f}-{:.0f}%".format(*s["success_pc_ci95"])
        print(f"  {m:<12} {s['success_pc']:>7}% {ci:>11} {s['success_within_3_rounds_pc']:>7}% {str(s['mean_rounds_to_success']):>6} "
              f"{str(s['final_abs_error']):>6} {s['spill_episodes']:>5} {str(s['max_spatula_wok_force_N']):>7} "
              f"{str(s['coordination_ndtw']):>7}")


if __name__ == "__main__":
    raise SystemExit(main())
