"""Where one 96² top-camera frame's time goes on the CPU renderer (SAPIEN on lavapipe), and what
`WokScene.top_image` saves against ManiSkill's own sensor path, in the same process in alternating rounds.

Per particle count (StirFry-v1, rice, along the scripted motion), the median over `--rounds` rounds of
`--frames` frames, each timed right after a control step (the scene moved, as in a rollout; a renderer redraws
a scene that did not move for less), of:
  maniskill_sensor_path   `_get_obs_sensor_data()["top"]["rgb"]` (update, capture, read back colour and depth)
  top_image               `top_image()` (the arm links out of view hidden while it renders, colour only)
and the two changes apart (every body drawn, colour only; the out-of-view links culled, colour and depth
read), the render-scene update and the out-of-view test. The renderer draws when the picture is read
(`capture()` only submits), so each path is timed whole. The triangles each group of
bodies gives the rasteriser are counted, and the two paths' images compared bit for bit over the motion.

Writes benchmarks/results/camera_profile.json.   Usage: python benchmarks/camera_profile.py [--rounds 5]
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import sapien
from bench_common import save_result

import stirfry_tasks  # noqa: F401  registers the suite
from stirfry_tasks.motions import scripted_stir_fry

RESULTS = Path(__file__).parent / "results" / "camera_profile.json"
GOAL_MS = 10.0  # issue 35: a 96² frame at 300 particles on the CPU renderer


def triangles(body) -> int:
    return sum(part.get_triangles().shape[0] for shape in body.render_shapes for part in getattr(shape, "parts", []))


def profile(particles: int, rounds: int, frames: int) -> dict:
    """One row: every path and part timed right after a control step (the scene moved, as in a rollout)."""
    env = gym.make("StirFry-v1", obs_mode="state", render_backend="cpu", content="rice", num_particles=particles)
    env.reset(seed=0)
    task = env.unwrapped
    actions, _, _ = scripted_stir_fry(n_cycles=2)
    same = True
    for t, action in enumerate(actions):  # the two paths' images over the whole motion
        env.step(action)
        if t % 10 == 0:
            same &= bool(np.array_equal(task.top_image().cpu().numpy(),
                                        task._get_obs_sensor_data()["top"]["rgb"].cpu().numpy()))
    camera = task.scene.sensors["top"]

    def update():
        task.scene.update_render(update_sensors=True, update_human_render_cameras=False)

    def frame(hide: bool, depth: bool):
        def run():  # the renderer draws when the picture is read: capture() only submits
            hidden = task.arm_links_out_of_view() if hide else []
            for body in hidden:
                body.visibility = 0.0
            update()
            camera.capture()
            camera.get_obs(rgb=True, depth=depth, position=False, segmentation=False)
            for body in hidden:
                body.visibility = 1.0
        return run

    parts = dict(
        maniskill_sensor_path=lambda: task._get_obs_sensor_data()["top"]["rgb"],
        every_body_colour_only=frame(hide=False, depth=False),
        out_of_view_culled_colour_and_depth=frame(hide=True, depth=True),
        top_image=task.top_image,
        update_render=update,
        cull_test=task.arm_links_out_of_view,
    )
    times = {k: [] for k in parts}
    step = 0
    for r in range(rounds):
        for name in (list(parts) if r % 2 == 0 else list(parts)[::-1]):  # alternating order
            total = 0.0
            for _ in range(frames):
                env.step(actions[step % len(actions)])
                step += 1
                start = time.perf_counter()
                parts[name]()
                total += time.perf_counter() - start
            times[name].append(total / frames * 1000)
    hidden = task.arm_links_out_of_view()
    arm_bodies = task.arm_render_bodies
    others = sum(triangles(b) for b in task.scene.sub_scenes[0].render_system.render_bodies) - sum(triangles(b) for b in arm_bodies)
    env.close()
    return dict(particles=particles, ms_per_frame={k: round(statistics.median(v), 2) for k, v in times.items()},
                triangles=dict(arm_links=sum(triangles(b) for b in arm_bodies),
                               arm_links_out_of_view=sum(triangles(b) for b in hidden), table_ground_particles=others),
                arm_links_out_of_view=len(hidden), arm_links=len(arm_bodies), images_bit_identical=same)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--frames", type=int, default=10)
    parser.add_argument("--particles", type=int, nargs="+", default=[50, 300])
    args = parser.parse_args()
    rows = [profile(n, args.rounds, args.frames) for n in args.particles]
    save_result(RESULTS, dict(rows=rows, rounds=args.rounds, frames_per_round=args.frames, image_size=96,
                              goal_ms_at_300_particles=GOAL_MS, renderer="SAPIEN CPU (lavapipe)",
                              machine=f"{platform.machine()}, {len(__import__('os').sched_getaffinity(0))} cores",
                              sapien=sapien.__version__))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
