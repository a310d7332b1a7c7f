"""Top-camera visual feedback: wok detection, content segmentation, hold-last on bad frames."""

import numpy as np
import pytest

from stirfry_policy.vision import DisplacementTracker, measure, overlay
from stirfry_tasks.motions import scripted_stir_fry


def synthetic_frame(size=96, content_offset=(0.0, 0.0), rim=(0.1, 0.75, 0.15), content_radius=0.35):
    """A drawn wok: grey table, green rim band, dark steel bowl, a light content disc (`content_radius` of the
    rim's)."""
    import cv2

    img = np.full((size, size, 3), 180, np.uint8)
    r = 0.25 * size
    centre = np.array([size / 2, size / 2])
    content = centre + np.array(content_offset) * r

    def disc(c, radius, colour):  # antialiased, at 1/16 px: the content moves continuously, not by whole pixels
        point = tuple(int(round(v)) for v in (np.asarray(c) - 0.5) * 16)  # OpenCV pixel centres are integers
        cv2.circle(img, point, int(round(radius * 16)), colour, -1, cv2.LINE_AA, shift=4)

    disc(centre, r * 1.1, tuple(int(255 * v) for v in rim))
    disc(centre, r, (60, 60, 66))
    disc(content, content_radius * r, (240, 235, 210))
    return img


@pytest.mark.parametrize("offset", [(0.0, 0.0), (0.3, 0.0), (0.0, -0.5)])
def test_measures_the_relative_displacement_of_a_drawn_wok(offset):
    m = measure(synthetic_frame(content_offset=offset))
    assert m is not None
    assert m.displacement == pytest.approx(np.hypot(*offset), abs=0.05)
    assert m.scale == 3 and overlay(synthetic_frame(), m).shape == (288, 288, 3)  # analysed at 3 x 96 px


@pytest.mark.parametrize("radius", [0.25, 0.35, 0.5])
def test_coverage_is_the_content_s_share_of_the_rim_s_interior(radius):
    """The portion cue: a disc `radius` of the rim's covers (radius / 0.97)^2 of the interior the pipeline reads
    (0.97 of the rim's radius), up to the disc's antialiased fringe: the radius it implies is within half a pixel
    (0.5 / 24 of the rim's radius at 96 px) of the drawn one, wherever the disc sits."""
    covered = [measure(synthetic_frame(content_offset=o, content_radius=radius)).coverage for o in ((0, 0), (0.3, -0.2))]
    assert np.sqrt(covered) * 0.97 == pytest.approx([radius] * 2, abs=0.5 / 24)
    assert covered[0] == pytest.approx(covered[1], abs=0.005)


@pytest.mark.parametrize("offset", [(0.0, 0.0), (0.0, -0.4), (0.2, 0.5)])
def test_measures_how_far_the_content_reaches_toward_the_front_and_back_rims(offset):
    """The front rim (the wok frame's +x) is up in the top camera's image; the drawn content disc's radius is 0.35
    of the rim's; content that does not reach past the centre on a side reaches 0 toward that rim."""
    m = measure(synthetic_frame(content_offset=offset))
    assert m.reach_front == pytest.approx(max(0.0, 0.35 - offset[1]), abs=0.04)
    assert m.reach_back == pytest.approx(max(0.0, 0.35 + offset[1]), abs=0.04)


def test_the_content_hidden_by_the_spatula_blade_is_filled():
    import cv2

    img = synthetic_frame(content_offset=(0.3, 0.0))
    c, r = 48, 24
    cv2.rectangle(img, (c + 6, c - 5), (c + 10, c + 5), (60, 60, 66), -1)  # a bowl-coloured blade in the pile
    m = measure(img)
    seen_centroid_x = np.nonzero(m.visible_mask)[1].mean()
    assert m.visible_mask.sum() < m.content_mask.sum() and not (m.visible_mask & ~m.content_mask).any()
    assert abs((seen_centroid_x - c) / r - 0.3) > 0.05  # the notch biases the visible part alone
    assert m.displacement == pytest.approx(0.3, abs=0.02)


def test_frame_without_the_green_rim_is_held_and_flagged():
    tracker = DisplacementTracker()
    value, flagged = tracker.update(synthetic_frame(content_offset=(0.3, 0)))
    assert not flagged and value == pytest.approx(0.3, abs=0.05)
    for bad in (synthetic_frame(rim=(0.8, 0.1, 0.1)), np.zeros((96, 96, 3), np.uint8)):
        held, flagged = tracker.update(bad)
        assert flagged and held == value
    assert tracker.flagged == 2
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        measure(np.zeros((96, 96)))


@pytest.mark.sim
@pytest.mark.parametrize("lighting", [0.0, 0.4])
def test_image_displacement_follows_the_simulator(make_env, lighting):
    env = make_env(content="sauce", top_camera_size=96, lighting_randomization=lighting)
    env.reset(seed=1)
    actions, *_ = scripted_stir_fry(n_cycles=2)
    pairs, reaches = [], []
    for t, a in enumerate(actions):
        *_, info = env.step(a)
        if t % 5 == 0:
            m = measure(env.unwrapped.top_image()[0].numpy())
            assert m is not None
            pairs.append((m.displacement, info["displacement"].item()))
            reaches.append((m.reach_front, info["content_reach_front"].item(), m.reach_back, info["content_reach_back"].item()))
    image, truth = np.array(pairs).T
    assert np.corrcoef(image, truth)[0, 1] > 0.85
    mae = np.abs(image - truth).mean()
    assert mae < 0.03, mae  # the goal; benchmarks/vision_accuracy.py: 0.024 for sauce
    # how far the content reaches toward either rim: the camera sees pieces' edges, the simulator their centres
    front, front_truth, back, back_truth = np.array(reaches).T
    for seen, truth in ((front, front_truth), (back, back_truth)):
        assert np.corrcoef(seen, truth)[0, 1] > 0.9 and np.abs(seen - truth).mean() < 0.045


@pytest.mark.sim
def test_the_low_polygon_meshes_draw_the_full_detail_image_within_tolerance_and_move_nothing(make_env):
    """stirfry_tasks.render_meshes: the decimated Panda meshes and area-matched icosahedron pieces against the full-detail scene,
    the same episode side by side. The physics is the same bit for bit; the images differ at the pieces' edges
    and in the arm links' shading, by at most these tolerances; the camera's measurements barely move."""
    from stirfry_tasks.render_meshes import full_detail

    with full_detail():  # each reset rebuilds the scene (a new content each episode): reset inside too
        full = make_env(content="rice", num_particles=300)
        full.reset(seed=2)
    low = make_env(content="rice", num_particles=300)
    low.reset(seed=2)
    actions, *_ = scripted_stir_fry(n_cycles=2)
    changed, mean_abs, deltas = [], [], []
    for t, a in enumerate(actions):
        steps = [env.step(a) for env in (full, low)]
        assert np.array_equal(steps[0][0].numpy(), steps[1][0].numpy())  # the state observations
        if t % 10 == 0:
            images = [env.unwrapped.top_image()[0].numpy().astype(int) for env in (full, low)]
            diff = np.abs(images[1] - images[0]).max(-1)
            changed.append((diff > 16).mean())
            mean_abs.append(diff.mean())
            measured = [measure(image.astype(np.uint8)) for image in images]
            deltas.append(measured[1].displacement - measured[0].displacement)
    assert max(changed) < 0.03, max(changed)  # pixels off by more than 16 of 255 in any channel, worst frame
    assert np.mean(mean_abs) < 2.0, np.mean(mean_abs)  # mean of the largest channel difference, of 255
    assert np.abs(deltas).max() < 0.015, deltas  # the camera's displacement (vision_accuracy's goal: MAE 0.03)


def scripted_frames(render_size: int | None = None) -> list[np.ndarray]:
    """The top camera's frames of ten scripted steps (vegetables, 60 pieces, seed 3), from the reset on; with a
    `render_size`, each followed by the human view's frame."""
    from stirfry_tasks.rollout import TaskRollout

    actions, *_ = scripted_stir_fry(n_cycles=1)
    with TaskRollout(content="vegetables", num_particles=60, camera_hz=10, render_size=render_size) as rollout:
        images = [rollout.reset(seed=3)[0].image]
        for a in actions[:10]:
            if render_size is not None:
                images.append(rollout.render())
            images.append(rollout.step(a)[0].image)
        if render_size is not None:
            images.append(rollout.render())
    return images


@pytest.mark.sim
def test_a_scene_built_after_the_last_is_closed_draws_what_a_fresh_renderer_draws(monkeypatch):
    """stirfry_tasks.render_meshes.keep_renderer: the renderer's shared resources outlive the scenes, so an episode
    whose env is built after the previous one was closed reuses them; its frames are those of a renderer made anew."""
    from stirfry_tasks import render_meshes

    monkeypatch.setattr(render_meshes, "RENDERER", "kept")  # whatever STIRFRY_RENDERER says
    first = scripted_frames()  # the renderer kept by this scene (or an earlier test's)
    kept = scripted_frames()   # built after `first`'s env was closed
    assert render_meshes._kept_render_systems  # a render system outlives both envs
    monkeypatch.setattr(render_meshes, "RENDERER", "per_scene")
    render_meshes._kept_render_systems.clear()  # so the last render system alive goes with `fresh`'s env
    fresh = scripted_frames()
    for a, b, c in zip(first, kept, fresh):
        assert np.array_equal(a, b) and np.array_equal(a, c)


FRAMES_DIGEST = """
import hashlib
from stirfry_tasks.motions import scripted_stir_fry
from stirfry_tasks.rollout import TaskRollout


def frames_digest():
    actions, *_ = scripted_stir_fry(n_cycles=1)
    digest = hashlib.sha256()
    with TaskRollout(content="vegetables", num_particles=60, camera_hz=10) as rollout:
        digest.update(rollout.reset(seed=3)[0].image.tobytes())
        for a in actions[:10]:
            digest.update(rollout.step(a)[0].image.tobytes())
    return digest.hexdigest()


if __name__ == "__main__":
    print(frames_digest())
"""


def frames_read(render_beside: bool, read: str) -> tuple[list[np.ndarray], np.ndarray]:
    """The top camera's new frames (vegetables, 60 pieces, seed 3, 30 scripted steps, then a reset and 5 more) and
    the tool poses, each frame read `"at_step"` (when its step returns), `"next_step"` (after the next step, as
    stirfry-data records), or `"after_render"` (after a human-view frame, and the last one after the reset)."""
    from stirfry_tasks.rollout import TaskRollout

    actions, *_ = scripted_stir_fry(n_cycles=1)
    frames, poses, unread = [], [], None
    with TaskRollout(content="vegetables", num_particles=60, camera_hz=10, render_beside=render_beside,
                     render_size=64 if read == "after_render" else None) as rollout:
        obs, _ = rollout.reset(seed=3)
        for t, a in enumerate([*actions[:30], None, *actions[:5]]):
            if a is None:
                obs, _ = rollout.reset(seed=3)  # with the last step's frame unread (after_render)
            else:
                obs, _ = rollout.step(a)
            poses.append(obs.tool_poses)
            if unread is not None:
                frames.append(unread.image)
                unread = None
            if obs.new_frame:
                if read == "at_step":
                    frames.append(obs.image)
                else:
                    unread = obs
                    if read == "after_render" and t < 29:
                        rollout.render()
        if unread is not None:
            frames.append(unread.image)
    return frames, np.array(poses)


@pytest.mark.sim
def test_a_frame_rendered_beside_its_step_is_the_frame_rendered_within_it_bit_for_bit():
    """TaskRollout starts the top camera's frame after its step and reads it back on first use (`render_beside`),
    so it renders beside the caller's work until then: read when its step returns, after the next step, after a
    human-view frame or after a reset, it is the frame rendered and read back within its step, and the arms move
    the same."""
    within, poses = frames_read(render_beside=False, read="at_step")
    assert len(within) == 8  # 6 frames of the episode, the second reset's and 1 after it
    for read in ("at_step", "next_step", "after_render"):
        frames, beside_poses = frames_read(render_beside=True, read=read)
        assert len(frames) == len(within), read
        for a, b in zip(frames, within):
            assert np.array_equal(a, b), read
        assert np.array_equal(beside_poses, poses), read


@pytest.mark.sim
def test_lavapipe_draws_the_same_frames_in_the_calling_thread_as_with_its_rasteriser_threads():
    """stirfry_tasks.render_meshes draws in the calling thread (`LP_NUM_THREADS=0` unless the user set it), for
    speed; the frames are those of Mesa's default, one rasteriser thread per core, bit for bit. Mesa reads the
    setting once a process: this process draws with its own, a child process with the other."""
    import os
    import subprocess
    import sys

    from stirfry_tasks import render_meshes

    ours = os.environ["LP_NUM_THREADS"]
    assert ours == render_meshes.RASTERISER_THREADS  # the setting this process draws with
    namespace = {"__name__": "frames"}
    exec(FRAMES_DIGEST, namespace)
    other = "2" if ours == "0" else "0"
    child = subprocess.run([sys.executable, "-c", FRAMES_DIGEST], check=True, capture_output=True, text=True,
                           env={**os.environ, "LP_NUM_THREADS": other}).stdout.split()[-1]
    assert namespace["frames_digest"]() == child


@pytest.mark.sim
def test_the_zero_brdf_table_draws_the_frames_sapiens_own_table_draws_bit_for_bit(monkeypatch):
    """Without an environment map SAPIEN's image-based light is zero whatever its BRDF table holds, so the suite
    gives its cameras a zero table instead of letting SAPIEN integrate one (render_meshes.skip_brdf_table): the top
    camera's and the human view's frames are those of SAPIEN's own table."""
    from stirfry_tasks import render_meshes

    monkeypatch.setattr(render_meshes, "BRDF_LUT", "skipped")
    skipped = scripted_frames(render_size=96)
    assert render_meshes._zero_brdf_table is not None  # the cameras were given it
    monkeypatch.setattr(render_meshes, "BRDF_LUT", "sapien")
    own = scripted_frames(render_size=96)
    assert len(skipped) == len(own) == 22
    for a, b in zip(skipped, own):
        assert np.array_equal(a, b)
