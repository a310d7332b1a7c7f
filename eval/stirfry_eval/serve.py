"""`stirfry-eval --task WokServe-v1`: the serve evaluation over randomised contents.

Every method runs the same N contents (`cases.sample_cases`: rice / vegetables / sauce in turn, portions of
150-250 rice grains' volume) for one WokServe-v1 episode each (its registered 800 steps unless told):
  closed_loop_no_band the structured_transformer serve policy: the DMP leader's serve, the follower's spatula
                      commanded as it is (the blade band off: the serve's own), and the look into the wok after
                      the serve that serves again while food is left
  closed_loop         the same with the blade band on (the checkpoint's default; an ablation for the serve)
  open_loop_no_band   the same checkpoint with feedback off: one serve (open_loop: with the band)
  closed_loop_parked  the closed loop with the spatula parked beside the wok: the wok alone pours, so the rows
                      show the residue the spatula removes
  act                 LeRobot's ACT, trained with stock lerobot-train on the same dataset
  replay              the first training demonstration's commanded motion, as recorded
Per episode: WokServe-v1's success (at the last step), the shares on the plate at rest, in the wok and spilled,
the serves the leader ran and its residue checks, peak spatula-wok force and contact share. Rates with 95 %
Wilson intervals (`summarise`, which benchmarks/serve.py shares).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stirfry_tasks.envs.wok_serve import SPILL_LIMIT, WokServeEnv
from stirfry_tasks.render_meshes import VISUAL_MESHES
from stirfry_tasks.spec import ACTION, CONTROL_FREQ, VIDEO_EVERY

from .cases import MATERIALS, EvalCase
from .methods import Actor, Method, follower_command

TASK = WokServeEnv.TASK_ID
SERVE_METHODS = {  # the serve's own first: its closed loop runs with the blade band off (docs/design.md, WokServe-v1)
    "closed_loop_no_band": Method("policy", feedback=True, overrides=(("blade_band", False),)),
    "closed_loop": Method("policy", feedback=True),
    "open_loop_no_band": Method("policy", feedback=False, overrides=(("blade_band", False),)),
    "open_loop": Method("policy", feedback=False),
    "closed_loop_parked": Method("policy", feedback=True, parked_spatula=True),
    "act": Method("act"),
    "replay": Method("replay"),
}


@dataclass(frozen=True)
class ServeSettings:
    """What every episode of a serve run shares."""

    policy: str
    act: str | None
    dataset: str
    length: int           # control steps per episode
    image_size: int       # the top camera's, as the checkpoint was trained
    overrides: tuple[tuple[str, float], ...] = ()


def replay_serve(dataset: Path) -> np.ndarray:
    """The first training demonstration's commanded actions (T, 12)."""
    from stirfry_datasets.record import read_episodes, read_splits

    first = min(read_splits(dataset)["splits"]["train"])
    return read_episodes(dataset, (ACTION,))[first][ACTION].astype(np.float64)


def run_serve_episode(method: str, case: EvalCase, settings: ServeSettings, record: bool) -> tuple[dict, dict | None]:
    """(the episode's row, its series when `record`: shares over time and frames)."""
    from stirfry_datasets.record import task_string
    from stirfry_tasks.rollout import TaskRollout

    how = SERVE_METHODS[method]
    replay = replay_serve(Path(settings.dataset)) if how.checkpoint == "replay" else None
    actor = Actor(how, settings.policy, settings.act, settings.overrides, replay, settings.length,
                  [task_string(case.material, TASK)])
    force, shares, frames, unreached = [], [], [], 0
    with TaskRollout(task=TASK, content=case.material, num_particles=case.particles, camera_size=settings.image_size,
                     max_episode_steps=settings.length, render_size=256 if record else None) as rollout:
        obs, info = rollout.reset(seed=case.seed)
        actor.reset(case.seed)
        for t in range(settings.length):
            action = actor(t, [obs])[0]
            obs, info = rollout.step(action)
            force.append(info.spatula_wok_force)
            shares.append((info.plate_share, info.residue_share, info.spilled_share))
            unreached += bool(info.ik_failed or info.action_clipped)
            if record and t % VIDEO_EVERY == 0:
                frames.append(rollout.render())
    checks = list(actor.policy.feedback_rounds(0)) if how.feedback else []
    # the serves the leader ran (or began: a serve planned by the last check counts, though the episode ended first)
    serves = checks[-1].serve + checks[-1].serve_again if checks else (1 if how.checkpoint == "policy" else None)
    force = np.asarray(force)
    row = dict(method=method, content=case.material, particles=case.particles, seed=case.seed, success=info.success,
               plate_share_at_rest=round(info.plate_share_at_rest, 4), plate_share=round(info.plate_share, 4),
               residue_share=round(info.residue_share, 4), spilled_share=round(info.spilled_share, 4),
               peak_spatula_wok_force_N=round(float(force.max()), 2),
               spatula_contact_share=round(float(np.mean(force > 0)), 4), unreached_steps=unreached, serves=serves,
               residue_checks=[dict(step=c.step, serve=c.serve, coverage=c.coverage, residue=c.residue,
                                    serve_again=c.serve_again) for c in checks])
    series = dict(shares=np.asarray(shares), force=force, frames=frames) if record else None
    return row, series


def summarise(rows: list[dict]) -> dict:
    """A method's rates (95 % Wilson intervals) and means over its episodes."""
    from scipy.stats import binomtest

    wins = sum(r["success"] for r in rows)
    ci = binomtest(wins, len(rows)).proportion_ci(0.95, method="wilson")
    mean = lambda k: round(float(np.mean([r[k] for r in rows])), 4)  # noqa: E731
    out = dict(episodes=len(rows), success_pc=round(100 * wins / len(rows), 1),
               success_pc_ci95=[round(100 * ci.low, 1), round(100 * ci.high, 1)],
               plate_share_at_rest=mean("plate_share_at_rest"), residue_share=mean("residue_share"),
               max_residue_share=max(r["residue_share"] for r in rows), spilled_share=mean("spilled_share"),
               max_spilled_share=max(r["spilled_share"] for r in rows),
               episodes_over_spill_limit=sum(r["spilled_share"] > SPILL_LIMIT for r in rows),
               peak_spatula_wok_force_N=max(r["peak_spatula_wok_force_N"] for r in rows),
               mean_episode_peak_spatula_wok_force_N=mean("peak_spatula_wok_force_N"),
               spatula_contact_share=mean("spatula_contact_share"),
               residue_share_by_content={k: round(float(np.mean([r["residue_share"] for r in rows if r["content"] == k])), 4)
                                         for k in MATERIALS if any(r["content"] == k for r in rows)})
    served = [r["serves"] for r in rows if r.get("serves") is not None]
    if served:
        out["mean_serves"] = round(float(np.mean(served)), 3)
        out["episodes_served_twice_or_more"] = sum(s >= 2 for s in served)
    return out


def plot_shares(series: dict[str, dict], title: str, path: Path) -> None:
    """The shares on the plate / in the wok / spilled over time, one panel per method, for one content."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(series), figsize=(4.2 * len(series), 3.0), sharey=True, squeeze=False)
    for ax, (method, s) in zip(axes[0], series.items()):
        t = np.arange(len(s["shares"])) / CONTROL_FREQ
        for k, (label, colour) in enumerate((("on the plate", "tab:green"), ("in the wok", "tab:red"), ("spilled", "k"))):
            ax.plot(t, s["shares"][:, k], color=colour, label=label)
        ax.set(title=method, xlabel="time [s]", ylim=(-0.02, 1.02))
    axes[0, 0].set_ylabel("share of the particles")
    axes[0, 0].legend(loc="center left", fontsize=8)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _job(job):
    return run_serve_episode(*job)


def evaluate_serve(args, methods: list[str], overrides: tuple[tuple[str, float], ...], policy,
                   argv: list[str] | None) -> int:
    """stirfry-eval's WokServe-v1 run: every method on the same contents; the table (results.json in --out,
    merged into --results), the first content's shares over time (`*_shares.png`) and its videos. Each finished
    episode's row is kept in the run's journal (stirfry_eval.journal) as it finishes, so `--resume` finishes a
    stopped run. The rows of methods this run did not evaluate are kept from --results when its setup
    (checkpoint, contents, episode length) is this run's, so `--methods act` adds ACT to a table."""
    import shutil
    import time

    from stirfry_tasks.files import raise_if_stopped
    from stirfry_tasks.provenance import commit_stamp
    from stirfry_tasks.spec import IMAGE

    from .cases import sample_cases
    from .journal import RunJournal, covered_cases, finish_run, journal_setup
    from .methods import checkpoint_fingerprint
    from .plots import save_video
    from .running import episodes_in_turn

    settings = ServeSettings(policy=str(args.policy), act=None if args.act is None else str(args.act),
                             dataset=str(args.dataset), length=args.episode_length,
                             image_size=policy.config.input_features[IMAGE].shape[-1], overrides=overrides)
    cases = sample_cases(args.contents, args.seed, tuple(args.portion))
    args.out.mkdir(parents=True, exist_ok=True)
    start, commit = time.time(), commit_stamp()
    setup = dict(task=TASK, seed=args.seed, contents=args.contents, portion=list(args.portion),
                 episode_length=args.episode_length, policy_sha256=checkpoint_fingerprint(args.policy),
                 residue_goal=policy.config.residue_goal, max_serves=policy.config.max_serves, visual_meshes=VISUAL_MESHES,
                 follower_command=follower_command(policy))
    first = {}
    with RunJournal(args.out, journal_setup(args, setup, overrides), args.resume, args.overwrite) as journal:
        cases = covered_cases(journal, args, methods, cases)
        jobs = [(m, c, settings, c.index < args.videos) for m in methods for c in cases if (m, c.index) not in journal.done]
        for (method, case, _, _), (row, series) in zip(jobs, episodes_in_turn(_job, jobs, args.workers)):
            journal.record(method, case.index, row)
            if series is not None:
                save_video(series["frames"], args.out / f"{method}_{row['seed']}_{row['content']}.mp4",
                           fps=CONTROL_FREQ // VIDEO_EVERY)
                if case.index == 0:
                    first[method] = series
            raise_if_stopped()  # after the episode's files: a resumed run does not run it again
        table = finish_run(journal, args, argv, setup, methods, cases, SERVE_METHODS, summarise, commit, start)
    shares = args.out / "shares.png"
    if first:  # the first content's series (a resumed run has those of the episodes it ran)
        c = cases[0]
        plot_shares(first, f"{TASK}, {c.material}, {c.particles} particles, env seed {c.seed}", shares)
        if args.results:
            shutil.copy(shares, args.results.with_name(args.results.stem + "_shares.png"))
    print_serve_table(table)
    return 0


def print_serve_table(table: dict) -> None:
    print(f"\n{TASK}: {table['contents']} contents, seed {table['seed']}, {table['episode_length']} steps")
    print(f"{'method':20s} {'success %':>18s} {'on plate':>9s} {'residue':>8s} {'max spill':>9s} {'peak N':>7s} {'serves':>7s}")
    for m, s in table["methods"].items():
        lo, hi = s["success_pc_ci95"]
        print(f"{m:20s} {s['success_pc']:6.1f} ({lo:5.1f}-{hi:5.1f}) {s['plate_share_at_rest']:9.3f} {s['residue_share']:8.3f} "
              f"{s['max_spilled_share']:9.3f} {s['peak_spatula_wok_force_N']:7.1f} {s.get('mean_serves', float('nan')):7.2f}")
