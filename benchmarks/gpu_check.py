"""StirFry-v1 on ManiSkill's GPU simulation (physx_cuda): throughput, and the physics against the CPU run.

For `--num-envs` 16 / 256 / 1024 parallel envs, every env runs the scripted stir-fry motion (4 cycles, demo
speed); the table gives env steps per second (control steps x envs), each env's mean cycle maximum of delta
over cycles 2-4 and its spill. The reference is the CPU simulation of the same motion over `--cpu-seeds`
seeds of the same content: a GPU env passes when its mean cycle maximum lies within the CPU seeds' range
widened by `--tolerance` and it spilled nothing. GPU and CPU PhysX differ in solver details, and the GPU
envs of one run share one content draw, so the check is against the CPU seeds' spread, not seed for seed.

The goal (issue 35): at least 10 000 env-steps/s at 1024 envs x 300 particles on one H100, every env within
tolerance. Both simulations settle the content for `settle_steps` physics steps at reset (the GPU after
ManiSkill has applied the reset to its buffers). Sizes that would not finish within `--budget-s` are skipped.

With `--policy CKPT --dataset DIR` it also times the batched evaluation, `stirfry-eval --num-envs N
--sim-backend physx_cuda` (stirfry_eval.running.run_batch, the closed loop, `--eval-length` steps), at each of
`--eval-envs` N, in env-steps/s, and checks it against the same contents on the CPU (the first
`--eval-cpu-contents` of the batch, one by one): the GPU batch passes when its success rate lies within the
CPU's 95 % interval and its mean final |delta - target| within `--tolerance` of the CPU's. Writes
benchmarks/results/gpu_check.json (not with --cpu-only; `--cpu-only` runs the evaluation's CPU side, and its
batched code on the CPU, to check the script before a GPU is lent).

Usage: python benchmarks/gpu_check.py [--num-envs 16 256 1024] [--policy CKPT --dataset DIR] [--cpu-only]
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from bench_common import save_result

import stirfry_tasks  # noqa: F401  registers StirFry-v1
from stirfry_tasks.motions import scripted_stir_fry
from stirfry_tasks.rollout import TaskRollout

RESULTS = Path(__file__).parent / "results" / "gpu_check.json"
CONTENT = "rice"
EVAL_METHOD = "closed_loop"
GOAL_STEPS_PER_S = 10_000


def cycle_means(history: np.ndarray, completed: np.ndarray) -> np.ndarray:
    """(num_envs,) mean cycle maximum over the completed cycles after the first."""
    out = np.full(len(history), np.nan)
    for i, (row, n) in enumerate(zip(history, completed)):
        if n > 1:
            out[i] = row[1:n].mean()
    return out


def cpu_reference(actions: np.ndarray, seeds: int, particles: int) -> dict:
    means, spills, start = [], [], time.perf_counter()
    for seed in range(seeds):
        with TaskRollout(content=CONTENT, num_particles=particles, camera_hz=None,
                         max_episode_steps=len(actions) + 1) as rollout:
            rollout.reset(seed=seed)
            for a in actions:
                _, info = rollout.step(a)
            maxima = np.array(rollout.completed_cycle_maxima(info))
            means.append(float(maxima[1:].mean()))
            spills.append(info.spill_count)
    rate = seeds * len(actions) / (time.perf_counter() - start)
    return dict(seeds=seeds, cycle_max_delta_means=[round(m, 4) for m in means], spills=spills,
                env_steps_per_s=round(rate, 1))


def gpu_run(actions: np.ndarray, num_envs: int, particles: int) -> dict:
    build = time.perf_counter()
    env = gym.make("StirFry-v1", num_envs=num_envs, sim_backend="physx_cuda", obs_mode="state",
                   content=CONTENT, num_particles=particles, max_episode_steps=len(actions) + 10)
    env.reset(seed=list(range(num_envs)))  # settles the content, as the CPU reset does
    build_s = time.perf_counter() - build
    batch = torch.as_tensor(actions, dtype=torch.float32, device="cuda")
    torch.cuda.synchronize()
    start = time.perf_counter()
    for a in batch:
        _, _, _, _, info = env.step(a[None].repeat(num_envs, 1))
    torch.cuda.synchronize()
    elapsed = time.perf_counter() - start
    u = env.unwrapped
    means = cycle_means(u.completed_cycle_maxima().cpu().numpy(), (info["cycle"] - 1).clamp_min(0).cpu().numpy())
    spills = info["spill_count"].cpu().numpy()
    env.close()
    return dict(num_envs=num_envs, build_s=round(build_s, 1), control_steps=len(batch),
                env_steps_per_s=round(num_envs * len(batch) / elapsed, 1), means=means, spills=spills)


def evaluation_settings(policy_path: Path, dataset: Path, length: int):
    """stirfry-eval's RunSettings for a checkpoint (stirfry_eval.cli.evaluate builds the same), and the train
    split's spatula range its scores read."""
    from stirfry_eval.methods import load_policy
    from stirfry_eval.running import RunSettings
    from stirfry_eval.scoring import spatula_range
    from stirfry_tasks.spec import IMAGE

    policy, _, _ = load_policy(str(policy_path), True)
    settings = RunSettings(policy=str(policy_path), act=None, dataset=str(dataset), length=length,
                           target=policy.target[1], image_size=policy.config.input_features[IMAGE].shape[-1])
    return settings, spatula_range(dataset)


def evaluated_batch(cases: list, settings, pose_range, sim_backend: str, batched: bool) -> dict:
    """The closed loop on `cases` (one batch, or one by one), timed: success and final error per episode."""
    from stirfry_eval.running import run_batch
    from stirfry_eval.scoring import rates, score

    start = time.perf_counter()
    groups = [cases] if batched else [[c] for c in cases]
    eps = [ep for g in groups for ep in run_batch(EVAL_METHOD, g, settings, [False] * len(g), sim_backend)]
    if sim_backend == "physx_cuda":
        torch.cuda.synchronize()
    elapsed = time.perf_counter() - start
    rows = [score(ep, settings.target, pose_range) for ep in eps]
    errors = [r["final_abs_error"] for r in rows if r["final_abs_error"] is not None]
    return dict(rates(rows), env_steps_per_s=round(len(cases) * settings.length / elapsed, 1),
                final_abs_error_mean=float(np.mean(errors)) if errors else float("nan"), seconds=round(elapsed, 1))


def evaluation_check(args) -> dict:
    """The batched evaluation at each of --eval-envs, against the CPU on the batch's first contents."""
    from stirfry_eval.cases import sample_cases

    settings, pose_range = evaluation_settings(args.policy, args.dataset, args.eval_length)
    backend = "physx_cpu" if args.cpu_only else "physx_cuda"
    rows = []
    for n in ([2] if args.cpu_only else sorted(args.eval_envs)):
        cases = sample_cases(n, args.eval_seed, (150, 250), batch=n)  # a GPU batch shares material and portion
        cpu = evaluated_batch(cases[:args.eval_cpu_contents], settings, pose_range, "physx_cpu", batched=False)
        batch = evaluated_batch(cases, settings, pose_range, backend, batched=True)
        (lo, hi), rate = cpu["success_pc_ci95"], batch["success_pc"]
        error_gap = abs(batch["final_abs_error_mean"] - cpu["final_abs_error_mean"])
        spills = round(batch["spill_episodes_pc"] * n / 100)
        rows.append(dict(num_envs=n, material=cases[0].material, particles=cases[0].particles, sim_backend=backend,
                         env_steps_per_s=batch["env_steps_per_s"], cpu_env_steps_per_s=cpu["env_steps_per_s"],
                         success_pc=float(rate), cpu_success_pc_ci95=[float(lo), float(hi)], final_abs_error_gap=round(float(error_gap), 4),
                         spill_episodes=spills, cpu_spill_episodes_pc=cpu["spill_episodes_pc"],
                         passed=bool(lo <= rate <= hi and error_gap <= args.tolerance and spills == 0)))
        r = rows[-1]
        print(f"evaluation, {n} envs ({backend}): {r['env_steps_per_s']} env-steps/s (CPU one by one "
              f"{r['cpu_env_steps_per_s']}), success {r['success_pc']} % vs CPU CI {r['cpu_success_pc_ci95']}, "
              f"final-error gap {r['final_abs_error_gap']}, spill episodes {r['spill_episodes']}: "
              f"{'pass' if r['passed'] else 'FAIL'}")
    return dict(method=EVAL_METHOD, episode_length=args.eval_length, seed=args.eval_seed, rows=rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num-envs", type=int, nargs="+", default=[16, 256, 1024])
    parser.add_argument("--particles", type=int, default=300, help="per env (default 300: the goal's size)")
    parser.add_argument("--cpu-seeds", type=int, default=4)
    parser.add_argument("--tolerance", type=float, default=0.05, help="on the mean cycle maximum of delta")
    parser.add_argument("--budget-s", type=float, default=270.0, help="skip sizes that would run past this")
    parser.add_argument("--cpu-only", action="store_true", help="the CPU reference alone (no GPU needed)")
    parser.add_argument("--policy", type=Path, default=None, help="a structured_transformer checkpoint: also time the "
                        "batched evaluation (e.g. make demo's outputs/demo/train/checkpoints/last/pretrained_model)")
    parser.add_argument("--dataset", type=Path, default=None, help="the dataset it was trained on")
    parser.add_argument("--eval-envs", type=int, nargs="+", default=[16, 64])
    parser.add_argument("--eval-length", type=int, default=320, help="control steps per episode (static + 5 cycles)")
    parser.add_argument("--eval-cpu-contents", type=int, default=4, help="of each batch, run on the CPU too")
    parser.add_argument("--eval-seed", type=int, default=900, help="the contents' seed (none of the development seeds)")
    args = parser.parse_args()
    if (args.policy is None) != (args.dataset is None):
        parser.error("--policy and --dataset come together: the checkpoint and the dataset it was trained on")
    if not args.cpu_only and not torch.cuda.is_available():
        raise SystemExit("gpu_check: no CUDA device here; run it on a GPU machine, or pass --cpu-only")
    start = time.perf_counter()
    actions, *_ = scripted_stir_fry(n_cycles=4)
    cpu = cpu_reference(actions, args.cpu_seeds, args.particles)
    lo, hi = min(cpu["cycle_max_delta_means"]) - args.tolerance, max(cpu["cycle_max_delta_means"]) + args.tolerance
    rows, last_s = [], 0.0
    print(f"CPU reference, {args.cpu_seeds} seeds: mean cycle max delta {cpu['cycle_max_delta_means']}, "
          f"spills {cpu['spills']}; a GPU env passes within [{lo:.3f}, {hi:.3f}] with no spill")
    if not args.cpu_only:
        for n in sorted(args.num_envs):
            if time.perf_counter() - start + 4 * last_s > args.budget_s:
                rows.append(dict(num_envs=n, skipped="would exceed --budget-s"))
                continue
            t = time.perf_counter()
            r = gpu_run(actions, n, args.particles)
            last_s = time.perf_counter() - t
            means, spills = r.pop("means"), r.pop("spills")
            ok = (means >= lo) & (means <= hi) & (spills == 0)
            r["meets_goal"] = bool(n >= 1024 and r["env_steps_per_s"] >= GOAL_STEPS_PER_S and ok.all())
            rows.append(dict(**r, cycle_max_delta_mean=round(float(np.nanmean(means)), 4),
                             cycle_max_delta_range=[round(float(np.nanmin(means)), 4), round(float(np.nanmax(means)), 4)],
                             spill_envs=int((spills > 0).sum()), envs_within_tolerance=int(ok.sum()),
                             passed=bool(ok.all())))
    print(f"\n{'num_envs':>9}{'env steps/s':>13}{'build s':>9}{'mean δ':>9}{'δ range':>18}{'spill envs':>12}{'pass':>9}")
    print(f"{'CPU x1':>9}{cpu['env_steps_per_s']:>13}{'':>9}{np.mean(cpu['cycle_max_delta_means']):>9.3f}"
          f"{str([round(lo + args.tolerance, 3), round(hi - args.tolerance, 3)]):>18}{sum(s > 0 for s in cpu['spills']):>12}{'ref':>9}")
    for r in rows:
        if "skipped" in r:
            print(f"{r['num_envs']:>9}  skipped: {r['skipped']}")
            continue
        print(f"{r['num_envs']:>9}{r['env_steps_per_s']:>13}{r['build_s']:>9}{r['cycle_max_delta_mean']:>9.3f}"
              f"{str(r['cycle_max_delta_range']):>18}{r['spill_envs']:>12}{str(r['envs_within_tolerance']) + '/' + str(r['num_envs']):>9}")
    evaluation = evaluation_check(args) if args.policy is not None else None
    if args.cpu_only:
        return
    save_result(RESULTS, dict(command=shlex.join(["python", "benchmarks/gpu_check.py", *sys.argv[1:]]), content=CONTENT, particles=args.particles, motion="scripted_stir_fry(n_cycles=4), cycles 2-4",
                              tolerance=args.tolerance, cpu=cpu, gpu=rows, evaluation=evaluation,
                              total_s=round(time.perf_counter() - start, 1)))


if __name__ == "__main__":
    main()
