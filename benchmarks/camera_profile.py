"""Where one 96² top-camera frame's time goes on the CPU renderer (SAPIEN on lavapipe), and what the low-polygon
visual meshes (`stirfry_tasks.render_meshes`) and the culls of `WokScene.top_image` save, in the same process in
alternating rounds.

Per particle count (StirFry-v1, rice, along the scripted motion), five scenes of the same episode are built side
by side: every part at full detail (the Panda's meshes, SAPIEN's 960-triangle sphere), the decimated arms alone,
the low-polygon pieces alone (area-matched icosahedra), both (now), and the last round's meshes (the decimated
arms, the pieces as 80-triangle icospheres inscribed in the sphere). Each path is the median over `--rounds`
rounds of `--frames` frames, each frame timed right after a control step of its scene (the scene moved, as in a rollout; a renderer
redraws a scene that did not move for less):
  full detail    ManiSkill's sensor path (`_get_obs_sensor_data`, colour and depth read); the previous
                 `top_image` (the arm links out of view hidden, colour read); `top_image` (the ground, which
                 the table hides, hidden too)
  before         `top_image` of the last round's meshes (80-triangle inscribed icospheres)
  ablations      `top_image` with the decimated arms alone, with the low-polygon pieces alone
  baseline       `top_image` with the arm links' cull tested link by link in a Python loop (before they were
                 tested in one array operation), and those tests alone
  now            `top_image`; and, to trace what is left, the same with the pieces hidden, with every arm link
                 hidden, with every body hidden (the frame's fixed cost), the render-scene update and the culls'
                 tests
The renderer draws when the picture is read (`capture()` only submits), so each path is timed whole. The
triangles each group of bodies gives the rasteriser are counted, `top_image` is compared bit for bit with the
sensor path of its own scene, and the low-polygon images (now and before) with the full-detail ones over the motion:
the pixels that differ, and the camera's displacement (`stirfry_policy.vision.measure`) each image gives.

Every path above draws as the suite does, in the calling thread (`LP_NUM_THREADS=0`, `render_meshes`). Mesa reads
that once a process, so the last part compares it with Mesa's default (one rasteriser thread per core) in child
processes, alternating over `--thread-rounds`: each builds the scene of now at 300 particles and times `top_image`
over the same frames, and hashes them, so the two are also checked to draw the same images bit for bit.

Writes benchmarks/results/camera_profile.json.
Usage: python benchmarks/camera_profile.py [--rounds 10] [--thread-rounds 6]
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import sapien
from bench_common import save_result

import stirfry_tasks  # noqa: F401  registers the suite
from stirfry_policy.vision import measure
from stirfry_tasks.motions import scripted_stir_fry
from stirfry_tasks.envs.wok_scene import BOX_CORNERS
from stirfry_tasks.render_meshes import ARM_FACES_KEPT, PIECE_SPHERE_SUBDIVISIONS, detail, full_detail

RESULTS = Path(__file__).parent / "results" / "camera_profile.json"
GOAL_MS = 10.0  # issue 35: a 96² frame at 300 particles on the CPU renderer
SCENES = dict(full=full_detail, decimated_arms=lambda: detail(piece_subdivisions=None),  # what each scene is built inside
              low_polygon_pieces=lambda: detail(full_arms=True), now=contextlib.nullcontext,
              inscribed_icospheres=lambda: detail(piece_subdivisions=1, piece_area_matched=False))


def triangles(body) -> int:
    return sum(part.get_triangles().shape[0] for shape in body.render_shapes for part in getattr(shape, "parts", []))


def build(scene: str, particles: int):
    with SCENES[scene]():  # each reset rebuilds the scene: reset inside
        env = gym.make("StirFry-v1", obs_mode="state", render_backend="cpu", content="rice", num_particles=particles)
        env.reset(seed=0)
    return env


def hiding(task, bodies_of):
    """A frame (update, capture, colour read) with `bodies_of(task)` hidden while it renders."""
    camera = task.scene.sensors["top"]

    def run():
        hidden = bodies_of(task)
        for body in hidden:
            body.visibility = 0.0
        task.scene.update_render(update_sensors=True, update_human_render_cameras=False)
        camera.capture()
        camera.get_obs(rgb=True, depth=False, position=False, segmentation=False)
        for body in hidden:
            body.visibility = 1.0
    return run


def links_out_of_view_one_by_one(task) -> list:
    """`WokScene.arm_links_out_of_view` as it was before it tested the links in one array operation (the
    baseline): the same test, a Python loop over the link bodies."""
    extrinsic, k = task.top_camera_matrices()
    size, near, out = task.top_camera_size, task.scene.sensors["top"].config.near, []
    for body in task.arm_render_bodies:
        points = body.get_global_aabb_fast()[BOX_CORNERS, [0, 1, 2]]
        x, y, z = extrinsic[:, :3] @ points.T + extrinsic[:, 3:]
        u, v = k[0, 0] * x + k[0, 2] * z, k[1, 1] * y + k[1, 2] * z
        if (np.all(u < -z) or np.all(u > (size + 1) * z) or np.all(v < -z) or np.all(v > (size + 1) * z)
                or np.all(z < near)):
            out.append(body)
    return out


def piece_bodies(task) -> list:
    return [a._objs[0].find_component_by_type(sapien.render.RenderBodyComponent) for a in task.particles.actors]


def all_bodies(task) -> list:
    return list(task.scene.sub_scenes[0].render_system.render_bodies)


def profile(particles: int, rounds: int, frames: int) -> dict:
    envs = {name: build(name, particles) for name in SCENES}
    tasks = {name: env.unwrapped for name, env in envs.items()}
    actions, _, _ = scripted_stir_fry(n_cycles=2)
    full, now = tasks["full"], tasks["now"]
    same, same_culls, compared = True, True, {"now": [], "inscribed_icospheres": []}  # per frame: (pixels off > 16, mean diff, δ diff)
    for t, action in enumerate(actions):  # the images over the whole motion
        for env in envs.values():
            env.step(action)
        if t % 10 == 0:
            reference = full.top_image()[0].cpu().numpy()
            reference_displacement = measure(reference).displacement
            images = {name: tasks[name].top_image()[0].cpu().numpy() for name in compared}
            same &= bool(np.array_equal(images["now"], now._get_obs_sensor_data()["top"]["rgb"][0].cpu().numpy()))
            same_culls &= list(map(id, now.arm_links_out_of_view())) == list(map(id, links_out_of_view_one_by_one(now)))
            for name, frames_of in compared.items():
                low = images[name]
                diff = np.abs(low.astype(int) - reference.astype(int)).max(-1)
                frames_of.append(((diff > 16).mean(), diff.mean(),
                                  measure(low).displacement - reference_displacement))
    parts = dict(
        maniskill_sensor_path=("full", lambda: full._get_obs_sensor_data()["top"]["rgb"]),
        full_detail_arm_links_culled=("full", hiding(full, lambda task: task.arm_links_out_of_view())),
        full_detail_top_image=("full", full.top_image),
        decimated_arms_top_image=("decimated_arms", tasks["decimated_arms"].top_image),
        low_polygon_pieces_top_image=("low_polygon_pieces", tasks["low_polygon_pieces"].top_image),
        inscribed_icospheres_top_image=("inscribed_icospheres", tasks["inscribed_icospheres"].top_image),
        top_image=("now", now.top_image),
        top_image_link_by_link_culls=("now", hiding(now, lambda task: links_out_of_view_one_by_one(task)
                                                    + task.bodies_under_the_table())),
        pieces_hidden=("now", hiding(now, lambda task: task.arm_links_out_of_view() + task.bodies_under_the_table()
                                     + piece_bodies(task))),
        arm_links_hidden=("now", hiding(now, lambda task: task.arm_render_bodies + task.bodies_under_the_table())),
        nothing_drawn=("now", hiding(now, all_bodies)),
        update_render=("now", lambda: now.scene.update_render(update_sensors=True, update_human_render_cameras=False)),
        cull_tests=("now", lambda: (now.arm_links_out_of_view(), now.bodies_under_the_table())),
        cull_tests_link_by_link=("now", lambda: (links_out_of_view_one_by_one(now), now.bodies_under_the_table())),
    )
    times = {k: [] for k in parts}
    steps = dict.fromkeys(SCENES, 0)
    for r in range(rounds):
        for name in (list(parts) if r % 2 == 0 else list(parts)[::-1]):  # alternating order
            scene, run = parts[name]
            total = 0.0
            for _ in range(frames):
                envs[scene].step(actions[steps[scene] % len(actions)])
                steps[scene] += 1
                start = time.perf_counter()
                run()
                total += time.perf_counter() - start
            times[name].append(total / frames * 1000)
    drawn = {}
    for name, task in tasks.items():
        culled = set(map(id, task.arm_links_out_of_view() + task.bodies_under_the_table()))
        arms = [b for b in task.arm_render_bodies if id(b) not in culled]
        pieces = piece_bodies(task)
        rest = [b for b in all_bodies(task) if id(b) not in culled and b not in task.arm_render_bodies and b not in pieces]
        drawn[name] = dict(arm_links=sum(map(triangles, arms)), pieces=sum(map(triangles, pieces)),
                           the_rest=sum(map(triangles, rest)), arm_links_drawn=len(arms), bodies_drawn=len(arms) + len(pieces) + len(rest))
    for env in envs.values():
        env.close()
    return dict(particles=particles, ms_per_frame={k: round(statistics.median(v), 2) for k, v in times.items()},
                triangles_drawn_by_top_image=drawn, top_image_is_the_sensor_image=same,
                culls_are_the_link_by_link_tests=same_culls,
                against_full_detail={name: against(frames_of) for name, frames_of in compared.items()})


def against(frames: list[tuple]) -> dict:
    """The low-polygon images against the full-detail ones, over the motion's compared frames."""
    changed, mean_abs, delta = (np.array(column, dtype=float) for column in zip(*frames))
    return dict(worst_frame_share_of_pixels_off_by_more_than_16=round(float(changed.max()), 4),
                mean_share_of_pixels_off_by_more_than_16=round(float(changed.mean()), 4),
                mean_abs_difference=round(float(mean_abs.mean()), 3),
                largest_displacement_difference=round(float(np.abs(delta).max()), 4),
                mean_displacement_difference=round(float(delta.mean()), 4))


THREADS_PARTICLES, THREADS_FRAMES = 300, 60
IN_THE_CALLING_THREAD, MESAS_DEFAULT = "in the calling thread (LP_NUM_THREADS=0, the suite's)", "Mesa's default"


def threaded_frames(particles: int, frames: int) -> dict:
    """(child process) `top_image` of the scene of now: milliseconds a frame, each after a control step, and a
    digest of the frames."""
    env = build("now", particles)
    task, (actions, _, _) = env.unwrapped, scripted_stir_fry(n_cycles=2)
    task.top_image()  # the renderer's first frame builds its pipelines
    digest, times = hashlib.sha256(), []
    for t in range(frames):
        env.step(actions[t % len(actions)])
        start = time.perf_counter()
        image = task.top_image()
        times.append(time.perf_counter() - start)
        digest.update(image.cpu().numpy().tobytes())
    env.close()
    return dict(ms_per_frame=1000 * statistics.median(times), digest=digest.hexdigest())


def rasteriser_threads(rounds: int) -> dict:
    """`top_image` drawn in the calling thread and with Mesa's default threads, in child processes, alternating."""
    cores = len(os.sched_getaffinity(0))
    default = f"{MESAS_DEFAULT}, one rasteriser thread per core (LP_NUM_THREADS={cores})"
    settings = {IN_THE_CALLING_THREAD: "0", default: str(cores)}
    times, digests = {k: [] for k in settings}, set()
    for r in range(rounds):
        for label in (list(settings) if r % 2 == 0 else list(settings)[::-1]):
            out = subprocess.run([sys.executable, __file__, "--child-frames", str(THREADS_FRAMES)], check=True,
                                 capture_output=True, text=True, env={**os.environ, "LP_NUM_THREADS": settings[label]})
            child = json.loads(out.stdout.strip().splitlines()[-1])
            times[label].append(child["ms_per_frame"])
            digests.add(child["digest"])
    ms = {k: round(statistics.median(v), 2) for k, v in times.items()}
    return dict(particles=THREADS_PARTICLES, frames_per_process=THREADS_FRAMES, processes_per_setting=rounds,
                ms_per_frame=ms, speedup=round(ms[default] / ms[IN_THE_CALLING_THREAD], 2),
                same_images=len(digests) == 1)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=10)
    parser.add_argument("--frames", type=int, default=10)
    parser.add_argument("--particles", type=int, nargs="+", default=[50, 300])
    parser.add_argument("--thread-rounds", type=int, default=6, help="child processes per rasteriser setting")
    parser.add_argument("--child-frames", type=int, help=argparse.SUPPRESS)  # one child of rasteriser_threads
    args = parser.parse_args()
    if args.child_frames:
        print(json.dumps(threaded_frames(THREADS_PARTICLES, args.child_frames)))
        return 0
    rows = [profile(n, args.rounds, args.frames) for n in args.particles]
    threads = rasteriser_threads(args.thread_rounds)
    save_result(RESULTS, dict(rows=rows, rasteriser_threads=threads, rounds=args.rounds, frames_per_round=args.frames, image_size=96,
                              goal_ms_at_300_particles=GOAL_MS, renderer="SAPIEN CPU (lavapipe)",
                              arm_faces_kept=ARM_FACES_KEPT, piece_sphere_subdivisions=PIECE_SPHERE_SUBDIVISIONS,
                              machine=f"{platform.machine()}, {len(os.sched_getaffinity(0))} cores",
                              sapien=sapien.__version__))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
