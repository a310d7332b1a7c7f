"""The suite's second task, WokServe-v1, and what the tasks share: the registry, the success rule, phase labels."""

import gymnasium as gym
import numpy as np
import pytest

import stirfry_tasks
from stirfry_tasks.agents import LEFT_BASE, RIGHT_BASE
from stirfry_tasks.envs.wok_serve import PLATE, PLATE_POSITION, SERVE_EPISODE_LENGTH
from stirfry_tasks.motions import SERVE_PHASES, ServeShape, label_wok_motion, park_spatula, scripted_stir_fry, serve_wok_trajectory
from stirfry_tasks.rollout import TaskRollout
from stirfry_tasks.spec import CONTROL_FREQ, SPATULA


def test_the_suite_lists_its_tasks_and_an_unknown_one_gets_one_error_that_names_them():
    assert list(stirfry_tasks.TASKS) == ["StirFry-v1", "WokServe-v1", "WokFlip-v1"]
    assert gym.spec("WokServe-v1").max_episode_steps == SERVE_EPISODE_LENGTH
    with pytest.raises(ValueError, match="unknown task 'Pour-v1'; the suite's tasks are StirFry-v1, WokServe-v1, WokFlip-v1"):
        stirfry_tasks.task_class("Pour-v1")
    with pytest.raises(ValueError, match="the suite's tasks are"):
        TaskRollout(task="StirFry-v2").reset(seed=0)


def test_the_plate_is_a_real_plate_within_both_arms_reach():
    assert 2 * PLATE.radius == pytest.approx(0.24) and PLATE.rim_height <= 0.025
    for base in (LEFT_BASE, RIGHT_BASE):
        assert np.linalg.norm(PLATE_POSITION[:2] - base.p[:2]) < 0.80  # a Panda reaches 0.855 m
    boxes = PLATE.boxes()
    assert max(np.hypot(*b.xyz[:2]) for b in boxes) < PLATE.radius  # nothing reaches past the rim


def test_serve_phases_read_from_the_wok_motion_agree_with_the_nominal_labels():
    left, phase = serve_wok_trajectory(ServeShape(), PLATE_POSITION, 1 / CONTROL_FREQ, SERVE_EPISODE_LENGTH)
    labelled, cycle = label_wok_motion(left, "WokServe-v1")
    assert (cycle == 0).all() and np.mean(labelled == phase) > 0.9
    assert [SERVE_PHASES[p] for p in dict.fromkeys(labelled)] == list(SERVE_PHASES)


def test_stir_fry_labels_count_the_cycles_the_env_counts():
    actions, phase, cycle = scripted_stir_fry(n_cycles=3)
    labelled_phase, labelled_cycle = label_wok_motion(actions[:, :6])
    assert labelled_cycle.max() == cycle.max() == 3
    assert np.mean(labelled_phase == phase) > 0.8  # a cycle starts 1.5 cm into its push (the env's rule)
    for k in (1, 2, 3):  # each cycle runs push, tilt, pull back in order
        assert list(dict.fromkeys(labelled_phase[labelled_cycle == k])) == [1, 2, 3]
    with pytest.raises(ValueError, match="no phase labelling for task 'Pour-v1'"):
        label_wok_motion(actions[:, :6], "Pour-v1")


def _serve(actions, content, seed, particles=120):
    """-> (first StepInfo, last StepInfo, peak force, the camera's residue coverage at the start and the end)."""
    from stirfry_policy.vision import residue_coverage

    forces = []
    with TaskRollout(task="WokServe-v1", content=content, num_particles=particles, camera_hz=None,
                     max_episode_steps=len(actions) + 1) as rollout:
        _, first = rollout.reset(seed=seed)
        full = residue_coverage(rollout.task.top_image()[0].cpu().numpy())
        for a in actions:
            _, info = rollout.step(a)
            forces.append(info.spatula_wok_force)
            assert not info.terminated or info.spilled_share > 0.02  # only a failure ends an episode
        left = residue_coverage(rollout.task.top_image()[0].cpu().numpy())
    return first, info, max(forces), (full, left)


@pytest.mark.sim
def test_the_serve_demonstrator_serves_rice_and_its_spatula_removes_what_the_wok_alone_leaves():
    from stirfry_datasets.serve_demonstrator import sample_serve_demo

    demo = sample_serve_demo(0)
    assert demo.actions.shape == (SERVE_EPISODE_LENGTH, 12) and set(demo.phase) == set(range(len(SERVE_PHASES)))
    first, served, peak, (full, left) = _serve(demo.actions, "rice", 0)
    assert first.residue_share == 1.0 and first.plate_share == 0.0  # the episode starts as StirFry-v1's
    alone = demo.actions.copy()
    alone[:, SPATULA] = park_spatula(len(alone), 1 / CONTROL_FREQ)
    _, left_alone, _, (_, left_by_wok) = _serve(alone, "rice", 0)
    assert served.plate_share_at_rest >= 0.9 and served.spilled_share <= 0.02 and peak <= 15.0
    assert left_alone.residue_share > served.residue_share  # rice sticks: the wok alone leaves more behind
    # the top camera sees the full wok, and sees more left behind where more is left
    assert full > 0.05 and full > 3 * left_by_wok and left_by_wok > left


@pytest.mark.sim
def test_success_is_held_to_the_end_and_only_a_failure_terminates():
    """StirFry-v1 with rice on the scripted motion succeeds before the episode ends without terminating it;
    the success that counts is the last step's (RolloutSeries.success)."""
    from stirfry_tasks.rollout import run_actions

    actions, *_ = scripted_stir_fry(n_cycles=3)
    series = run_actions(actions, seed=3, content="rice", num_particles=120)
    flags = series.series("success")
    assert flags.any() and not series.series("terminated").any()
    assert series.success == bool(flags[-1])


def test_the_lerobot_adapter_reports_success_only_at_the_episodes_end():
    from stirfry_eval.lerobot_env import lerobot_info
    from stirfry_tasks.rollout import StepInfo

    holding = StepInfo(displacement=0.3, content_reach=0.5, spill_count=0, spatula_wok_force=0.0, cycle=5, success=True)
    assert lerobot_info(holding)["is_success"] is False
    holding.truncated = True
    assert lerobot_info(holding)["is_success"] is True


def test_the_lerobot_env_config_takes_the_task_and_its_episode_length():
    from stirfry_eval.lerobot_env import StirFryEnvConfig

    assert StirFryEnvConfig().episode_length == 650
    assert StirFryEnvConfig(task="WokServe-v1").episode_length == SERVE_EPISODE_LENGTH
    with pytest.raises(ValueError, match="the suite's tasks are"):
        StirFryEnvConfig(task="Serve")


@pytest.mark.sim
def test_the_lerobot_envs_video_draws_a_frame_every_video_step_and_holds_it_in_between():
    from stirfry_eval.lerobot_env import StirFryLeRobotEnv
    from stirfry_tasks.spec import VIDEO_EVERY

    env = StirFryLeRobotEnv(num_particles=40, image_size=32, render_size=64, episode_length=10)
    try:
        obs, _ = env.reset(seed=0)
        frames = [env.render()]
        for _ in range(2 * VIDEO_EVERY):
            env.step(obs["agent_pos"])  # the tools held where they are
            frames.append(env.render())
        fresh = env.rollout.render()
    finally:
        env.close()
    assert frames[1] is frames[0]  # held between video steps
    assert frames[VIDEO_EVERY] is not frames[0] and frames[-1].shape == (64, 64, 3)
    np.testing.assert_array_equal(frames[-1], fresh)  # a video step's frame is the scene as it is


@pytest.mark.sim
def test_generate_writes_a_serve_dataset_with_its_task_in_the_metadata_and_card(tmp_path, capsys):
    from huggingface_hub import DatasetCard

    from stirfry_datasets.cli import main
    from stirfry_datasets.record import dataset_task, read_episodes, require_task

    root = tmp_path / "serve"
    assert main(["generate", "--task", "WokServe-v1", "--root", str(root), "--splits", "paper"]) == 2
    assert "WokServe-v1 takes --splits none" in capsys.readouterr().err and not root.exists()
    assert main(["generate", "--task", "WokServe-v1", "--root", str(root), "--particles", "60", "--image-size", "32"]) == 0
    assert dataset_task(root) == "WokServe-v1"
    phase = read_episodes(root)[0]["phase"][:, 0]
    assert set(phase) == set(range(len(SERVE_PHASES)))
    card = DatasetCard.load(root / "README.md")
    assert card.data.license == "apache-2.0" and "WokServe-v1" in card.data.tags and "## How it was made" in card.text
    with pytest.raises(ValueError, match="holds WokServe-v1 demonstrations, but .* is for StirFry-v1"):
        require_task(root, "StirFry-v1", "this policy")


def test_stirfry_eval_refuses_an_unknown_task_and_a_method_the_task_has_not(capsys):
    from stirfry_eval.cli import main

    for args, message in ((["--task", "Toss-v9"], "unknown task 'Toss-v9'; the suite's tasks are"),
                          (["--task", "WokServe-v1", "--methods", "closed_loop_clearance"],
                           r"unknown methods \['closed_loop_clearance'\] for WokServe-v1")):
        with pytest.raises(SystemExit) as exit_:
            main([*args, "--policy", "nowhere", "--dataset", "nowhere"])
        assert exit_.value.code == 2
        import re

        assert re.search(message, capsys.readouterr().err)


@pytest.mark.sim
def test_wok_serve_passes_gymnasium_env_checker_and_reports_its_shares():
    from gymnasium.utils.env_checker import check_env
    from mani_skill.utils.wrappers.gymnasium import CPUGymWrapper

    env = gym.make("WokServe-v1", obs_mode="state", render_backend="cpu", num_particles=30)
    try:
        check_env(CPUGymWrapper(env), skip_render_check=True, skip_close_check=True)
        _, info = env.reset(seed=1)
        assert float(info["residue_share"][0]) == 1.0 and float(info["plate_share"][0]) == 0.0
        assert not bool(info["success"][0]) and not bool(info["fail"][0])
        plate = info["plate_position"][0].numpy()
        assert np.abs(plate[:2] - PLATE_POSITION[:2]).max() <= 0.01 + 1e-6  # plate_jitter
    finally:
        env.close()
    with pytest.raises(ValueError, match="WokServe-v1: plate_jitter=0.5 must be in"):
        gym.make("WokServe-v1", obs_mode="state", render_backend="cpu", plate_jitter=0.5)


def test_the_serve_leader_fits_the_demonstrated_wok_and_holds_the_tilt_for_more_scrapes():
    from stirfry_datasets.serve_demonstrator import sample_serve_demo
    from stirfry_policy.dmp import ServeLeader

    demos = [sample_serve_demo(s) for s in range(6)]
    leader = ServeLeader.fit([d.left for d in demos], [d.phase for d in demos], 1 / CONTROL_FREQ)
    once, phase = leader.rollout(1)
    assert list(dict.fromkeys(phase)) == [0, 1, 2, 3, 4]
    tilted = once[phase == 3]
    assert np.abs(tilted[:, 4].mean() - np.mean([d.left[d.phase == 3, 4].mean() for d in demos])) < 0.02  # pitch [rad]
    assert np.linalg.norm(once[-1, :3] - demos[0].left[0, :3]) < 0.005  # back at rest
    twice, phase2 = leader.rollout(2)
    scrape = (phase == 3).sum()
    assert len(twice) == len(once) + scrape and (phase2 == 3).sum() == 2 * scrape
    assert np.abs(twice[phase2 == 3, 4] - tilted[:, 4].mean()).max() < 0.05  # held tilted throughout
    with pytest.raises(ValueError, match="serve demonstrations need labelled phases"):
        ServeLeader.fit([d.left for d in demos], [np.minimum(d.phase, 2) for d in demos], 1 / CONTROL_FREQ)


@pytest.mark.sim
def test_the_serve_leaders_wok_with_the_demonstrated_spatula_serves():
    """The decoupling on the new task: the wok from the fitted DMPs, the spatula generated from that wok motion
    (the demonstrator's coupling stands in for the follower until one is trained on serves)."""
    from stirfry_datasets.serve_demonstrator import sample_serve_demo, serve_follower
    from stirfry_policy.dmp import ServeLeader

    demos = [sample_serve_demo(s) for s in range(6)]
    leader = ServeLeader.fit([d.left for d in demos], [d.phase for d in demos], 1 / CONTROL_FREQ)
    wok, phase = leader.rollout(1)  # a serve, then at rest (static) as the demonstrations are
    wok = np.concatenate([wok, np.repeat(wok[-1:], SERVE_EPISODE_LENGTH - len(wok), 0)])
    phase = np.concatenate([phase, np.zeros(SERVE_EPISODE_LENGTH - len(phase), int)])
    spatula = serve_follower(wok, phase, 1 / CONTROL_FREQ, None, noise=False)
    _, served, peak, _ = _serve(np.concatenate([wok, spatula], 1), "vegetables", 4)
    assert served.plate_share_at_rest >= 0.9 and served.spilled_share <= 0.02 and peak <= 20.0


def test_a_language_task_names_its_suite_task_and_only_that():
    from stirfry_datasets.record import task_of_string, task_string

    for task in stirfry_tasks.TASKS:
        for content in ("rice", "vegetables", "sauce"):
            assert task_of_string(task_string(content, task)) == task
    assert task_of_string("pick the cube") is None and task_of_string("stir-fry rice please") is None
