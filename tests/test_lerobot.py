"""Stock lerobot-train / lerobot-eval with our policy and env (short versions of the user's chain)."""

import json
import subprocess

import numpy as np
import pytest
import torch

from stirfry_datasets import demonstrator
from stirfry_datasets.record import EpisodeSpec, write_dataset

from cli_helpers import BIN, COMMON, TINY, run

pytestmark = [pytest.mark.sim, pytest.mark.slow]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("lerobot") / "stirfry"
    demo = demonstrator.sample_demo(0, n_cycles=2)
    specs = [EpisodeSpec(demonstrator.scale_demo(demo, s).actions, demo.phase, demo.cycle, env_seed=i, scale=s,
                         split=split) for i, (s, split) in enumerate([(1.0, "train"), (0.9, "train"), (0.85, "test")])]
    write_dataset(root, "local/stirfry", specs, image_size=64, num_particles=40)
    return root


@pytest.fixture(scope="module")
def trained(dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("train") / "st"
    run([BIN / "lerobot-train", "--policy.type=structured_transformer", "--dataset.repo_id=local/stirfry",
         f"--dataset.root={dataset}", "--steps=6", f"--output_dir={out}", "--save_freq=6", *TINY, *COMMON])
    return out / "checkpoints" / "last" / "pretrained_model"


def test_lerobot_train_saves_leader_and_follower_and_from_pretrained_restores_them(trained, dataset):
    from stirfry_policy.structured_transformer.leader_data import load_demonstrations, spatula_in_wok_frame_stats
    from stirfry_policy.structured_transformer.modeling_structured_transformer import StructuredTransformerPolicy
    from stirfry_policy.dmp import StirFryLeader

    policy = StructuredTransformerPolicy.from_pretrained(trained)
    assert policy.leader_fitted.item() == 1.0
    demos = load_demonstrations(dataset)
    assert len(demos.wok) == 2  # the train split only
    expected = StirFryLeader.fit(demos.wok, demos.phases, 1 / 50, n_basis=20)
    np.testing.assert_allclose(policy.leader.rollout(1)[0], expected.rollout(1)[0], atol=1e-9)
    mean, std = spatula_in_wok_frame_stats(demos)  # the follower's units in the wok's frame
    np.testing.assert_allclose(policy.wok_frame_mean.numpy(), mean)
    np.testing.assert_allclose(policy.wok_frame_std.numpy(), std)
    from safetensors.torch import load_file

    saved = load_file(trained / "model.safetensors")
    for name, tensor in policy.state_dict().items():
        torch.testing.assert_close(tensor, saved[name].to(tensor.dtype), equal_nan=True)  # nan: an untestable p-value


def test_lerobot_eval_runs_the_policy_in_stirfry(trained, tmp_path):
    run([BIN / "lerobot-eval", f"--policy.path={trained}", "--env.type=stirfry", "--env.episode_length=40",
         "--env.num_particles=40", "--env.image_size=64", "--eval.n_episodes=2", "--eval.batch_size=2",
         "--eval.use_async_envs=false", "--policy.device=cpu", f"--output_dir={tmp_path}"])
    info = json.loads((tmp_path / "eval_info.json").read_text())
    assert len(info["per_task"][0]["metrics"]["successes"]) == 2
    assert "pc_success" in info["overall"] and info["overall"]["n_episodes"] == 2
    assert list((tmp_path / "videos").rglob("*.mp4"))


def test_lerobot_train_learns_the_displacement_target_from_the_demonstration_video(trained, dataset):
    from stirfry_policy.structured_transformer.leader_data import demonstration_measures
    from stirfry_policy.structured_transformer.modeling_structured_transformer import StructuredTransformerPolicy

    policy = StructuredTransformerPolicy.from_pretrained(trained)
    camera, simulator = policy.displacement_target.tolist()
    learned = demonstration_measures(dataset, "local/stirfry")
    assert (camera, simulator) == pytest.approx((learned.camera_target, learned.simulator_target))
    assert 0.05 < simulator < 0.9 and abs(camera - simulator) < 0.1  # the camera sees what the simulator does
    # the reach guard's envelope: the content stays inside the rim, and reaches past the centre toward the front
    assert policy.reach_limit == pytest.approx(learned.reach) and 0.0 < learned.reach[0] < 1.0 and learned.reach[1] < 1.0
    # the portion target, saved and restored: one cue per demonstration, each read at rest before the first push
    portion = policy.portion_target
    assert portion.to_array() == pytest.approx(learned.portion.to_array(), nan_ok=True)
    assert portion.demonstrations == len(learned.portion_points) > 0
    assert all(0.0 < cue < 1.0 for _, cue, _ in learned.portion_points)


EVAL_ARGS = ["--contents=2", "--episode-length=80", "--portion", "40", "40", "--videos=1"]


@pytest.fixture(scope="module")
def evaluated(trained, dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("eval")
    run([BIN / "stirfry-eval", f"--policy={trained}", f"--dataset={dataset}", *EVAL_ARGS, f"--out={out}",
         "--methods=closed_loop,closed_loop_parked,open_loop,replay", "--workers=2"])
    return out


def test_stirfry_eval_scores_every_method_and_writes_its_table(evaluated):
    tmp_path = evaluated
    table = json.loads((tmp_path / "results.json").read_text())
    assert list(table["methods"]) == ["closed_loop", "closed_loop_parked", "open_loop", "replay"]
    for method, rows in table["episodes"].items():
        assert [r["content"] for r in rows] == ["rice", "vegetables"]
        for r in rows:
            # commanded vs achieved: the compliant blade rests on the bowl above a pose commanded into it, and
            # a parked one leaves the demonstrations' range, so only the measure's sanity is checked here
            assert np.isfinite(r["coordination_ndtw"]) and r["coordination_ndtw"] >= 0
            assert r["peak_spatula_wok_force_N"] >= 0
            assert r["vision_mae"] is not None and r["vision_mae"] < 0.15
    assert table["episodes"]["open_loop"][0]["feedback_rounds"] == []
    for r in table["episodes"]["closed_loop"]:  # the band's report (replay has no band)
        assert 0 <= r["blade_band_raise_share"] <= r["blade_band_clip_share"] <= 1
        assert r["blade_band_clip_max_mm"] >= r["blade_band_clip_mean_mm"] >= 0
    assert "blade_band_clip_share" not in table["episodes"]["replay"][0]
    assert table["methods"]["closed_loop"]["blade_band_clip_max_mm"] == max(
        r["blade_band_clip_max_mm"] for r in table["episodes"]["closed_loop"])
    assert all(r["spatula_contact_share"] == 0 for r in table["episodes"]["closed_loop_parked"])
    assert (tmp_path / "feedback_overlays.png").exists() and (tmp_path / "cycle_maxima.png").exists()
    assert len(list(tmp_path.glob("*.mp4"))) == 6  # the policy's three methods, first content: rollout and segmentation
    assert len(list(tmp_path.glob("*_segmentation.mp4"))) == 3


def test_stopped_and_sharded_stirfry_evals_give_the_table_of_an_uninterrupted_run(trained, dataset, evaluated,
                                                                                 tmp_path):
    import os
    import signal
    import time

    command = [str(BIN / "stirfry-eval"), f"--policy={trained}", f"--dataset={dataset}", *EVAL_ARGS, "--methods=replay"]
    stopped = tmp_path / "stopped"
    proc = subprocess.Popen(command + [f"--out={stopped}"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    deadline = time.time() + 300
    while not (stopped / "journal" / "replay-000.json").exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGTERM)  # the run's first episode is done, its second under way
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM, err[-2000:]
    assert "--resume" in err and not (stopped / "results.json").exists()
    assert sorted(p.name for p in (stopped / "journal").glob("replay-*.json")) == ["replay-000.json"]
    whole = json.loads((evaluated / "results.json").read_text())

    def same_as_whole(out):
        table = json.loads((out / "results.json").read_text())
        assert table["episodes"]["replay"] == whole["episodes"]["replay"]
        assert table["methods"]["replay"] == whole["methods"]["replay"]

    # the second content on another machine (--shard 1/2), merged with the stopped run's first
    run(command + ["--shard=1/2", f"--out={tmp_path / 'shard1'}"])
    merged = run(command + ["--merge", stopped, tmp_path / "shard1", f"--out={tmp_path / 'merged'}"])
    assert "2 episodes kept" in merged.stdout and "0 to run" in merged.stdout
    same_as_whole(tmp_path / "merged")
    resumed = run(command + [f"--out={stopped}", "--resume"])
    assert "1 episodes kept" in resumed.stdout and "1 to run" in resumed.stdout
    same_as_whole(stopped)


def test_stirfry_eval_gives_the_same_policy_rows_in_one_process_and_in_two_workers(trained, dataset, evaluated, tmp_path):
    """A policy's episode is the same whatever --workers (or --shard, --resume) ran it: each runs on one torch
    thread, as a worker process does, where two threads would round its matmuls otherwise. The second content's
    closed loop, in this process's run, against the same episode in `evaluated`'s two workers."""
    run([BIN / "stirfry-eval", f"--policy={trained}", f"--dataset={dataset}", *EVAL_ARGS, f"--out={tmp_path}",
         "--methods=closed_loop", "--shard=1/2"])
    alone = json.loads((tmp_path / "results.json").read_text())["episodes"]["closed_loop"]
    pooled = json.loads((evaluated / "results.json").read_text())["episodes"]["closed_loop"]  # --workers 2
    assert [r["content"] for r in alone] == ["vegetables"]
    assert alone == pooled[1:]


def test_stirfry_eval_batched_on_the_cpu_runs_each_content_as_it_runs_alone(trained, dataset, evaluated, tmp_path):
    run([BIN / "stirfry-eval", f"--policy={trained}", f"--dataset={dataset}", *EVAL_ARGS, f"--out={tmp_path}",
         "--methods=closed_loop,replay", "--num-envs=2"])
    table = json.loads((tmp_path / "results.json").read_text())
    alone = json.loads((evaluated / "results.json").read_text())
    assert table["simulation"] == {"sim_backend": "physx_cpu", "num_envs": 2} and "simulation" not in alone
    assert table["episodes"]["replay"] == alone["episodes"]["replay"]  # no policy: bit for bit the one-by-one rows
    assert [(r["content"], r["seed"]) for r in table["episodes"]["closed_loop"]] == [
        (r["content"], r["seed"]) for r in alone["episodes"]["closed_loop"]]
    assert len(list(tmp_path.glob("closed_loop_00_rice*.mp4"))) == 2  # the first content's videos, from inside its batch
    assert not list(tmp_path.glob("closed_loop_01_*.mp4"))


def test_a_batched_policy_call_acts_for_each_env_as_a_call_of_its_own(trained):
    """The batch's closed loops share nothing: env i's actions are those of a policy that sees env i alone (to
    the float rounding of a batched matmul, about 1e-8 m)."""
    import copy

    from stirfry_datasets.record import task_string
    from stirfry_eval.methods import METHODS, Actor
    from stirfry_tasks.rollout import RolloutBatch

    contents, seeds, steps = [("rice", 40), ("vegetables", 30)], [3, 4], 220  # three cycles before the first round
    languages = [task_string(m) for m, _ in contents]
    batched = Actor(METHODS["closed_loop"], str(trained), None, (), None, steps, languages)
    alone = []
    for language in languages:
        actor = Actor(METHODS["closed_loop"], str(trained), None, (), None, steps, [language])
        actor.policy = copy.deepcopy(actor.policy)  # the cached policy is the batched actor's
        alone.append(actor)
    for actor in (batched, *alone):
        actor.reset(seeds[0])
    with RolloutBatch(contents, camera_size=64, max_episode_steps=steps) as batch:
        observations, _ = batch.reset(seeds, target_displacement=0.3)
        for t in range(steps):
            actions = batched(t, observations)
            for i, actor in enumerate(alone):
                np.testing.assert_allclose(actions[i], actor(t, [observations[i]])[0], atol=1e-6, err_msg=f"step {t}")
            observations, _ = batch.step(actions)
    assert [len(batched.policy.feedback_rounds(i)) for i in range(2)] == [len(a.policy.feedback_rounds(0)) for a in alone]
    assert len(alone[0].policy.feedback_rounds(0)) > 0  # the loops observed and adjusted within the test


def test_act_baseline_trains_and_evaluates_on_stirfry(dataset, tmp_path):
    """Stock ACT trains on a stirfry-data dataset (its camera video, state and actions) and lerobot-eval runs it."""
    run([BIN / "lerobot-train", "--policy.type=act", "--dataset.repo_id=local/stirfry", f"--dataset.root={dataset}",
         "--steps=2", f"--output_dir={tmp_path / 'act'}", "--save_freq=2", "--policy.push_to_hub=false",
         "--policy.pretrained_backbone_weights=null", "--policy.dim_model=64", "--policy.dim_feedforward=128",
         "--policy.n_encoder_layers=1", "--policy.chunk_size=10", "--policy.n_action_steps=10", *COMMON])
    run([BIN / "lerobot-eval", f"--policy.path={tmp_path / 'act/checkpoints/last/pretrained_model'}",
         "--env.type=stirfry", "--env.episode_length=20", "--env.num_particles=40", "--env.image_size=64",
         "--eval.n_episodes=1", "--eval.batch_size=1", "--policy.device=cpu", f"--output_dir={tmp_path / 'eval'}"])
    assert json.loads((tmp_path / "eval" / "eval_info.json").read_text())["overall"]["n_episodes"] == 1


def test_accelerate_launch_two_cpu_processes(dataset, tmp_path):
    run([BIN / "accelerate", "launch", "--num_processes", "2", "--cpu", BIN / "lerobot-train",
         "--policy.type=structured_transformer", "--dataset.repo_id=local/stirfry", f"--dataset.root={dataset}",
         "--steps=3", f"--output_dir={tmp_path / 'acc'}", "--save_freq=3", *TINY, *COMMON])
    assert (tmp_path / "acc" / "checkpoints" / "last" / "pretrained_model" / "model.safetensors").exists()


def test_dataset_without_phase_is_refused_with_a_clear_error(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    pose = dict(dtype="float32", shape=(12,), names=None)
    ds = LeRobotDataset.create("local/nophase", 50, {"observation.state": pose, "action": pose},
                               root=tmp_path / "nophase", use_videos=False)
    for _ in range(40):
        ds.add_frame({"observation.state": np.zeros(12, np.float32), "action": np.zeros(12, np.float32), "task": "x"})
    ds.save_episode()
    ds.finalize()
    out = subprocess.run([BIN / "lerobot-train", "--policy.type=structured_transformer", "--dataset.repo_id=local/nophase",
                          f"--dataset.root={tmp_path / 'nophase'}", "--steps=1", f"--output_dir={tmp_path / 'o'}",
                          *TINY, *COMMON], capture_output=True, text=True, timeout=300)
    assert out.returncode != 0 and "no `phase` feature" in out.stderr


def test_processor_requires_stats():
    from lerobot.configs.types import FeatureType, PolicyFeature

    from stirfry_policy.structured_transformer.configuration_structured_transformer import StructuredTransformerConfig
    from stirfry_policy.structured_transformer.processor_structured_transformer import (
        make_structured_transformer_pre_post_processors)

    cfg = StructuredTransformerConfig(input_features={"observation.state": PolicyFeature(FeatureType.STATE, (12,))},
                                      output_features={"action": PolicyFeature(FeatureType.ACTION, (12,))}, device="cpu")
    with pytest.raises(ValueError, match="lack"):
        make_structured_transformer_pre_post_processors(cfg, dataset_stats={"action": {}})
