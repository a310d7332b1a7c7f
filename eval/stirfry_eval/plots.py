"""Figures and videos of the evaluation and the demo: per-cycle maxima per method, the closed loop's
overlays over its displacement curves (like the paper's Fig. 8), displacement curves, mp4 videos."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from stirfry_tasks.spec import CAMERA_HZ, CONTROL_FREQ

from .running import EpisodeRun

COLOURS = dict(rice="tab:olive", vegetables="tab:orange", sauce="tab:brown")


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_video(frames: list[np.ndarray], path: Path, fps: int) -> None:
    import imageio.v3 as iio

    path.parent.mkdir(parents=True, exist_ok=True)
    iio.imwrite(path, np.stack(frames), fps=fps, codec="libx264")


def plot_cycles(rows: dict[str, list[dict]], target: float, tol: float, path: Path) -> None:
    """Per-cycle maximum displacement of every episode, one panel per method, coloured by material."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(rows), figsize=(4 * len(rows), 3.2), sharey=True, squeeze=False)
    for ax, (method, episodes) in zip(axes[0], rows.items()):
        ax.axhspan(target - tol, target + tol, color="g", alpha=0.15, label="target ± tolerance")
        for r in episodes:
            ax.plot(np.arange(1, len(r["cycle_maxima"]) + 1), r["cycle_maxima"], color=COLOURS[r["content"]], alpha=0.6, lw=1)
        ax.set(title=method, xlabel="cycle")
    axes[0, 0].set_ylabel("per-cycle max $\\delta$")
    for kind, c in COLOURS.items():
        axes[0, -1].plot([], [], color=c, label=kind)
    axes[0, -1].legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_feedback(ep: EpisodeRun, target_camera: float, path: Path) -> None:
    """Segmentation overlays across the episode over the displacement curves (the paper's Fig. 8)."""
    plt = _pyplot()
    s = ep.series
    picks = np.linspace(0, len(ep.overlays) - 1, 8).astype(int)
    fig = plt.figure(figsize=(12, 5))
    for i, k in enumerate(picks):
        ax = fig.add_subplot(2, 8, i + 1)
        ax.imshow(ep.overlays[k])
        ax.set_title(f"{k / CAMERA_HZ:.1f} s", fontsize=8)
        ax.axis("off")
    ax = fig.add_subplot(2, 1, 2)
    t = np.arange(len(s["displacement"])) / CONTROL_FREQ
    ax.plot(t, s["displacement"], lw=1, label="simulator $\\delta$")
    ax.plot(np.arange(len(s["vision"])) / CAMERA_HZ, s["vision"], ".", ms=3, label=f"camera $\\delta$ ({CAMERA_HZ} Hz)")
    ax.axhline(target_camera, color="k", ls="--", lw=1, label="target (camera, from the demonstrations)")
    if ep.rounds and ep.rounds[0].target is not None:  # the controller's aim: the target less the target margin
        ax.axhline(ep.rounds[0].target, color="k", ls=":", lw=1, label="aim of the closed loop")
    for r in ep.rounds:
        if r.changed:
            ax.axvline(r.step / CONTROL_FREQ, color="r", lw=0.8, alpha=0.6)
    ax.set(xlabel="time [s] (red: push adjusted)", ylabel="$\\delta$", ylim=(0, 1))
    ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_displacement(curves: dict[str, np.ndarray], path: Path, target: float | None = None) -> None:
    """Displacement over time, one curve per name ((T,) series at the control rate)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 3.2))
    for name, displacement in curves.items():
        ax.plot(np.arange(len(displacement)) / CONTROL_FREQ, displacement, label=name)
    if target is not None:
        ax.axhline(target, color="k", ls="--", lw=1, label="target")
    ax.set(xlabel="time [s]", ylabel="relative displacement $\\delta$", ylim=(0, 1))
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
