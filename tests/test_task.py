"""StirFry-v1 behaviour: API conformance, determinism, and the physics the rest of the suite relies on."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from mani_skill.utils.wrappers.gymnasium import CPUGymWrapper

from stirfry_tasks.agents import WOK
from stirfry_tasks.spec import CAMERA_SIZE, CONTROL_FREQ, EPISODE_LENGTH
from stirfry_tasks.motions import DEMO_TEMPO_RANGE, press_into_bowl, rest_poses, scripted_stir_fry

from conftest import requires_cuda

pytestmark = pytest.mark.sim


def run_actions(env, actions):
    infos = []
    for a in actions:
        *_, info = env.step(a)
        infos.append({k: v.clone() if torch.is_tensor(v) else v for k, v in info.items()})
    return infos


def test_gymnasium_env_checker_passes_through_cpu_gym_wrapper(make_env):
    env = CPUGymWrapper(make_env(num_particles=50))
    check_env(env, skip_render_check=True, skip_close_check=True)  # ManiSkill's TimeLimit can't be re-made
    obs, _ = env.reset(seed=0)
    assert isinstance(obs, np.ndarray) and obs.shape == env.observation_space.shape
    assert env.action_space.shape == (12,)


def test_a_parked_spatula_leaves_the_wok_without_touching_it_and_stays_out_of_its_way(make_env):
    from stirfry_tasks.motions import park_spatula

    actions, _, _ = scripted_stir_fry(n_cycles=2)
    actions[:, 6:] = park_spatula(len(actions), 1 / CONTROL_FREQ)
    env = make_env(num_particles=20)
    env.reset(seed=0)
    for t, a in enumerate(actions):
        *_, info = env.step(a)
        assert info["spatula_wok_force"].item() == 0.0 and not info["ik_failed"].item()
        if t >= 50:  # parked: beside the rim and above it, wherever the wok is
            blade, wok = info["tool_poses"][0, 6:9].numpy(), info["tool_poses"][0, :3].numpy()
            assert np.linalg.norm(blade[:2] - wok[:2]) > 0.16 + 0.05 and blade[2] > wok[2] + 0.05


@pytest.mark.parametrize("argument, message", [
    (dict(top_camera_size=-5), "top_camera_size=-5 must be an integer number of pixels in 16..1024"),
    (dict(top_camera_size=96.5), "top_camera_size=96.5 must be an integer"),
    (dict(target_displacement=0), "target_displacement=0 must be in \\(0, 1\\]"),
    (dict(displacement_tolerance=-0.1), "displacement_tolerance=-0.1 must be in \\(0, 1\\]"),
    (dict(success_cycles=0), "success_cycles=0 must be an integer in 1..64"),
    (dict(robot_init_qpos_noise=-1.0), "robot_init_qpos_noise=-1.0 must be in \\[0, 0.5\\]"),
    (dict(content="soup"), "content='soup': choose one of"),
])
def test_bad_constructor_arguments_get_one_clear_error(argument, message):
    with pytest.raises(ValueError, match=message):
        gym.make("StirFry-v1", render_backend="cpu", obs_mode="state", **argument)


def test_max_episode_steps_truncates(make_env):
    env = make_env(num_particles=20, max_episode_steps=3)
    env.reset(seed=0)
    rest = np.concatenate(rest_poses())
    truncated = [bool(env.step(rest)[3]) for _ in range(3)]
    assert truncated == [False, False, True]
    assert gym.spec("StirFry-v1").max_episode_steps == EPISODE_LENGTH  # the task file's episode length


def test_same_seed_same_first_50_observations_and_different_seeds_differ(make_env):
    actions, *_ = scripted_stir_fry(n_cycles=1)
    runs = []
    for seed in (7, 7, 8):
        env = make_env(num_particles=60)
        obs, _ = env.reset(seed=seed)
        seq = [obs]
        for a in actions[:49]:
            seq.append(env.step(a)[0])
        runs.append((torch.cat(seq).numpy(), env.unwrapped.content_params,
                     float(env.unwrapped.cohesion[0])))
    assert np.array_equal(runs[0][0], runs[1][0])
    assert runs[0][1] == runs[1][1]
    assert runs[0][1] != runs[2][1] and runs[0][2] != runs[2][2]


def test_nan_and_wrong_shape_actions_raise(make_env):
    env = make_env(num_particles=10)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.full(12, np.nan))
    with pytest.raises(ValueError, match="12-D"):
        env.step(np.zeros(7))


def test_actions_outside_the_space_are_clipped_and_unreachable_poses_are_reported(make_env):
    env = make_env(num_particles=20)
    env.reset(seed=0)
    rest = np.concatenate(rest_poses())
    info = env.step(rest)[-1]
    assert not info["ik_failed"].item() and not info["action_clipped"].item()
    before = info["tool_poses"][0].numpy()
    far = rest.copy()
    far[0] = 100.0  # 100 m ahead: outside the action space
    info = env.step(far)[-1]
    assert info["action_clipped"].item() and info["ik_failed"].item()  # clipped to x = 1 m, still out of reach
    np.testing.assert_allclose(info["tool_poses"][0].numpy()[6:], before[6:], atol=2e-3)  # the other arm holds
    unreachable = rest.copy()
    unreachable[[0, 2]] = 0.98, 0.9  # inside the space, beyond the arm
    info = env.step(unreachable)[-1]
    assert info["ik_failed"].item() and not info["action_clipped"].item()
    turned = rest.copy()
    turned[3] += 2 * np.pi  # the same pose, written with a wrapped angle
    info = env.step(turned)[-1]
    assert not info["ik_failed"].item() and not info["action_clipped"].item()
    env.reset(seed=1)
    assert not env.unwrapped.get_info()["ik_failed"].item()


def test_still_wok_for_two_seconds_keeps_content_in_place(make_env):
    env = make_env(content="vegetables")
    env.reset(seed=1)
    rest = np.concatenate(rest_poses())
    start = env.unwrapped.evaluate()["displacement"].item()
    infos = run_actions(env, [rest] * (2 * CONTROL_FREQ))
    assert max(i["spill_count"].item() for i in infos) == 0
    assert max(abs(i["displacement"].item() - start) for i in infos) <= 0.02


@pytest.mark.parametrize("content", ["rice", "vegetables", "sauce"])
def test_scripted_cycles_at_demo_speed_move_content_without_spill(make_env, content):
    env = make_env(content=content)
    env.reset(seed=2)
    actions, *_ = scripted_stir_fry(n_cycles=3)
    infos = run_actions(env, actions)
    maxima = env.unwrapped.completed_cycle_maxima()[0]
    assert infos[-1]["cycle"].item() == 3  # three pushes detected
    assert maxima.max().item() >= 0.3
    assert infos[-1]["spill_count"].item() == 0
    # the outermost particle is at least as far from the wok axis as the centroid, and never beyond the lip
    reach = np.array([i["content_reach"].item() for i in infos])
    assert (reach >= np.array([i["displacement"].item() for i in infos]) - 1e-6).all() and reach.max() < 1.1
    # along the push axis, front and back, no particle reaches farther than the outermost one does
    front, back = (np.array([i[f"content_reach_{side}"].item() for i in infos]) for side in ("front", "back"))
    assert (front <= reach + 1e-6).all() and (back <= reach + 1e-6).all() and (front >= 0).all() and (back >= 0).all()
    assert front.max() > back[0]  # the push carries the content toward the front rim


def test_no_tunnelling_at_one_and_a_half_times_the_fastest_demo(make_env):
    env = make_env(content="sauce", num_particles=300)
    env.reset(seed=3)
    u = env.unwrapped
    actions, *_ = scripted_stir_fry(n_cycles=3, speed=1.5 * DEMO_TEMPO_RANGE[1])
    from_centre = lambda local: (local - torch.tensor([0, 0, WOK.sphere_centre_z])).norm(dim=-1)  # noqa: E731
    deepest, lowest = 0.0, 1.0
    over_rim = torch.zeros(u.num_particles, dtype=torch.bool)  # left the bowl the legitimate way: spilled
    rest = np.concatenate(rest_poses())
    for a in [*actions, *[rest] * 25]:
        env.step(a)
        local = u.content_state()["local"][0]
        over_rim |= local[:, :2].norm(dim=-1) > WOK.rim_radius
        in_bowl = ~over_rim & (local[:, 2] < -WOK.wall)  # below the rim band, never went over the rim
        deepest = max(deepest, from_centre(local)[in_bowl].max().item())
        lowest = min(lowest, local[~over_rim, 2].min().item())
    # Beyond the wall's mid-surface PhysX would push a particle out on the wrong side: that is tunnelling.
    assert deepest < WOK.sphere_radius + WOK.wall / 2
    assert lowest > -WOK.depth  # nothing below the bowl's inner bottom
    settled = from_centre(local)[in_bowl]
    assert settled.max().item() < WOK.sphere_radius - u.content_params.radius / 2  # nothing stuck in the wall

def test_success_needs_target_cycles_and_no_spill(make_env):
    env = make_env(content="rice", success_cycles=2, displacement_tolerance=0.5)
    env.reset(seed=4, options=dict(target_displacement=0.3))
    actions, *_ = scripted_stir_fry(n_cycles=3)
    infos = run_actions(env, actions)
    success = [i["success"].item() for i in infos]
    cycles = [i["cycle"].item() for i in infos]
    first = success.index(True)
    assert cycles[first] == 3  # two completed cycles are needed: success comes when the third one starts
    env.reset(seed=4, options=dict(target_displacement=0.95))
    infos = run_actions(env, actions)
    assert not any(i["success"].item() for i in infos if i["cycle"].item() < 3)
    assert infos[-1]["target_displacement"].item() == pytest.approx(0.95)


def test_a_spilled_particle_is_counted_with_where_it_left_the_wok(make_env):
    env = make_env(num_particles=20)
    env.reset(seed=0)
    u = env.unwrapped
    rest = np.concatenate(rest_poses())
    env.step(rest)
    p = u.particles.positions_np().copy()
    p[0] = [0.50 - 0.25, 0.0, 0.16]  # behind the wok (wok frame -x), below the rim: over the back
    p[1] = [0.50, 0.25, 0.16]         # beside it, on the far side (+y)
    u.particles.set_positions(torch.as_tensor(p[None], dtype=torch.float32))
    *_, info = env.step(rest)
    assert info["spill_count"].item() == 2
    exits = u.spill_exits()[0].numpy()
    assert len(exits) == 2 and exits[0][0] < -0.2 and exits[1][1] > 0.2


def test_joint_position_control(make_env):
    env = make_env(num_particles=20, control_mode="pd_joint_pos")
    env.reset(seed=0)
    assert env.action_space.shape == (14,)
    q = torch.cat([a.robot.get_qpos()[0] for a in env.unwrapped.agent.agents]).numpy()
    q_target = q.copy()
    q_target[1] += 0.1
    for _ in range(25):
        env.step(q_target)
    assert abs(env.unwrapped.left_agent.robot.get_qpos()[0, 1].item() - q_target[1]) < 0.01


def test_pose_control_tracks_the_scripted_motion(make_env):
    """The stiff arms track the scripted motion, contact included (the compliant spatula yields instead:
    its free-space tracking is tested below)."""
    env = make_env(num_particles=50, control_mode="pd_ee_pose")
    env.reset(seed=0)
    actions, *_ = scripted_stir_fry(n_cycles=1)
    infos = run_actions(env, actions)
    achieved = np.stack([i["tool_poses"][0].numpy() for i in infos])
    err = np.abs(achieved[1:] - actions[:-1])  # one control step of transport delay
    assert err[:, [0, 1, 2, 6, 7, 8]].max() < 0.015  # m
    assert err[:, [3, 4, 5, 9, 10, 11]].max() < 0.06  # rad


def test_the_top_image_is_maniskills_sensor_image_bit_for_bit_with_the_arm_links_out_of_view_culled(make_env):
    from stirfry_tasks.motions import scripted_stir_fry

    env = make_env(num_particles=50)
    env.reset(seed=0)
    task = env.unwrapped
    actions, _, _ = scripted_stir_fry(n_cycles=1)
    culled = []
    for t, action in enumerate(actions):
        env.step(action)
        if t % 8 == 0:  # tolerance 0: the culled links add nothing to the image
            np.testing.assert_array_equal(task.top_image().numpy(), task._get_obs_sensor_data()["top"]["rgb"].numpy())
            culled.append(len(task.arm_links_out_of_view()))
    assert min(culled) >= 4 and max(culled) < len(task.arm_render_bodies)  # some links culled, never all
    assert all(body.visibility == 1.0 for body in task.arm_render_bodies)  # shown again for the other cameras


def test_rgb_observation_shows_the_green_rim(make_env):
    env = make_env(num_particles=50, obs_mode="rgb")
    obs, _ = env.reset(seed=0)
    image = obs["sensor_data"]["top"]["rgb"][0].numpy()
    size = CAMERA_SIZE
    assert image.shape == (size, size, 3) and image.dtype == np.uint8
    r, g, b = (image[..., i].astype(int) for i in range(3))
    green = (g > r + 40) & (g > b + 40)
    assert green.sum() > 200
    ys, xs = np.nonzero(green)
    assert abs(xs.mean() - size / 2) < 8 and abs(ys.mean() - size / 2) < 8  # wok centred under the camera
    assert "displacement" in obs["extra"] and obs["extra"]["tool_poses"].shape == (1, 12)


@requires_cuda
@pytest.mark.gpu
def test_gpu_batched_construction():
    env = gym.make("StirFry-v1", num_envs=4, sim_backend="physx_cuda", obs_mode="state", num_particles=100)
    obs, _ = env.reset(seed=0)
    assert obs.shape[0] == 4
    actions, *_ = scripted_stir_fry(n_cycles=1)
    for a in actions[:30]:
        obs, _, _, _, info = env.step(torch.as_tensor(a, device="cuda").repeat(4, 1))
    assert info["displacement"].shape == (4,) and torch.isfinite(info["displacement"]).all()
    env.close()


def test_maniskill_tools_run_the_suite(tmp_path):
    """RecordEpisode trajectories replay with ManiSkill's replay_trajectory (same states, step for step), and
    demo_random_action runs the task by its module-qualified id."""
    import subprocess
    import sys

    import h5py
    from mani_skill.utils.wrappers.record import RecordEpisode

    env = RecordEpisode(gym.make("StirFry-v1", obs_mode="state", render_backend="cpu", num_particles=30,
                                 max_episode_steps=40), str(tmp_path), save_video=False, trajectory_name="traj")
    env.reset(seed=3)
    for a in scripted_stir_fry(n_cycles=1)[0][:30]:
        env.step(a)
    env.close()
    replay = subprocess.run([sys.executable, "-m", "mani_skill.trajectory.replay_trajectory", "--traj-path",
                             str(tmp_path / "traj.h5"), "--save-traj", "--allow-failure", "-o", "state"],
                            capture_output=True, text=True, cwd=tmp_path)
    assert replay.returncode == 0 and "1/1" in replay.stdout, replay.stdout + replay.stderr
    replayed = next(p for p in tmp_path.glob("traj.*.h5"))
    with h5py.File(tmp_path / "traj.h5") as a, h5py.File(replayed) as b:
        states = []
        a["traj_0/env_states"].visit(lambda k: states.append(k) if isinstance(a["traj_0/env_states"][k], h5py.Dataset) else None)
        assert len(states) > 30  # every particle and both arms
        for k in states:
            np.testing.assert_array_equal(a["traj_0/env_states"][k][:], b["traj_0/env_states"][k][:], err_msg=k)
    demo = subprocess.run([sys.executable, "-m", "mani_skill.examples.demo_random_action", "-e",
                           "stirfry_tasks:StirFry-v1", "-rb", "cpu", "--render-mode", "none", "-s", "0"],
                          capture_output=True, text=True, timeout=300)
    assert demo.returncode == 0 and "truncated" in demo.stdout, demo.stdout[-2000:] + demo.stderr[-2000:]


def test_spatula_wok_force_equals_maniskills_contact_helper_at_every_step(make_env):
    """The contact broad phase skips PhysX's contact list only where the tools cannot touch: with the blade
    pressed into the wok and swept through the food, the force equals ManiSkill's pairwise helper each step."""
    env = make_env(num_particles=60)
    env.reset(seed=0)
    u = env.unwrapped
    actions = scripted_stir_fry(n_cycles=2)[0].copy()
    touching = 0
    for t, a in enumerate(actions[:150]):
        a[8] -= 0.06 * min(1.0, t / 40)  # the spatula's z, 6 cm below its path: into the wok bottom
        a[7] += 0.04 * np.sin(t / 8)     # and swept sideways
        *_, info = env.step(a)
        reference = u.scene.get_pairwise_contact_forces(u.right_agent.tool, u.left_agent.tool).norm(dim=-1)
        assert torch.allclose(info["spatula_wok_force"], reference, rtol=1e-4, atol=1e-3), t
        touching += int(reference.item() > 0)
    assert 20 < touching < 150  # both kinds of step were checked


def test_contact_broad_phase_separates_boxes_apart_and_keeps_boxes_that_touch():
    import sapien

    from stirfry_tasks.contact import boxes_may_touch

    class Boxes:  # one 2 cm cube, grown by a 2 mm contact offset, at the origin of its link
        centres, axes, half = np.zeros((1, 3)), np.eye(3)[None], np.full((1, 3), 0.012)
        radius = np.linalg.norm(half, axis=1)

    at = lambda x, rpy=(0, 0, 0): (lambda p: (p.set_rpy(rpy), p)[1])(sapien.Pose([x, 0, 0]))  # noqa: E731
    assert boxes_may_touch(Boxes, at(0.0), Boxes, at(0.023))          # 3 mm apart: within both offsets
    assert not boxes_may_touch(Boxes, at(0.0), Boxes, at(0.025))      # 5 mm apart
    assert boxes_may_touch(Boxes, at(0.0), Boxes, at(0.027, (0, 0, np.pi / 4)))  # a corner turned towards it
    assert not boxes_may_touch(Boxes, at(0.0), Boxes, at(0.032, (0, 0, np.pi / 4)))


def test_numpy_pose_conversions_of_the_cpu_path_match_the_batched_torch_ones():
    import sapien
    from mani_skill.utils.geometry.rotation_conversions import euler_angles_to_matrix, quaternion_to_matrix
    from mani_skill.utils.structs.pose import Pose

    from stirfry_tasks.poses import (intrinsic_xyz_to_pose, pose_to_xyzrpy, pose_to_xyzrpy_np, world_to_root_action,
                                     world_to_root_action_np)

    rng = np.random.default_rng(0)
    for _ in range(20):
        x = np.concatenate([rng.uniform(-1, 1, 3), rng.uniform(-1.4, 1.4, 3)]).astype(np.float32)
        q = rng.normal(size=4)
        root = sapien.Pose(rng.normal(size=3).astype(np.float32), (q / np.linalg.norm(q)).astype(np.float32))
        batched = Pose.create_from_pq(torch.tensor(root.p[None]), torch.tensor(root.q[None]))
        action = world_to_root_action_np(x, root)
        np.testing.assert_allclose(action, world_to_root_action(torch.tensor(x[None]), batched)[0].numpy(), atol=2e-5)
        target = intrinsic_xyz_to_pose(action)
        expected = euler_angles_to_matrix(torch.tensor(action[None, 3:], dtype=torch.float32), "XYZ")[0].numpy()
        np.testing.assert_allclose(quaternion_to_matrix(torch.tensor(target.q[None]))[0].numpy(), expected, atol=2e-6)
        pose = sapien.Pose(x[:3], root.q)
        np.testing.assert_allclose(pose_to_xyzrpy_np(pose), pose_to_xyzrpy(Pose.create(pose))[0].numpy(), atol=2e-5)


SEEDED_ROLLOUT = ("import hashlib, numpy as np, sys\n"
                  "from stirfry_tasks.motions import scripted_stir_fry\n"
                  "from stirfry_tasks.rollout import TaskRollout\n"
                  "def digest(seed):\n"
                  "    h = hashlib.sha256()\n"
                  "    with TaskRollout(content='vegetables', num_particles=150, camera_hz=None, max_episode_steps=200) as r:\n"
                  "        obs, info = r.reset(seed=seed)\n"
                  "        for a in scripted_stir_fry(n_cycles=2)[0][:90]:\n"
                  "            obs, info = r.step(a)\n"
                  "            h.update(obs.tool_poses.tobytes()); h.update(obs.environment_state.tobytes())\n"
                  "            h.update(np.float64([info.spatula_wok_force, info.content_reach]).tobytes())\n"
                  "        h.update(r.joints()[0].tobytes())\n"
                  "    return h.hexdigest()\n")


def test_seeded_runs_are_bit_for_bit_reproducible_across_processes():
    """A fresh process and this one (which has made and closed other envs before) give the same rollout for a
    seed, and another seed gives another."""
    import subprocess
    import sys

    child = subprocess.run([sys.executable, "-c", SEEDED_ROLLOUT + "print(digest(int(sys.argv[1])))", "3"],
                           capture_output=True, text=True, check=True).stdout.strip().splitlines()[-1]
    here = {}
    exec(SEEDED_ROLLOUT, here)
    assert here["digest"](3) == child and here["digest"](4) != child


def test_envs_are_made_over_a_heap_frozen_once_and_each_closed_env_is_still_collected():
    """ManiSkill clears a scene with gc.collect(): the objects alive before a process's first env (its imports)
    are frozen once, so those collections skip them, and a closed env's own objects are collected, not kept."""
    import gc
    import weakref

    from stirfry_tasks.rollout import TaskRollout

    def made_and_closed():
        with TaskRollout(content="rice", num_particles=20, camera_hz=None, max_episode_steps=5) as r:
            r.reset(seed=0)
            return weakref.ref(r.task.scene)

    scene = made_and_closed()
    frozen = gc.get_freeze_count()
    assert frozen > 50_000  # numpy, torch, gymnasium, ManiSkill, SAPIEN
    gc.collect()
    assert scene() is None
    made_and_closed()
    # once a process: a second freeze would add the objects made since; a frozen object that dies lowers the count
    assert gc.get_freeze_count() <= frozen


def test_scripted_motion_stays_within_the_committed_task_physics_table():
    """One seed per content of the task-physics benchmark's motion lands inside its committed ranges: a change
    that moves the physics shows up here, not only when someone reruns the benchmark."""
    import json
    from pathlib import Path

    from stirfry_tasks.rollout import TaskRollout

    table = json.loads((Path(__file__).parent.parent / "benchmarks" / "results" / "task_physics.json").read_text())
    actions, *_ = scripted_stir_fry(n_cycles=4)
    for content, row in table["per_content"].items():
        with TaskRollout(content=content, camera_hz=None, max_episode_steps=len(actions) + 1) as rollout:
            rollout.reset(seed=0)
            for a in actions:
                _, info = rollout.step(a)
            maxima = np.array(rollout.completed_cycle_maxima(info)[1:])
        assert len(maxima) >= 2 and info.spill_count == 0, content
        assert row["cycle_max_delta_min"] <= maxima.min() and maxima.max() <= row["cycle_max_delta_max"], (content, maxima)


def _press_into_the_bowl(env, depth: float = 0.01) -> tuple[float, float]:
    """Still wok; the blade lowered beside the content until `depth` below where it first meets the bowl.
    -> (mean spatula-wok force over the last 20 steps [N], blade height relative to that first contact [m])."""
    env.reset(seed=1)
    actions, meet = press_into_bowl(depth)
    forces = []
    for action in actions:
        *_, info = env.step(action)
        forces.append(info["spatula_wok_force"].item())
    return float(np.mean(forces[-20:])), float(info["tool_poses"][0, 8]) - meet


def test_compliant_spatula_tracks_in_free_space_and_rests_on_the_wok_with_a_bounded_force(make_env):
    from stirfry_datasets import demonstrator

    env = make_env(num_particles=20, control_mode="pd_ee_pose_compliant")
    actions = np.array(demonstrator.sample_demo(0, n_cycles=2).actions)
    actions[:, 8] += 0.12 * np.clip(np.arange(len(actions)) / 50, 0, 1)  # lifted out of the wok: free space
    env.reset(seed=0)
    errors = []
    for t, a in enumerate(actions):
        *_, info = env.step(a)
        if t >= 60:
            errors.append(np.linalg.norm(info["tool_poses"][0, 6:9].numpy() - a[6:9]))
    assert np.sqrt(np.mean(np.square(errors))) < 0.003
    default = make_env(num_particles=1)  # the compliant spatula is the default
    assert default.unwrapped.control_mode_name == "pd_ee_pose_compliant"
    compliant_force, compliant_height = _press_into_the_bowl(default)
    stiff_force, _ = _press_into_the_bowl(make_env(num_particles=1, control_mode="pd_ee_pose"))
    # commanded 10 mm below first contact with the bowl's sphere, it rests within 5 mm of it (the bowl's flat 6 cm
    # facets lie up to ~2.4 mm outside the sphere between their tangent points): it does not push through
    assert 1.0 < compliant_force <= 15.0 and compliant_height > -0.005
    assert stiff_force > 3 * compliant_force
    softer, _ = _press_into_the_bowl(make_env(num_particles=1, control_mode="pd_ee_pose_compliant", spatula_stiffness=300.0))
    assert softer < compliant_force


@pytest.mark.parametrize("argument, message", [
    (dict(control_mode="pd_ee_soft"), "control_mode='pd_ee_soft' must be one of"),
    (dict(spatula_stiffness=0.0, control_mode="pd_ee_pose_compliant"), "spatula_stiffness=0.0 must be"),
    (dict(spatula_stiffness=500.0, control_mode="pd_ee_pose"), "control_mode='pd_ee_pose' does not have")])
def test_a_control_mode_that_does_not_exist_or_a_stiffness_of_zero_gets_one_clear_error(argument, message):
    with pytest.raises(ValueError, match=message):
        gym.make("StirFry-v1", render_backend="cpu", num_particles=10, **argument)


def test_cooking_quality_separates_a_resting_pile_from_a_monolayer_and_from_the_stir_fry_motion():
    """Constructed cases: a resting pile heats unevenly (its bottom layer never leaves the wok, its top never
    touches it) and stays segregated; a resting monolayer heats every piece alike; the scripted motion mixes
    the two halves of the pile more than rest does."""
    from types import SimpleNamespace

    from stirfry_tasks.rollout import TaskRollout

    def run(actions, particles, content="vegetables"):
        with TaskRollout(content=content, num_particles=particles, camera_hz=None,
                         max_episode_steps=len(actions) + 1) as rollout:
            rollout.reset(seed=0)
            for a in actions:
                _, info = rollout.step(a)
            return SimpleNamespace(**rollout.cooking_quality(), spill_count=info.spill_count)

    motion = scripted_stir_fry(n_cycles=6)[0]
    still = np.repeat(np.concatenate(rest_poses())[None], len(motion), 0)
    pile, layer, stirred = run(still, 200), run(still[:100], 12), run(motion, 200)
    assert layer.heat_exposure_cv < 0.1 and layer.heat_touched_recent == 1.0
    assert layer.heat_longest_contact_s == pytest.approx(100 / CONTROL_FREQ, abs=0.03)  # never lifted: burn risk
    assert pile.heat_exposure_cv > 0.5 and pile.heat_touched_recent < 0.8
    assert stirred.mixing_index > pile.mixing_index + 0.1 and stirred.spill_count == 0


# SHA-256 of tests/data/stirfry_fingerprint.py's rollouts at 58aa540, before the wok scene was split out of
# StirFry-v1 (WokSceneEnv): the split must leave every step bit-identical, and so every committed table valid.
STIRFRY_FINGERPRINTS = {
    ("rice", 3): "172 3 True 0 e600128af399e7ae9983434b433dd9f1f0992eb0a4275b0f81970af2305d879d",
    ("sauce", 3): "172 3 False 0 6a339069e8f018634bf2ac8e65d94568526b02bd5bfa571e53973aca72b8f0c3",
}


def test_stirfry_rollout_is_bit_identical_to_the_one_before_the_shared_wok_scene():
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).parent / "data" / "stirfry_fingerprint.py"
    pairs = [str(x) for pair in STIRFRY_FINGERPRINTS for x in pair]  # every rollout in one fresh process
    out = subprocess.run([sys.executable, str(script), *pairs], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-len(STIRFRY_FINGERPRINTS):] == list(STIRFRY_FINGERPRINTS.values())


def test_the_wok_holds_its_capacity_below_the_rim_in_every_material():
    from stirfry_tasks.content import CONTENT_TYPES
    from stirfry_tasks.portions import bowl_pack, portion_particles, wok_capacity_grains

    full = wok_capacity_grains()
    assert full >= 400  # twice the datasets' portion of 200 rice grains
    for material, kind in CONTENT_TYPES.items():
        pieces = portion_particles(material, full)
        assert (bowl_pack(max(kind.radius))[:pieces, 2] < 0).all(), material
    assert portion_particles("rice", 200) == 200 and portion_particles("vegetables", 200) < 200 < portion_particles("sauce", 200)


@pytest.mark.sim
def test_the_bare_physics_floor_keeps_its_food_across_the_motions_end_and_its_jointed_wok_follows(monkeypatch):
    """benchmarks/sim_speed.py's floor: at the end of the motion the wok returns to its first pose with the food
    reset, so the floor is timed with the food in the wok as StirFry-v1 is (a wok that jumped back threw it out);
    the lever's wok, held at the chain's end by a drive, turns with the chain."""
    monkeypatch.syspath_prepend("benchmarks")
    import sim_speed

    row = sim_speed.BarePhysicsRow(num_particles=60)
    row.run(20)
    at_start = len(row.scene.get_contacts())
    row.run(len(row.poses))  # past the motion's end, 20 steps into its second pass
    assert row.t == 20 and len(row.scene.get_contacts()) >= 0.8 * at_start > 0
    jointed = sim_speed.BarePhysicsRow(num_particles=60, wok="jointed")
    jointed.run(150)
    end = jointed.chain.get_links()[-1].entity_pose
    turn = (end.inv() * jointed.wok.entity_pose).q
    assert abs(turn[0]) > np.cos(np.radians(2) / 2)  # within 2 degrees of the chain's end
