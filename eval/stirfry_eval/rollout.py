"""Run an action sequence in StirFry-v1 and keep what a researcher looks at: frames, delta curve, metrics."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import gymnasium as gym
import numpy as np
from tqdm import tqdm

import stirfry_tasks  # noqa: F401  registers StirFry-v1


@dataclass
class Rollout:
    displacement: list[float] = field(default_factory=list)
    reach: list[float] = field(default_factory=list)  # the outermost particle's radial distance / rim radius
    spill: list[int] = field(default_factory=list)
    force: list[float] = field(default_factory=list)
    cycle: list[int] = field(default_factory=list)
    frames: list[np.ndarray] = field(default_factory=list)
    cycle_maxima: list[float] = field(default_factory=list)
    success: bool = False

    def metrics(self) -> dict:
        return dict(
            steps=len(self.displacement),
            completed_cycles=len(self.cycle_maxima),
            cycle_max_displacement=[round(x, 4) for x in self.cycle_maxima],
            max_displacement=round(max(self.displacement), 4),
            spilled_particles=int(self.spill[-1]),
            max_spatula_wok_force_N=round(max(self.force), 2),
            success=bool(self.success),
        )


def run(actions: np.ndarray, seed: int = 0, render: bool = False, progress: str | None = None, **env_kwargs) -> Rollout:
    env_kwargs.setdefault("render_backend", "cpu")
    env_kwargs.setdefault("obs_mode", "state")
    if render:
        env_kwargs.setdefault("render_mode", "rgb_array")
        env_kwargs.setdefault("human_render_camera_configs", dict(width=320, height=320))
    env = gym.make("StirFry-v1", max_episode_steps=len(actions) + 1, **env_kwargs)
    out = Rollout()
    try:
        env.reset(seed=seed)
        for a in tqdm(actions, desc=progress, disable=progress is None, leave=False):
            *_, info = env.step(a)
            out.displacement.append(info["displacement"].item())
            out.reach.append(info["content_reach"].item())
            out.spill.append(int(info["spill_count"].item()))
            out.force.append(info["spatula_wok_force"].item())
            out.cycle.append(int(info["cycle"].item()))
            out.success |= bool(info["success"].item())
            if render:
                out.frames.append(env.render()[0].cpu().numpy())
        done = int(max(out.cycle[-1] - 1, 0))
        out.cycle_maxima = env.unwrapped.completed_cycle_maxima()[0, :done].tolist()
    finally:
        env.close()
    return out


def save_video(frames: list[np.ndarray], path: Path, fps: int) -> None:
    import imageio.v3 as iio

    path.parent.mkdir(parents=True, exist_ok=True)
    iio.imwrite(path, np.stack(frames), fps=fps, codec="libx264")


def save_json(obj, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj, indent=2) + "\n")


def plot_displacement(curves: dict[str, Rollout], path: Path, dt: float, target: float | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 3.2))
    for name, r in curves.items():
        ax.plot(np.arange(len(r.displacement)) * dt, r.displacement, label=name)
    if target is not None:
        ax.axhline(target, color="k", ls="--", lw=1, label="target")
    ax.set(xlabel="time [s]", ylabel="relative displacement $\\delta$", ylim=(0, 1))
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
