"""The suite's toss task, WokFlip-v1: its measures on constructed cases, the Panda's limits, and the env."""

import numpy as np
import pytest
import torch

from stirfry_tasks import limits, toss
from stirfry_tasks.agents import WOK, WOK_REST_POSITION

R = 0.007  # a rice grain's radius [m]
BOTTOM = -WOK.depth + R  # wok frame: a particle resting on the bowl's lowest point


def _measure(local: np.ndarray) -> np.ndarray:
    """Which of the particles at wok-frame positions (N, 3), the wok at rest, are airborne."""
    local = torch.as_tensor(local, dtype=torch.float32)[None]
    world = local + torch.as_tensor(WOK_REST_POSITION, dtype=torch.float32)
    return toss.airborne(world, local, R)[0].numpy()


def test_airborne_holds_what_rests_on_the_wok_or_on_resting_pieces_and_frees_what_touches_nothing():
    stack = np.array([[0, 0, BOTTOM], [0, 0, BOTTOM + 2 * R], [0, 0, BOTTOM + 4 * R]])  # a column on the bottom
    assert not _measure(stack).any()  # each piece is held up by the one below it, the lowest by the wok
    lone = np.array([[0, 0, BOTTOM + 6 * R + 0.005]])  # 5 mm above the column's top: touching nothing
    assert _measure(np.concatenate([stack, lone])).tolist() == [False, False, False, True]
    # the whole column in flight, 5 cm up: a clump whose pieces touch each other, and nothing else
    assert _measure(stack + [0, 0, 0.05]).all()
    # on the bowl's side wall, 50 degrees up from the bottom, and on the lip: held
    theta = np.radians(50)
    reach = WOK.sphere_radius - R
    wall = np.array([[np.sin(theta) * reach, 0.0, WOK.sphere_centre_z - np.cos(theta) * reach]])
    assert not _measure(wall).any()
    assert _measure(wall + [-0.01, 0, 0.0]).all()  # 1 cm in from the wall, in mid-air
    on_table = np.array([[0.3, 0.0, R - WOK_REST_POSITION[2]]])  # fallen out, lying on the table (world z = r)
    assert not _measure(on_table).any()


def test_turnover_reads_plus_one_for_the_same_order_minus_one_for_the_reverse_and_ignores_the_masked():
    before = torch.linspace(-0.1, 0.1, 20)[None]
    assert toss.turnover(before, before + 0.01)[0].item() == pytest.approx(1.0)
    assert toss.turnover(before, -before)[0].item() == pytest.approx(-1.0)
    half = torch.cat([-before[:, :10], before[:, 10:]], -1)  # the first half reversed, the second kept
    mask = torch.zeros(1, 20, dtype=torch.bool)
    mask[:, :10] = True
    assert toss.turnover(before, half, mask)[0].item() == pytest.approx(-1.0)
    assert toss.turnover(before, half, ~mask)[0].item() == pytest.approx(1.0)
    assert toss.turnover(before, half, torch.zeros_like(mask))[0].item() == 0.0  # nothing to rank


def test_tool_rates_of_a_circle_are_its_speed_and_centripetal_acceleration():
    dt, radius, omega = 0.02, 0.1, 4.0
    t = np.arange(0, 3, dt)
    poses = np.zeros((len(t), 6))
    poses[:, 0], poses[:, 1] = radius * np.cos(omega * t), radius * np.sin(omega * t)
    poses[:, 5] = np.angle(np.exp(1j * omega * t))  # the yaw turns along, wrapped into [-pi, pi]
    speed, acceleration, angular, _ = limits.tool_rates(poses, dt)
    inner = slice(5, -5)
    assert speed[inner] == pytest.approx(radius * omega, rel=0.01)
    assert acceleration[inner] == pytest.approx(radius * omega ** 2, rel=0.02)
    assert angular[inner] == pytest.approx(omega, rel=0.01)


@pytest.mark.sim
def test_wok_flip_is_one_arm_with_the_spatula_stowed_and_a_stir_fry_motion_is_no_flip(make_env):
    import gymnasium as gym

    from stirfry_tasks.envs.wok_flip import FLIP_EPISODE_LENGTH
    from stirfry_tasks.motions import scripted_stir_fry

    env = make_env("WokFlip-v1", content="rice", num_particles=80)
    _, info = env.reset(seed=3)
    task = env.unwrapped
    assert env.action_space.shape == (6,) and gym.spec("WokFlip-v1").max_episode_steps == FLIP_EPISODE_LENGTH
    spatula = task.tool_poses()[0, 6:9].numpy()
    assert np.linalg.norm(spatula[:2] - WOK_REST_POSITION[:2]) > 0.6  # out of any toss's reach
    with pytest.raises(ValueError, match=r"WokFlip-v1 \(pd_ee_pose_compliant\) takes 6-D actions \[wok arm\]"):
        env.step(np.zeros(12, dtype=np.float32))
    actions, _, _ = scripted_stir_fry(n_cycles=3)
    for a in actions[:, :6]:
        _, _, terminated, _, info = env.step(a.astype(np.float32))
    outcomes = task.toss_outcomes()[0].numpy()
    assert int(info["tosses"]) == len(outcomes) == 3  # each push is a toss by the task's rule ...
    assert (outcomes[:, 1] > 0.5).all() and (outcomes[:, 0] < 0.3).all()  # ... that turns nothing over
    assert int(info["tosses_succeeded"]) == 0 and not bool(info["success"]) and not bool(terminated)
    assert np.linalg.norm(task.tool_poses()[0, 6:9].numpy() - spatula) < 0.01  # the stowed arm held still


@pytest.mark.sim
def test_the_arms_inverse_dynamics_at_rest_is_the_gravity_load_physx_computes(make_env):
    env = make_env("WokFlip-v1", content="rice", num_particles=10)
    env.reset(seed=0)
    robot = env.unwrapped.left_agent.robot
    q = robot.get_qpos()[0].numpy().astype(np.float64)
    physx = robot._objs[0].compute_passive_force(gravity=True, coriolis_and_centrifugal=False)
    still = np.tile(q, (5, 1))
    tool = [link.name for link in robot.get_links()].index("wok_frame")
    tau = limits.joint_torques(robot.create_pinocchio_model(), tool, still, 0.02)
    assert tau[2] == pytest.approx(physx, abs=0.05)  # two implementations of the same arm and wok
    loaded = limits.joint_torques(robot.create_pinocchio_model(), tool, still, 0.02, payload_kg=0.2,
                                  tool_acceleration=np.zeros((5, 3)))
    assert np.abs(loaded[2]).sum() > np.abs(tau[2]).sum()  # the content's weight adds to the load


def test_the_datasets_and_evaluations_refuse_wok_flip_with_one_error_that_says_why(capsys):
    from stirfry_datasets.cli import main as data_main
    from stirfry_eval.cli import main as eval_main
    from stirfry_eval.lerobot_env import StirFryEnvConfig

    for main, args in ((data_main, ["generate", "--task", "WokFlip-v1", "--root", "nowhere"]),
                       (eval_main, ["--task", "WokFlip-v1", "--policy", "nowhere", "--dataset", "nowhere"])):
        with pytest.raises(SystemExit) as exit_:
            main(args)
        assert exit_.value.code == 2
        assert "has nothing for WokFlip-v1 yet: it is one arm" in capsys.readouterr().err
    with pytest.raises(ValueError, match="the stirfry LeRobot env has nothing for WokFlip-v1 yet"):
        StirFryEnvConfig(task="WokFlip-v1")


@pytest.mark.sim
def test_wok_flip_passes_gymnasium_env_checker(make_env):
    from gymnasium.utils.env_checker import check_env
    from mani_skill.utils.wrappers.gymnasium import CPUGymWrapper

    env = make_env("WokFlip-v1", num_particles=30)
    check_env(CPUGymWrapper(env), skip_render_check=True, skip_close_check=True)
    _, info = env.reset(seed=1)
    assert float(info["airborne_share"][0]) == 0.0 and int(info["tosses"][0]) == 0
    assert not bool(info["success"][0]) and not bool(info["fail"][0])


@pytest.mark.sim
def test_a_piece_that_leaves_the_wok_during_a_toss_is_counted_against_that_toss_and_fails_the_episode(make_env):
    env = make_env("WokFlip-v1", content="vegetables", num_particles=40)
    env.reset(seed=0)
    task = env.unwrapped
    rest = task.tool_poses()[0, :6].numpy()
    away = rest.copy()
    away[0] += 0.03  # 3 cm forward: a toss starts
    for _ in range(10):
        _, _, terminated, _, info = env.step(away)
    assert int(info["tosses"]) == 1 and int(info["spill_count"]) == 0 and not bool(terminated)
    positions = task.particles.positions().clone()
    positions[0, 0] = torch.tensor([0.9, 0.4, 0.02])  # one piece out on the table, far from the wok
    task.particles.set_positions(positions)
    for _ in range(3):
        _, _, terminated, _, info = env.step(rest)
    outcome = task.toss_outcomes()[0].numpy()
    assert outcome[0, 2] == 1 and bool(terminated) and bool(info["fail"]) and not bool(info["success"])


def test_joint_speed_ratios_read_each_joint_against_its_own_limit():
    dt = 0.02
    t = np.arange(50)[:, None] * dt
    path = np.zeros((50, 7)) + t * np.array([0.0, 0.0, 0.0, 0.0, 0.0, 2 * 2.61, 0.0])  # joint 6 at twice its q_dot_max
    path[:, 0] = 0.5 * 2.175 * t[:, 0]  # joint 1 at half of its own
    ratio = limits.joint_speed_ratios(path, dt)
    np.testing.assert_allclose(ratio[:, 5], 2.0)
    np.testing.assert_allclose(ratio[:, 0], 0.5)
    assert ratio[:, [1, 2, 3, 4, 6]].max() == 0.0
    assert limits.joint_speed_ratios(np.ones((10, 7)), dt).max() == 0.0  # a still arm
