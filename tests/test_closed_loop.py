"""The closed loop inside the policy: per-cycle measurement, the push update rule, replanning, bad frames."""

import numpy as np
import pytest
import torch

from stirfry_policy.dmp import CycleAdjustment, StirFryLeader
from stirfry_policy.feedback import (NO_PORTION_TARGET, PortionTarget, PushController, cycle_maxima, cycle_windows,
                                     fit_portion_target)
from stirfry_policy.structured_transformer.features import FOLLOWER, LEADER
from stirfry_policy.structured_transformer.leader_data import Demonstrations, spatula_in_wok_frame_stats
from stirfry_policy.structured_transformer.modeling_structured_transformer import StructuredTransformerPolicy
from stirfry_datasets.demonstrator import sample_demo
from test_coordination import DT, tiny_config
from stirfry_policy.vision import measure
from test_vision import synthetic_frame


def test_cycle_windows_trail_each_cycle_by_the_peak_lag():
    cycle = np.repeat([0, 1, 2, 3], [10, 50, 50, 50])
    windows = cycle_windows(cycle, lag=0.4)
    assert windows == {1: slice(30, 80), 2: slice(80, 130)}  # cycle 3's window would run past the end
    delta = np.zeros(160)
    delta[75], delta[100] = 0.3, np.nan
    assert cycle_maxima(delta, cycle, lag=0.4) == {1: 0.3, 2: 0.0}


@pytest.mark.parametrize("slope", [1.5, 2.7, 5.0])
def test_push_controller_reaches_the_target_of_a_linear_content_within_three_rounds(slope):
    controller = PushController(target=0.35)
    content = lambda push: 0.35 + slope * (push - 0.03)  # noqa: E731  reacts `slope` per metre; needs +0.03 m
    changes = 0
    for _ in range(6):
        before = controller.push
        changes += controller.update(content(before)) != before
    assert changes <= 3
    assert abs(content(controller.push) - 0.35) <= controller.deadband  # settled inside the dead band


@pytest.mark.parametrize("slope", [1.5, 2.7, 4.0])
def test_a_damped_approach_from_below_settles_without_overshooting(slope):
    controller = PushController(target=0.35, sensitivity=2.7, raise_gain=0.6, push=-0.03)
    content = lambda push: 0.25 + slope * (push + 0.03)  # noqa: E731  starts 0.10 below the target
    seen = []
    for _ in range(8):
        seen.append(content(controller.push))
        controller.update(seen[-1])
    assert max(seen) <= 0.35 + controller.deadband  # undamped (raise_gain 1), slope 4.0 would reach 0.40
    assert abs(seen[-1] - 0.35) <= controller.deadband


def test_only_the_steps_that_raise_the_displacement_are_damped():
    assert PushController(target=0.40, raise_gain=0.6).update(0.30) == pytest.approx(0.6 * 0.10 / 2.7)
    assert PushController(target=0.40, raise_gain=0.6).update(0.45) == pytest.approx(-0.05 / 2.7)


def test_push_controller_steps_are_bounded():
    controller = PushController(target=0.9, max_step=0.04, push_range=(-0.06, 0.05))
    pushes = [controller.update(0.1) for _ in range(4)]
    assert pushes[0] == pytest.approx(0.04) and max(pushes) == pytest.approx(0.05)


def test_a_wrong_signed_secant_keeps_the_prior_slope():
    controller = PushController(target=0.40, sensitivity=2.7, deadband=0.02, push=0.011)
    controller.update(0.33)                   # below: push up
    controller.push = 0.004                   # a round later, a smaller push...
    push = controller.update(0.435)           # ...measured higher than the bigger one (noise, lag)
    assert push == pytest.approx(0.004 + (0.40 - 0.435) / 2.7)  # the prior's step, not the clipped secant's


def test_the_reach_guard_lowers_the_push_when_the_content_goes_past_the_demonstrated_envelope():
    raised = PushController(target=0.40, push=0.02).update(0.30)
    assert raised > 0.02  # below the target: the displacement alone asks for more push
    assert PushController(target=0.40, push=0.02).update(0.30, reach_excess=0.05) == pytest.approx(0.02 - 0.05 / 2.7)
    assert PushController(target=0.40, push=0.02).update(0.41, reach_excess=0.03) == pytest.approx(0.02 - 0.03 / 2.7)
    assert PushController(target=0.40, push=0.02).update(0.41, reach_excess=-0.1) == 0.02  # within it: the dead band
    assert PushController(target=0.40, push=0.02).update(0.30, reach_excess=-0.1) == raised
    assert PushController(target=0.40, push=0.02).update(0.30, reach_excess=0.5) == pytest.approx(0.02 - 0.04)  # max_step


def test_the_portion_target_keeps_a_slope_the_demonstrations_show_and_drops_one_they_do_not():
    rng = np.random.default_rng(0)
    cues = [0.13, 0.20, 0.28, 0.35, 0.41, 0.47]
    shown = [[0.40 - 0.3 * c + e for e in rng.normal(0, 0.005, 3)] for c in cues]
    fit = fit_portion_target(cues, shown)
    assert fit.p_value < 0.01 and fit.slope == fit.fitted_slope == pytest.approx(-0.3, abs=0.05)
    assert fit.demonstrations == 6 and (fit.cue_low, fit.cue_high) == (0.13, 0.47)
    assert fit.offset(fit.cue_mean) == 0.0  # the line meets the constant target at the demonstrations' mean cue
    assert fit.offset(0.41) == pytest.approx(fit.slope * (0.41 - fit.cue_mean))
    assert fit.offset(0.9) == fit.offset(0.47) and fit.offset(0.0) == fit.offset(0.13)  # held in the shown range
    assert fit.offset(None) == 0.0 and PortionTarget.from_array(fit.to_array()) == fit
    # the cook's spread, not the portion: the slope fitted but not kept (the portion recipe's demonstrations
    # give p = 0.87, benchmarks/portion_target.py)
    spread = [[0.30 + e] for e in rng.normal(0, 0.05, 6)]
    noisy = fit_portion_target(cues, spread)
    assert noisy.p_value > 0.05 and noisy.fitted_slope != 0.0 and noisy.slope == 0.0 and noisy.offset(0.47) == 0.0
    for few in (fit_portion_target(cues[:2], shown[:2]), fit_portion_target([0.2] * 4, shown[:4])):
        assert few.slope == 0.0 and np.isnan(few.p_value)  # nothing to test a slope with
    with pytest.raises(ValueError, match="one cue and at least one cycle maximum"):
        fit_portion_target(cues, shown[:5])
    assert NO_PORTION_TARGET.offset(0.3) == 0.0


def closed_loop_policy(target=0.4, margin=0.0, **config):
    """The loop aims at `target - margin` (margin 0: at the target, the update rule alone under test)."""
    demo = sample_demo(0)
    stats = {"mean": demo.actions.mean(0), "std": demo.actions.std(0)}
    policy = StructuredTransformerPolicy(tiny_config(plan_cycles=12, target_margin=margin, **config),
                                         dataset_stats={"action": stats, "observation.state": stats})
    policy.set_leader(StirFryLeader.fit([demo.left], [demo.phase], DT))
    policy.set_wok_frame_stats(*spatula_in_wok_frame_stats(Demonstrations([demo.actions], [demo.phase], [True])))
    policy.set_target(target, target)
    return policy, demo


def run_episode(policy, demo, content, steps):
    """A stand-in plant: the frame shows the content displaced by content(t, push of the cycle being scored,
    push of the cycle before it)."""
    policy.reset()
    state = torch.tensor((demo.actions[0] - policy.state_mean.numpy()) / policy.state_std.numpy(), dtype=torch.float32)[None]
    lefts = []
    for t in range(steps):
        loop = policy.closed_loops[0] if policy.closed_loops else None
        scored = next((k for k, w in loop.windows.items() if w.start <= t < w.stop), None) if loop else None
        push = loop.schedule[scored - 1].push if scored else policy.config.initial_push
        previous = loop.schedule[scored - 2].push if scored and scored > 1 else policy.config.initial_push
        frame = content(t, push, previous)
        image = torch.tensor(frame, dtype=torch.float32).permute(2, 0, 1)[None] / 255
        action = policy.select_action({"observation.state": state, "observation.images.top": image})
        lefts.append(policy.action_normaliser.unnormalise(action[0, LEADER].double(), LEADER).numpy())
    return np.stack(lefts)


@pytest.mark.parametrize("margin", [0.0, 0.05])
def test_closed_loop_adjusts_the_push_until_the_camera_sees_the_target(margin):
    policy, demo = closed_loop_policy(target=0.4, margin=margin)
    aim, start = 0.4 - margin, policy.config.initial_push
    # 0.10 below the target at the first push, as the least flowing contents are in StirFry-v1
    linear = lambda t, push, _: synthetic_frame(content_offset=(0.30 + 3.5 * (push - start), 0.0))  # noqa: E731
    lefts = run_episode(policy, demo, linear, steps=len(policy.leader.rollout(12)[0]))
    log = policy.feedback_rounds(0)
    changes = [r for r in log if r.changed]
    assert 1 <= len(changes) <= 3, log
    assert abs(log[-1].measured - aim) <= 0.03, log
    assert log[-1].push == pytest.approx(start + (aim - 0.30) / 3.5, abs=0.01)  # +0.029 m for the target
    # the executed wok motion stays continuous across every replanning: no step larger than those of a plan
    # run with the final push from the start; and the forward travel grew by the adjustment
    nominal = policy.leader.rollout(12, start=demo.actions[0, :6])[0][:, 0]
    final = policy.leader.rollout(12, CycleAdjustment(push=log[-1].push), start=demo.actions[0, :6])[0][:, 0]
    assert np.abs(np.diff(lefts[:, 0])).max() <= 1.05 * np.abs(np.diff(final)).max()
    assert lefts[:, 0].max() - nominal.max() == pytest.approx(log[-1].push, abs=0.005)


@pytest.mark.parametrize("guard", [False, True])
def test_the_closed_loop_keeps_the_content_within_the_demonstrated_reach(guard):
    policy, demo = closed_loop_policy(target=0.4, reach_guard=guard)
    start = policy.config.initial_push
    # the content (a disc 0.35 of the rim's radius) moves toward the front rim, up the image, with the push:
    # the target asks for +0.029 m, but past +0.014 m it reaches farther than the demonstrations did
    policy.set_reach_limit(0.35 + 0.30 + 3.5 * 0.014, 1.0)
    forward = lambda t, push, _: synthetic_frame(content_offset=(0.0, -(0.30 + 3.5 * (push - start))))  # noqa: E731
    run_episode(policy, demo, forward, steps=len(policy.leader.rollout(12)[0]))
    log = policy.feedback_rounds(0)
    assert all(r.reach is not None and r.reach[0] > r.reach[1] for r in log)  # it reaches toward the front
    if guard:
        assert any(r.reach_excess > 0 for r in log) and log[-1].push <= start + 0.014 + 0.005, log
    else:
        assert all(r.reach_excess is None for r in log) and log[-1].push == pytest.approx(start + 0.1 / 3.5, abs=0.01)


@pytest.mark.parametrize("use", [True, False])
def test_the_closed_loop_aims_at_the_target_of_the_portion_it_sees_at_rest(use):
    policy, demo = closed_loop_policy(target=0.4, portion_target=use)
    start, radius = policy.config.initial_push, 0.45  # a fuller wok than the demonstrations' mean cue of 0.13
    policy.set_portion_target(PortionTarget(-0.5, -0.5, 0.001, 0.13, 0.05, 0.30, 6))
    cue = measure(synthetic_frame(content_radius=radius)).coverage
    aim = 0.4 - 0.5 * (min(cue, 0.30) - 0.13) if use else 0.4
    linear = lambda t, push, _: synthetic_frame(content_offset=(0.30 + 3.5 * (push - start), 0.0),  # noqa: E731
                                                content_radius=radius)
    run_episode(policy, demo, linear, steps=len(policy.leader.rollout(12)[0]))
    log = policy.feedback_rounds(0)
    assert all(r.portion_cue == pytest.approx(cue, abs=0.01) and r.target == pytest.approx(aim, abs=0.002)
               for r in log), log
    assert abs(log[-1].measured - aim) <= 0.03 and log[-1].push == pytest.approx(start + (aim - 0.30) / 3.5, abs=0.01)


def test_a_content_that_settles_a_cycle_late_is_not_overcorrected():
    policy, demo = closed_loop_policy(target=0.4)
    # the first cycle with a new push still shows the old one (a content that settles a cycle late)
    lagging = lambda t, push, previous: synthetic_frame(  # noqa: E731  needs +0.02 m
        content_offset=(0.4 + 3.5 * (previous - 0.02), 0.0))
    run_episode(policy, demo, lagging, steps=len(policy.leader.rollout(12)[0]))
    pushes = [r.push for r in policy.feedback_rounds(0)]
    assert max(pushes) <= 0.02 + 0.01, policy.feedback_rounds(0)  # no overshoot past what the content needs
    assert pushes[-1] == pytest.approx(0.02, abs=0.01)


def test_rounds_average_the_cycles_run_with_the_same_push_instead_of_chasing_noise():
    policy, demo = closed_loop_policy(target=0.4)
    windows = cycle_windows(policy.leader.rollout(12)[2])
    noisy_cycle, outlier = 9, 0.035  # one cycle beyond the 0.02 dead band, after the push has settled
    scored = lambda t: next((k for k, w in windows.items() if w.start <= t < w.stop), None)  # noqa: E731
    start = policy.config.initial_push
    content = lambda t, push, _: synthetic_frame(content_offset=(  # noqa: E731  needs +0.029 m
        0.30 + 3.5 * (push - start) + outlier * (scored(t) == noisy_cycle), 0.0))
    run_episode(policy, demo, content, steps=len(policy.leader.rollout(12)[0]))
    log = policy.feedback_rounds(0)
    noisy_round = next(r for r in log if r.cycle == noisy_cycle)
    settled = log[log.index(noisy_round) - 1]
    assert not settled.changed and noisy_round.cycles_averaged >= 2, log
    assert noisy_round.measured == pytest.approx(settled.measured + outlier / noisy_round.cycles_averaged, abs=0.005)
    assert not any(r.changed for r in log[log.index(noisy_round):]), log  # the outlier alone would have moved it
    assert log[-1].push == pytest.approx(start + 0.029, abs=0.006)  # inside the dead band of it


def test_frames_without_the_wok_hold_the_push_and_are_flagged():
    policy, demo = closed_loop_policy(target=0.4)
    blind = lambda t, push, _: np.zeros((96, 96, 3), np.uint8)  # noqa: E731  lens covered all episode
    lefts = run_episode(policy, demo, blind, steps=len(policy.leader.rollout(12)[0]))
    log = policy.feedback_rounds(0)
    assert log and all(r.measured is None and not r.changed for r in log)
    assert log[-1].flagged_frames > 0
    held = policy.leader.rollout(12, CycleAdjustment(push=policy.config.initial_push), start=demo.actions[0, :6])[0]
    np.testing.assert_allclose(lefts, held, atol=1e-6)  # float32 actions


def test_spatula_clearance_raises_the_commanded_spatula_and_nothing_else():
    policy, demo = closed_loop_policy()
    policy.config.feedback = False
    state = torch.tensor((demo.actions[0] - policy.state_mean.numpy()) / policy.state_std.numpy(), dtype=torch.float32)[None]

    def spatula(clearance):
        policy.config.spatula_clearance = clearance
        policy.reset()
        actions = torch.cat([policy.select_action({"observation.state": state}) for _ in range(40)])
        return policy.action_normaliser.unnormalise(actions[:, FOLLOWER].double(), FOLLOWER).numpy()

    lifted, demonstrated = spatula(0.02), spatula(0.0)
    # the follower reads its own un-lifted history, so every step differs by the lift alone
    np.testing.assert_allclose(lifted - demonstrated, np.tile([0, 0, 0.02, 0, 0, 0], (40, 1)), atol=1e-5)
    with pytest.raises(ValueError, match="driven into the wok"):
        tiny_config(spatula_clearance=-0.01)


def test_the_commanded_blade_height_is_kept_within_the_demonstrated_band_of_its_phase():
    """A band of 8 to 4 mm below the bowl in every phase but the tilt (c), where the blade is lifted 1 to 2 cm:
    a follower commanded 3 cm into the bowl, or 5 cm above it, is moved into the band of each step's phase in
    the leader's plan; one inside it is left alone; a band that does not lower leaves the one above alone; with the
    band off the follower's pose goes out as it is."""
    from stirfry_tasks.agents import blade_height_above_bowl
    from stirfry_tasks.motions import PHASES

    policy, demo = closed_loop_policy()
    policy.config.feedback = False
    band = np.tile([-0.008, -0.004], (len(PHASES), 10, 1))
    band[PHASES.index("c")] = [0.01, 0.02]
    policy.set_blade_band(band)
    state = torch.tensor((demo.actions[0] - policy.state_mean.numpy()) / policy.state_std.numpy(), dtype=torch.float32)[None]
    policy.select_action({"observation.state": state})  # the episode's leader loop and its plan
    loop = policy.closed_loops[0]
    steps = range(min(len(demo.actions), len(loop.plan)))
    phases = np.array([loop.phase_at(t)[0] for t in steps])
    assert set(phases) == set(range(len(PHASES)))  # every phase is tried
    spatula = demo.actions[:len(steps), FOLLOWER]

    def commanded(poses: np.ndarray) -> np.ndarray:
        out = []
        for t, pose in zip(steps, poses):
            kept = policy.commanded_spatula(torch.as_tensor(loop.pose(t))[None], torch.as_tensor(pose)[None], t)
            out.append(kept[0].numpy())
        return np.array(out)

    heights = lambda poses: np.array([blade_height_above_bowl(loop.pose(t), s) for t, s in zip(steps, poses)])  # noqa: E731
    for dz, edge in ((-0.03, 0), (0.05, 1)):
        moved = commanded(spatula + [0, 0, dz, 0, 0, 0])
        np.testing.assert_allclose(heights(moved), band[phases, 0, edge], atol=1e-6)  # onto the band's edge
        np.testing.assert_allclose(moved[:, 3:], spatula[:, 3:], atol=1e-9)  # its turn kept
    inside = commanded(spatula + [0, 0, -0.03, 0, 0, 0])
    np.testing.assert_allclose(commanded(inside), inside, atol=1e-9)
    policy.config.blade_band_lowers = False  # the safety filter: raised onto the bottom, never lowered
    np.testing.assert_allclose(heights(commanded(spatula + [0, 0, -0.03, 0, 0, 0])), band[phases, 0, 0], atol=1e-6)
    above = spatula + [0, 0, 0.05, 0, 0, 0]
    np.testing.assert_allclose(commanded(above), above, atol=1e-9)
    policy.config.blade_band = False
    assert heights(commanded(spatula + [0, 0, -0.03, 0, 0, 0])).max() < -0.01  # off: into the bowl as commanded


def test_the_band_moves_smoothly_between_the_centres_of_its_bins_and_holds_at_a_phase_s_ends():
    """Bounds stepping by 1 mm a bin: at a bin's centre the band is that bin's, halfway between two centres (a bin's
    edge) it is their mean, over the first and last half bin it holds; a bin with no demonstrated step is not
    blended; unsmoothed, the band is the progress's own bin."""
    from stirfry_policy.structured_transformer.leader_data import BAND_BINS, band_at

    band = np.zeros((2, BAND_BINS, 2))
    band[0, :, 0] = -0.001 * np.arange(BAND_BINS)
    band[0, :, 1] = band[0, :, 0] + 0.004
    band[1, 3] = (-np.inf, np.inf)
    centre = lambda i: (i + 0.5) / BAND_BINS  # noqa: E731
    for i in range(BAND_BINS):
        np.testing.assert_allclose(band_at(band, 0, centre(i)), band[0, i])
    np.testing.assert_allclose(band_at(band, 0, 0.4), (band[0, 3] + band[0, 4]) / 2)  # the edge of bins 3 and 4
    np.testing.assert_allclose(band_at(band, 0, 0.4, smooth=False), band[0, 4])
    np.testing.assert_allclose(band_at(band, 0, 0.01), band[0, 0])
    np.testing.assert_allclose(band_at(band, 0, 1.0), band[0, -1])
    progress = np.linspace(0.001, 1.0, 1000)
    smooth = np.abs(np.diff([band_at(band, 0, p)[0] for p in progress])).max()
    stepped = np.abs(np.diff([band_at(band, 0, p, False)[0] for p in progress])).max()
    assert smooth < 1.1e-5 and stepped > 0.001 - 1e-9  # 1 mm a bin over 100 grid steps, against 1 mm in one
    np.testing.assert_array_equal(band_at(band, 1, 0.38), band[1, 3])  # next to the empty bin: its own bounds
    np.testing.assert_array_equal(band_at(band, 1, 0.42), band[1, 4])


def test_closed_loop_without_a_camera_says_how_to_run_open_loop():
    policy, demo = closed_loop_policy()
    with pytest.raises(ValueError, match="feedback=false"):
        policy.select_action({"observation.state": torch.zeros(1, 12)})
    policy.config.feedback = False
    policy.reset()
    assert policy.select_action({"observation.state": torch.zeros(1, 12)}).shape == (1, 12)


def test_stirfry_eval_set_overrides_config_numbers_and_rejects_unknown_fields(capsys):
    import argparse

    from stirfry_eval.cli import parse_overrides

    parser = argparse.ArgumentParser(prog="stirfry-eval")
    assert parse_overrides(parser, ["initial_push=-0.02", "raise_gain=1"]) == (("initial_push", -0.02), ("raise_gain", 1.0))
    for bad, message in (("no_such_field=1", "not a structured_transformer config field"), ("raise_gain=fast", "not a number")):
        with pytest.raises(SystemExit):
            parse_overrides(parser, [bad])
        assert message in capsys.readouterr().err


def test_stirfry_eval_scores_an_episode_and_counts_unreached_steps():
    from stirfry_eval.cases import EvalCase
    from stirfry_eval.running import EpisodeRun
    from stirfry_eval.scoring import score, summarise

    steps = 20
    spatula = np.zeros((steps, 6))
    wok = np.zeros((steps, 6))
    wok[10:, 0] = 0.002 * np.arange(10)  # at rest for 10 steps, then forward at 0.1 m/s (phase b)
    series = dict(displacement=[0.4] * steps, vision=[0.41, np.nan], frame_displacement=[0.4, 0.4],
                  commanded_spatula=list(spatula), achieved_spatula=list(spatula), achieved_wok=list(wok),
                  force=[0.0] * 15 + [4.0] * 5,
                  success=[False] * 10 + [True] * 10, spill=[0] * steps, cycle=[3] * steps,
                  unreached=[False] * 17 + [True] * 3)
    quality = dict(heat_exposure_cv=0.5, heat_touched_recent=0.8, heat_longest_contact_s=2.0, mixing_index=0.3)
    exits = np.array([[0.17, 0.01, -0.01], [0.02, -0.18, -0.01], [0.01, -0.17, 0.0]])  # front, spatula side twice
    ep = EpisodeRun("open_loop", EvalCase(0, "rice", 200, 7), [0.39, 0.42], 0, [], series, quality=quality,
                    spill_exits=exits)
    row = score(ep, target=0.4, pose_range=(np.zeros(6) - 1, np.ones(6)))
    assert row["success"] and row["rounds_to_success"] == 0 and row["unreached_steps"] == 3
    assert row["spatula_contact_share"] == 0.25 and row["peak_spatula_wok_force_N"] == 4.0 and row["mixing_index"] == 0.3
    # by phase: no contact at rest, contact in 5 of the push's steps (the smoothing blurs the start by 2 steps)
    assert row["spatula_contact_share_a"] == 0.0 and row["spatula_contact_share_b"] == pytest.approx(5 / 12, abs=0.1)
    assert row["spatula_contact_share_c"] is None and row["spatula_contact_share_d"] is None
    assert row["final_abs_error"] == pytest.approx(0.015) and row["vision_mae"] == pytest.approx(0.01)
    summary = summarise([row, {**row, "success": False, "unreached_steps": 0}])
    assert summary["success_pc"] == 50.0 and summary["unreached_steps"] == 3
    assert summary["spatula_contact_share"] == 0.25 and summary["heat_exposure_cv"] == 0.5
    assert row["spilled_by_side"] == dict(front=1, spatula_side=2, back=0, far_side=0)
    assert summary["spilled_by_side"] == dict(front=2, spatula_side=4, back=0, far_side=0)


def test_stirfry_eval_reports_success_and_spill_by_portion_bin_and_by_material():
    from stirfry_eval.cases import sample_cases
    from stirfry_eval.scoring import portion_bin, summarise

    assert [portion_bin(g) for g in (100, 149.9, 150, 250, 319, 320, 400)] == \
        ["<0.75x", "<0.75x", "0.75-1.25x", "1.25-1.6x", "1.25-1.6x", ">=1.6x", ">=1.6x"]
    cases = sample_cases(6, 0, (100, 400))
    assert all(100 <= c.grains <= 400 for c in cases) and len({c.grains for c in cases}) == 6
    rows = [dict(content=m, portion_grains=g, success=ok, spilled_particles=spill, **{"final_abs_error": 0.0})
            for m, g, ok, spill in (("rice", 100, True, 0), ("sauce", 390, False, 3), ("sauce", 330, True, 0),
                                     ("rice", 200, True, 0))]
    rows = [dict(r, rounds_to_success=0, success_within_3_rounds=r["success"], peak_spatula_wok_force_N=1.0)
            for r in rows]
    summary = summarise(rows)
    assert list(summary["by_portion_bin"]) == ["<0.75x", "0.75-1.25x", ">=1.6x"]  # in order, empty bins left out
    full = summary["by_portion_bin"][">=1.6x"]
    assert full["episodes"] == 2 and full["success_pc"] == 50.0 and full["spill_episodes_pc"] == 50.0
    assert full["success_pc_ci95"][0] < 50 < full["success_pc_ci95"][1]
    assert summary["by_content"]["sauce"]["spill_episodes_pc"] == 50.0 and summary["by_content"]["rice"]["success_pc"] == 100.0


def test_stirfry_eval_keeps_rows_of_other_methods_only_from_the_same_checkpoint(tmp_path):
    import json

    from stirfry_eval.methods import checkpoint_fingerprint
    from stirfry_eval.results import previous_rows

    for name, tag in (("a", b"1"), ("b", b"2")):
        (tmp_path / name).mkdir()
        (tmp_path / name / "config.json").write_text("{}")
        (tmp_path / name / "model.safetensors").write_bytes(tag)
    first, second = checkpoint_fingerprint(tmp_path / "a"), checkpoint_fingerprint(tmp_path / "b")
    assert first != second and len(first) == 12
    setup = dict(seed=0, contents=2, policy_sha256=first)
    path = tmp_path / "closed_loop.json"
    path.write_text(json.dumps(dict(setup, commit="c0", commands=["stirfry-eval --methods closed_loop_parked"],
                                    episodes={"closed_loop": [{"success": False}], "closed_loop_parked": [{"success": True}]})))
    kept, commands = previous_rows(path, setup, ["closed_loop"])
    assert kept == {"closed_loop_parked": [{"success": True, "from_commit": "c0"}]}
    assert commands == ["stirfry-eval --methods closed_loop_parked"]
    assert previous_rows(path, {**setup, "policy_sha256": second}, ["closed_loop"]) == ({}, [])


def test_old_results_files_read_under_the_new_field_names(tmp_path):
    """A results file written before the rename: an episode's `max_spatula_wok_force_N` is its peak, a summary's
    the mean of its episodes' peaks; both read under the names that say so, and a new name is never overwritten."""
    import json

    from stirfry_eval.results import read_table

    old = dict(methods={"closed_loop": {"max_spatula_wok_force_N": 9.6, "peak_spatula_wok_force_N": 11.6}},
               episodes={"closed_loop": [{"max_spatula_wok_force_N": 11.6}, {"peak_spatula_wok_force_N": 3.0,
                                                                             "max_spatula_wok_force_N": 99.0}]})
    path = tmp_path / "old.json"
    path.write_text(json.dumps(old))
    table = read_table(path)
    assert table["methods"]["closed_loop"] == {"mean_episode_peak_spatula_wok_force_N": 9.6,
                                               "peak_spatula_wok_force_N": 11.6}
    assert table["episodes"]["closed_loop"] == [{"peak_spatula_wok_force_N": 11.6}, {"peak_spatula_wok_force_N": 3.0}]


def test_stirfry_eval_refuses_a_portion_the_wok_cannot_hold(tmp_path, capsys):
    from stirfry_eval.cli import main
    from stirfry_tasks.portions import wok_capacity_grains

    for portion in (("250", "150"), ("100", str(wok_capacity_grains() + 1))):
        with pytest.raises(SystemExit):
            main(["--policy", str(tmp_path), "--dataset", str(tmp_path), "--portion", *portion])
        assert f"give LOW <= HIGH within 1..{wok_capacity_grains()}" in capsys.readouterr().err


def test_stirfry_eval_refuses_a_batch_it_cannot_run(tmp_path, capsys):
    from stirfry_eval.cli import main

    for extra, message in ((["--num-envs", "0"], "--num-envs 0: give a number of contents >= 1"),
                           (["--task", "WokServe-v1", "--num-envs", "2"], "--num-envs and --sim-backend are StirFry-v1's")):
        with pytest.raises(SystemExit):
            main(["--policy", str(tmp_path), "--dataset", str(tmp_path), *extra])
        assert message in capsys.readouterr().err
    if not torch.cuda.is_available():
        with pytest.raises(SystemExit):
            main(["--policy", str(tmp_path), "--dataset", str(tmp_path), "--sim-backend", "physx_cuda"])
        assert "--sim-backend physx_cuda needs a CUDA GPU" in capsys.readouterr().err


def test_a_gpu_batch_of_contents_shares_material_and_portion_and_a_batch_of_one_is_today_s_draw():
    from stirfry_eval.cases import batches, sample_cases

    alone = sample_cases(7, 3, (100, 300))
    assert sample_cases(7, 3, (100, 300), batch=1) == alone
    assert len({(c.material, c.particles) for c in alone}) == 7  # every content its own
    grouped = sample_cases(7, 3, (100, 300), batch=3)
    assert [c.seed for c in grouped] == [c.seed for c in alone]  # each env still draws its own physics
    assert [[(c.material, c.particles) for c in b] for b in batches(grouped, 3, shared=True)] == [
        [(m, n)] * k for (m, n), k in zip([(c.material, c.particles) for c in grouped[::3]], (3, 3, 1))]
    assert [len(b) for b in batches(alone, 3, shared=False)] == [3, 3, 1]  # the CPU batches any contents
    assert [len(b) for b in batches(alone, 3, shared=True)] == [1] * 7  # a resumed GPU run keeps batches uniform


def test_a_batch_the_simulation_cannot_hold_is_refused_before_any_env_is_made():
    from stirfry_tasks.rollout import RolloutBatch, TaskRollout

    with pytest.raises(ValueError, match="ManiSkill's CPU simulation holds one env"):
        TaskRollout(num_envs=2)
    with pytest.raises(ValueError, match="choose one of"):
        TaskRollout(sim_backend="physx_gpu")
    with pytest.raises(ValueError, match="a GPU batch holds one material and particle count"):
        RolloutBatch([("rice", 200), ("sauce", 200)], sim_backend="physx_cuda")


def test_the_demo_replay_repeats_whole_cycles_without_a_step_at_the_wrap(monkeypatch, tmp_path):
    """The recording ends inside its last cycle and its first cycle starts from rest: the replay plays the head and
    the first cycle once, then repeats the cycles from the second to the one before the last, so that each wrap
    turns the blade no more than the recording does from one of its cycles into the next."""
    import stirfry_datasets.record as record
    from stirfry_eval.methods import replay_actions

    demo = sample_demo(0, n_cycles=4)
    actions, cycle = demo.actions, demo.cycle
    monkeypatch.setattr(record, "read_splits", lambda root: {
        "splits": {"train": [0]}, "episodes": [{"episode_index": 0, "scale": 1.0}]})
    monkeypatch.setattr(record, "read_episodes", lambda root, cols: {0: {"action": actions, "cycle": cycle[:, None]}})
    replay_actions.cache_clear()
    replayed = replay_actions(tmp_path, 3 * len(actions))
    replay_actions.cache_clear()
    assert len(replayed) == 3 * len(actions)
    played_once = int(np.sum(cycle <= 1))
    np.testing.assert_array_equal(replayed[:played_once], actions[:played_once])
    loop = actions[(cycle >= 2) & (cycle < 4)]
    np.testing.assert_array_equal(replayed[played_once:played_once + 2 * len(loop)], np.concatenate([loop, loop]))

    # each wrap turns the blade no more than the recording does from one of its cycles into the next (the old wrap,
    # from the last cycle back to the first, turned it 0.095 rad in a step: a 50 N strike on the bowl)
    turn = lambda a, i: np.abs(a[i + 1, 9:12] - a[i, 9:12]).max()  # noqa: E731
    boundaries = np.flatnonzero(np.diff(cycle) > 0)
    own = max(turn(actions, i) for i in boundaries if cycle[i] >= 1)
    wraps = [played_once + k * len(loop) - 1 for k in range(1, 3)]
    assert max(turn(replayed, i) for i in wraps) <= own
    last_to_first = np.abs(actions[cycle == 1][0, 9:12] - actions[cycle == 4][-1, 9:12]).max()
    assert last_to_first > 2 * own  # what the assertion above would catch
