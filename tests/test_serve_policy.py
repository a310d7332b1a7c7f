"""The decoupled policy on WokServe-v1: its leader and residue loop, stock lerobot-train on serve
demonstrations, stirfry-eval --task WokServe-v1 and lerobot-eval --env.task=WokServe-v1, and the one error for a
policy of one task met with another."""

import json

import numpy as np
import pytest

from stirfry_tasks.spec import CONTROL_FREQ

from cli_helpers import BIN, COMMON, TINY, run


def _leader():
    from stirfry_datasets.serve_demonstrator import sample_serve_demo
    from stirfry_policy.dmp import ServeLeader

    demos = [sample_serve_demo(s) for s in range(4)]
    return ServeLeader.fit([d.left for d in demos], [d.phase for d in demos], 1 / CONTROL_FREQ), demos


def test_a_serve_is_labelled_at_rest_after_its_return_and_the_leader_serves_again_from_rest():
    from stirfry_policy.dmp import ServeLeader
    from stirfry_tasks.motions import SERVE_PHASES

    leader, demos = _leader()
    for d in demos:  # static, lift, pour, scrape, return, and at rest (static) again
        assert [SERVE_PHASES[p] for p in dict.fromkeys(d.phase)] == list(SERVE_PHASES)
        assert d.phase[-1] == 0 and d.phase[0] == 0
    once, phase = leader.rollout()
    assert abs(leader.static - np.mean([np.argmax(d.phase != 0) for d in demos]) / CONTROL_FREQ) < 1e-9
    assert len(once) < 7.5 * CONTROL_FREQ  # a serve, not the rest that follows it in the demonstrations
    again, phase2 = leader.serve(once[-1])
    n = (phase == 0).sum()
    np.testing.assert_allclose(again, once[n:] + (once[-1] - once[0]), atol=1e-9)  # the same serve, from rest
    assert list(phase2) == list(phase[n:])
    restored = ServeLeader.from_arrays(leader.to_arrays())
    np.testing.assert_array_equal(restored.rollout(2)[0], leader.rollout(2)[0])


def test_the_serve_loop_serves_again_while_the_camera_sees_food_left_up_to_max_serves(monkeypatch):
    from stirfry_policy.structured_transformer import closed_loop
    from stirfry_policy.structured_transformer.configuration_structured_transformer import StructuredTransformerConfig

    leader, demos = _leader()
    seen = iter([0.02, 0.02, 0.02])  # covered share of the rim's interior: 7 % of the portion at 3.6 per coverage
    monkeypatch.setattr(closed_loop, "residue_coverage", lambda frame: next(seen))
    cfg = StructuredTransformerConfig(max_serves=2)
    loop = closed_loop.ServeLoop(leader, cfg, 0.0, demos[0].left[0])
    first = len(loop.plan)
    frame = np.zeros((8, 8, 3), np.uint8)
    replans = [t for t in range(900) if loop.observe(t, frame)]
    check = loop.rounds[0]
    assert len(replans) == 1 and check.step == replans[0] >= first + loop.settle and check.step % loop.frame_every == 0
    assert check.serve_again and check.residue == pytest.approx(0.02 * cfg.residue_per_coverage)
    assert loop.phase_at(check.step + 1)[0] == 1 and loop.serves == 2  # lifting again
    assert [c.serve_again for c in loop.rounds] == [True, False]  # the second serve is the last one allowed
    assert loop.phase_at(len(loop.plan) + 5) == (0, 1.0)
    clean = closed_loop.ServeLoop(leader, cfg, 0.0, demos[0].left[0])  # an empty wok is not served again
    monkeypatch.setattr(closed_loop, "residue_coverage", lambda frame: 0.001)
    assert not any(clean.observe(t, frame) for t in range(900)) and [c.serve_again for c in clean.rounds] == [False]
    blind = closed_loop.ServeLoop(leader, cfg, 0.0, demos[0].left[0])  # no wok in the frame: no second serve
    monkeypatch.setattr(closed_loop, "residue_coverage", lambda frame: None)
    assert not any(blind.observe(t, frame) for t in range(900)) and blind.rounds[0].coverage is None
    shut = closed_loop.ServeLoop(leader, StructuredTransformerConfig(feedback=False), 0.0, demos[0].left[0])
    assert not any(shut.observe(t, frame) for t in range(900)) and shut.rounds == []


@pytest.fixture(scope="module")
def serve_dataset(tmp_path_factory):
    from stirfry_datasets.cli import main

    root = tmp_path_factory.mktemp("serve") / "serve"
    assert main(["generate", "--task", "WokServe-v1", "--root", str(root), "--demos", "2", "--particles", "40",
                 "--image-size", "64", "--seed", "3"]) == 0
    return root


@pytest.fixture(scope="module")
def serve_trained(serve_dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("train_serve") / "st"
    run([BIN / "lerobot-train", "--policy.type=structured_transformer", "--dataset.repo_id=local/serve",
         f"--dataset.root={serve_dataset}", "--steps=4", f"--output_dir={out}", "--save_freq=4", *TINY, *COMMON])
    return out / "checkpoints" / "last" / "pretrained_model"


@pytest.mark.sim
@pytest.mark.slow
def test_lerobot_train_on_serves_makes_a_serve_policy_with_the_serve_leader(serve_trained, serve_dataset, tmp_path):
    from stirfry_policy.dmp import ServeLeader
    from stirfry_policy.structured_transformer.leader_data import load_demonstrations
    from stirfry_policy.structured_transformer.modeling_structured_transformer import StructuredTransformerPolicy
    from stirfry_tasks.motions import SERVE_PHASES

    assert json.loads((serve_trained / "config.json").read_text())["task"] == "WokServe-v1"
    policy = StructuredTransformerPolicy.from_pretrained(serve_trained)
    demos = load_demonstrations(serve_dataset)
    expected = ServeLeader.fit(demos.wok, demos.phases, 1 / CONTROL_FREQ, n_basis=20)
    assert isinstance(policy.leader, ServeLeader)
    np.testing.assert_allclose(policy.leader.rollout()[0], expected.rollout()[0], atol=1e-9)
    assert policy.blade_band.shape[0] == len(SERVE_PHASES) and np.isfinite(policy.blade_band[3].numpy()).all()
    # a policy told to be of another task than its dataset's: one error, nothing trained
    out = run([BIN / "lerobot-train", "--policy.type=structured_transformer", "--policy.task=StirFry-v1",
               "--dataset.repo_id=local/serve", f"--dataset.root={serve_dataset}", "--steps=1",
               f"--output_dir={tmp_path / 'wrong'}", *TINY, *COMMON], ok=False)
    assert "--policy.task=StirFry-v1, but" in out.stderr and "holds WokServe-v1 demonstrations" in out.stderr


@pytest.mark.sim
@pytest.mark.slow
def test_stirfry_eval_runs_the_serve_policy_and_refuses_it_on_another_task(serve_trained, serve_dataset, tmp_path):
    out = tmp_path / "eval"
    run([BIN / "stirfry-eval", "--task=WokServe-v1", f"--policy={serve_trained}", f"--dataset={serve_dataset}",
         "--contents=1", "--portion", "40", "40", "--episode-length=420", "--videos=1", f"--out={out}",
         "--methods=closed_loop,closed_loop_no_band,replay", f"--results={tmp_path / 'serve_test.json'}"])
    table = json.loads((tmp_path / "serve_test.json").read_text())
    assert table["task"] == "WokServe-v1" and list(table["methods"]) == ["closed_loop_no_band", "closed_loop", "replay"]
    loop = table["episodes"]["closed_loop"][0]
    assert loop["serves"] in (1, 2) and len(loop["residue_checks"]) >= 1  # it looked into the wok after the serve
    assert table["episodes"]["replay"][0]["residue_checks"] == []
    for rows in table["episodes"].values():
        r = rows[0]
        assert 0 <= r["plate_share_at_rest"] <= r["plate_share"] <= 1 and 0 <= r["spilled_share"] <= 1
        assert isinstance(r["success"], bool) and r["peak_spatula_wok_force_N"] >= 0
    assert 0 <= table["methods"]["closed_loop"]["success_pc_ci95"][0] <= table["methods"]["closed_loop"]["success_pc_ci95"][1]
    assert (tmp_path / "serve_test_shares.png").exists() and len(list(out.glob("*.mp4"))) == 3
    wrong = run([BIN / "stirfry-eval", "--task=StirFry-v1", f"--policy={serve_trained}", f"--dataset={serve_dataset}",
                 f"--out={tmp_path / 'wrong'}"], ok=False)
    assert "is a WokServe-v1 policy" in wrong.stderr and "--task WokServe-v1" in wrong.stderr


@pytest.mark.sim
@pytest.mark.slow
def test_lerobot_eval_runs_the_serve_policy_in_wok_serve_and_it_refuses_stir_fry(serve_trained, tmp_path):
    run([BIN / "lerobot-eval", f"--policy.path={serve_trained}", "--env.type=stirfry", "--env.task=WokServe-v1",
         "--env.episode_length=30", "--env.num_particles=40", "--env.image_size=64", "--eval.n_episodes=1",
         "--eval.batch_size=1", "--eval.use_async_envs=false", "--policy.device=cpu", f"--output_dir={tmp_path / 'ok'}"])
    assert json.loads((tmp_path / "ok" / "eval_info.json").read_text())["overall"]["n_episodes"] == 1
    out = run([BIN / "lerobot-eval", f"--policy.path={serve_trained}", "--env.type=stirfry", "--env.episode_length=10",
               "--env.num_particles=40", "--env.image_size=64", "--eval.n_episodes=1", "--eval.batch_size=1",
               "--eval.use_async_envs=false", "--policy.device=cpu", f"--output_dir={tmp_path / 'wrong'}"], ok=False)
    assert "is a WokServe-v1 policy, but the env asks to" in out.stderr and "--env.task=WokServe-v1" in out.stderr


@pytest.mark.sim
@pytest.mark.slow
def test_the_serve_follower_reads_the_leader_clock_lined_up_with_lerobots_windows_and_its_plan(serve_trained, serve_dataset):
    """phase_input: in training the clock of each action window is its frames' (LeRobot's clamped window); at run
    time the plan's; a StirFry-v1 policy reads the wok alone."""
    import torch
    from lerobot.datasets import LeRobotDataset

    from stirfry_policy.structured_transformer.configuration_structured_transformer import StructuredTransformerConfig
    from stirfry_policy.structured_transformer.features import POSE_DIM, leader_clock
    from stirfry_policy.structured_transformer.leader_data import DatasetClock
    from stirfry_policy.structured_transformer.modeling_structured_transformer import StructuredTransformerPolicy
    from stirfry_tasks.motions import SERVE_PHASES

    policy = StructuredTransformerPolicy.from_pretrained(serve_trained)
    cfg = policy.config
    assert json.loads((serve_trained / "config.json").read_text())["phase_input"] is True
    assert policy.model.left_width == POSE_DIM + cfg.clock_dim and StructuredTransformerConfig().clock_dim == 0
    deltas = cfg.action_delta_indices
    data = LeRobotDataset("local/serve", root=serve_dataset, delta_timestamps={"phase": [d / 50 for d in deltas]})
    clock = DatasetClock.from_dataset(serve_dataset, len(SERVE_PHASES))
    for i in (0, 5, len(data) // 2, data.meta.episodes[1]["dataset_from_index"], len(data) - 3):  # starts and ends clamp
        item = data[i]
        window = clock.windows(np.array([int(item["index"])]), deltas)[0]
        np.testing.assert_array_equal(window[:, :len(SERVE_PHASES)].argmax(1), item["phase"].reshape(-1).numpy())
    # the run-time plan: the follower reads each env's planned wok and its clock
    policy.reset()
    policy._start_episode(torch.as_tensor(np.zeros((1, 12)), dtype=torch.float32))
    plan = policy.follower_plan(0, 300)[0].numpy()
    expected = np.stack([leader_clock(*policy.closed_loops[0].phase_at(t), len(SERVE_PHASES)) for t in range(300)])
    np.testing.assert_allclose(plan[:, POSE_DIM:], expected, atol=1e-6)
    assert set(expected[:, :len(SERVE_PHASES)].argmax(1)) >= {0, 1, 2, 3}  # static, lift, pour and scrape planned
    with pytest.raises(ValueError, match="pass the 10 phase labels"):
        policy.rollout_follower(np.zeros((10, 6)), np.zeros(6))
    assert policy.rollout_follower(np.zeros((10, 6)), np.zeros(6), np.zeros(10, int)).shape == (10, 6)
