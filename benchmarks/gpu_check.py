"""StirFry-v1 on ManiSkill's GPU simulation (physx_cuda): throughput, and the physics against the CPU run.

For `--num-envs` 16 / 256 / 1024 parallel envs, every env runs the scripted stir-fry motion (4 cycles, demo
speed); the table gives env steps per second (control steps x envs), each env's mean cycle maximum of delta
over cycles 2-4 and its spill. The reference is the CPU simulation of the same motion over `--cpu-seeds`
seeds of the same content: a GPU env passes when its mean cycle maximum lies within the CPU seeds' range
widened by `--tolerance` and it spilled nothing. GPU and CPU PhysX differ in solver details, and the GPU
envs of one run share one content draw, so the check is against the CPU seeds' spread, not seed for seed.

The CPU settles the content for `settle_steps` physics steps at reset; the GPU env does not, so the GPU run
holds the first pose for as long before the motion starts. Sizes that would not finish within `--budget-s`
are reported as skipped. Writes benchmarks/results/gpu_check.json (not with --cpu-only).

Usage: python benchmarks/gpu_check.py [--num-envs 16 256 1024] [--cpu-only]
"""

from __future__ import annotations

import argparse
import inspect
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from bench_common import save_result

import stirfry_tasks  # noqa: F401  registers StirFry-v1
from stirfry_tasks.motions import scripted_stir_fry
from stirfry_tasks.rollout import TaskRollout
from stirfry_tasks.spec import CONTROL_FREQ, SIM_FREQ

RESULTS = Path(__file__).parent / "results" / "gpu_check.json"
CONTENT = "rice"
SETTLE_STEPS = inspect.signature(stirfry_tasks.WokSceneEnv.__init__).parameters["settle_steps"].default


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


def gpu_run(actions: np.ndarray, num_envs: int, particles: int, settle_steps: int) -> dict:
    build = time.perf_counter()
    env = gym.make("StirFry-v1", num_envs=num_envs, sim_backend="physx_cuda", obs_mode="state",
                   content=CONTENT, num_particles=particles, max_episode_steps=len(actions) + settle_steps + 10)
    env.reset(seed=list(range(num_envs)))
    build_s = time.perf_counter() - build
    hold = np.repeat(actions[:1], settle_steps // (SIM_FREQ // CONTROL_FREQ), axis=0)
    batch = torch.as_tensor(np.concatenate([hold, actions]), dtype=torch.float32, device="cuda")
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num-envs", type=int, nargs="+", default=[16, 256, 1024])
    parser.add_argument("--particles", type=int, default=200, help="per env (the task's default)")
    parser.add_argument("--cpu-seeds", type=int, default=4)
    parser.add_argument("--tolerance", type=float, default=0.05, help="on the mean cycle maximum of delta")
    parser.add_argument("--budget-s", type=float, default=270.0, help="skip sizes that would run past this")
    parser.add_argument("--cpu-only", action="store_true", help="the CPU reference alone (no GPU needed)")
    args = parser.parse_args()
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
            r = gpu_run(actions, n, args.particles, SETTLE_STEPS)
            last_s = time.perf_counter() - t
            means, spills = r.pop("means"), r.pop("spills")
            ok = (means >= lo) & (means <= hi) & (spills == 0)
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
    if args.cpu_only:
        return
    save_result(RESULTS, dict(content=CONTENT, particles=args.particles, motion="scripted_stir_fry(n_cycles=4), cycles 2-4",
                              tolerance=args.tolerance, cpu=cpu, gpu=rows, total_s=round(time.perf_counter() - start, 1)))


if __name__ == "__main__":
    main()
