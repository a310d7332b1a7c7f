"""DMP leader, soft-DTW, nDTW and the Structured-Transformer network (no simulator)."""

import numpy as np
import pytest
import torch
from lerobot.configs.types import FeatureType, PolicyFeature

from stirfry_policy.dmp import DMP, CycleAdjustment, StirFryLeader
from stirfry_policy.metrics import aligned_rmse, ndtw
from stirfry_policy.soft_dtw import soft_dtw
from stirfry_policy.structured_transformer.configuration_structured_transformer import StructuredTransformerConfig
from stirfry_policy.structured_transformer.inference import IncrementalFollower
from stirfry_policy.structured_transformer.leader_data import Demonstrations, spatula_in_wok_frame_stats
from stirfry_policy.structured_transformer.modeling_structured_transformer import StructuredTransformerPolicy
from stirfry_policy.structured_transformer.network import StructuredTransformer, write_window
from stirfry_datasets.demonstrator import sample_demo
from stirfry_tasks.motions import CycleShape, wok_trajectory

DT = 0.02


def tiny_config(**kw):
    kw.setdefault("input_features", {"observation.state": PolicyFeature(FeatureType.STATE, (12,))})
    kw.setdefault("output_features", {"action": PolicyFeature(FeatureType.ACTION, (12,))})
    return StructuredTransformerConfig(hidden_dim=24, n_heads=2, feedforward_dim=48, n_encoder_layers=1,
                                       n_decoder_layers=2, context=16, dropout=0.0, device="cpu", **kw)


LAYOUTS = {"graph": dict(use_graph=True), "vanilla": dict(use_graph=False), "per_feature": dict(token_layout="per_feature")}


def first_segment(traj, phase, p):
    idx = np.flatnonzero(phase == p)
    idx = idx[: np.argmax(np.diff(idx) > 1) + 1]
    return traj[idx[0] - 1: idx[-1] + 1]


@pytest.mark.parametrize("p", [1, 2, 3])
def test_dmp_reproduces_its_demonstration_within_one_percent_of_range(p):
    left, phase, _ = wok_trajectory(CycleShape(), 2, DT)
    seg = first_segment(left, phase, p)
    dmp = DMP.fit(seg, DT)
    out, _ = dmp.rollout(seg[0], seg[-1], np.zeros(6), dmp.duration, DT)
    moving = np.ptp(left, 0) > 1e-6
    err = np.abs(out - seg[1:]).max(0)[moving] / np.ptp(left, 0)[moving]
    assert err.max() <= 0.01


def test_leader_reaches_moved_connection_points_within_1mm_and_1deg():
    demo = sample_demo(0)
    leader = StirFryLeader.fit([demo.left], [demo.phase], DT)
    adjust = CycleAdjustment(push=0.02, tilt=-0.06)
    poses, phase, cycle = leader.rollout(3, adjust)
    points = leader.connection_points(adjust)
    for k in range(1, 4):
        for p, target in ((1, points[1]), (2, points[2]), (3, points[3])):
            end = np.flatnonzero((phase == p) & (cycle == k))[-1]
            assert np.abs(poses[end, :3] - target[:3]).max() < 0.001
            assert np.degrees(np.abs(poses[end, 3:] - target[3:]).max()) < 1.0


def test_tempo_changes_duration_not_shape():
    demo = sample_demo(1)
    leader = StirFryLeader.fit([demo.left], [demo.phase], DT)
    slow, _, _ = leader.rollout(2, CycleAdjustment(tempo=1.0), with_static=False)
    fast, _, _ = leader.rollout(2, CycleAdjustment(tempo=1.5), with_static=False)
    assert abs(len(slow) / len(fast) - 1.5) < 0.1
    resampled = np.stack([np.interp(np.linspace(0, 1, len(slow)), np.linspace(0, 1, len(fast)), fast[:, d])
                          for d in range(6)], 1)
    assert np.abs(resampled - slow).max(0)[0] < 0.1 * np.ptp(slow[:, 0])


def test_leader_is_continuous_with_bounded_jerk_at_boundaries():
    demo = sample_demo(2)
    leader = StirFryLeader.fit([demo.left], [demo.phase], DT)
    poses, phase, _ = leader.rollout(3)
    vel = np.diff(poses, axis=0) / DT
    jerk = np.diff(poses, 3, axis=0) / DT**3
    boundaries = np.flatnonzero(np.diff(phase) != 0)
    assert np.abs(np.diff(vel, axis=0)).max(0)[0] / DT < 50  # no velocity jumps (acceleration stays finite)
    inside = np.setdiff1d(np.arange(len(jerk)), np.r_[boundaries - 1, boundaries, boundaries + 1].clip(0))
    assert np.abs(jerk[np.clip(boundaries, 0, len(jerk) - 1), 0]).max() <= 3 * np.abs(jerk[inside, 0]).max()


def test_leader_round_trips_through_arrays():
    demo = sample_demo(3)
    leader = StirFryLeader.fit([demo.left], [demo.phase], DT)
    again = StirFryLeader.from_arrays(leader.to_arrays())
    np.testing.assert_array_equal(leader.rollout(1)[0], again.rollout(1)[0])


def test_leader_needs_phase_labels():
    with pytest.raises(ValueError, match="labelled phases"):
        StirFryLeader.fit([np.zeros((50, 6))], [np.zeros(50, int)], DT)


def dtw_reference(a, b):
    """Independent plain dynamic programme: (cost, path length)."""
    n, m = len(a), len(b)
    c = ((a[:, None] - b[None]) ** 2).sum(-1)
    r = np.full((n + 1, m + 1), np.inf)
    r[0, 0] = 0
    steps = np.zeros((n + 1, m + 1), int)
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            options = [(r[i - 1, j - 1], steps[i - 1, j - 1]), (r[i - 1, j], steps[i - 1, j]), (r[i, j - 1], steps[i, j - 1])]
            best = min(options, key=lambda o: o[0])
            r[i, j], steps[i, j] = c[i - 1, j - 1] + best[0], best[1] + 1
    return r[n, m], steps[n, m]


def test_ndtw_matches_an_independent_dtw():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(30, 6)), rng.normal(size=(25, 6))
    lo, hi = np.minimum(a.min(0), b.min(0)), np.maximum(a.max(0), b.max(0))
    cost, length = dtw_reference((a - lo) / (hi - lo), (b - lo) / (hi - lo))
    assert ndtw(a, b, lo, hi) == pytest.approx(cost / length, rel=1e-9)
    assert ndtw(a, a, lo, hi) == 0.0
    pos, rot = aligned_rmse(a, a, lo, hi)
    assert pos == 0.0 and rot == 0.0


def test_soft_dtw_matches_reference_and_tends_to_dtw():
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(12, 6)), rng.normal(size=(10, 6))
    hard, _ = dtw_reference(a, b)
    soft = soft_dtw(torch.tensor(a)[None], torch.tensor(b)[None], gamma=1e-3).item()
    assert soft == pytest.approx(hard, rel=1e-3)
    x = torch.tensor(a, requires_grad=True)
    soft_dtw(x[None], torch.tensor(b)[None]).sum().backward()
    assert torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0


def soft_dtw_by_diagonals(x, y, gamma):
    """The recursion gathering each anti-diagonal's costs in turn inside the loop (soft_dtw before its costs were
    gathered at once): the reference the trained checkpoints were made with."""
    cost = torch.cdist(x, y).pow(2)
    b, n, m = cost.shape
    big = torch.finfo(cost.dtype).max / 4
    i = torch.arange(0, n + 1)
    r_prev2 = torch.full((b, n + 1), big, dtype=cost.dtype)
    r_prev2[:, 0] = 0.0
    r_prev1 = torch.full((b, n + 1), big, dtype=cost.dtype)
    pad = torch.full((b, 1), big, dtype=cost.dtype)
    for k in range(2, n + m + 1):
        j = k - i
        valid = (i >= 1) & (j >= 1) & (j <= m)
        c = cost[:, (i - 1).clamp(0, n - 1), (j - 1).clamp(0, m - 1)]
        diag, up = torch.cat([pad, r_prev2[:, :-1]], 1), torch.cat([pad, r_prev1[:, :-1]], 1)
        soft_min = -gamma * torch.logsumexp(torch.stack([diag, up, r_prev1]) / -gamma, dim=0)
        r_prev2, r_prev1 = r_prev1, torch.where(valid, c + soft_min, torch.full_like(c, big))
    return r_prev1[:, n]


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=["float32", "float64"])
@pytest.mark.parametrize("shape", [(8, 64, 64), (3, 10, 17), (2, 17, 5)], ids=["window", "wide", "tall"])
def test_soft_dtw_gives_the_value_and_gradient_of_the_diagonal_by_diagonal_recursion_bit_for_bit(shape, dtype):
    """Gathering every diagonal's costs before the loop changes no float: checkpoints trained before stay
    reproducible by the training of today."""
    b, n, m = shape
    generator = torch.Generator().manual_seed(n * m)
    x = torch.randn(b, n, 6, dtype=dtype, generator=generator, requires_grad=True)
    y = torch.randn(b, m, 6, dtype=dtype, generator=generator, requires_grad=True)
    value = soft_dtw(x, y, 0.1)
    reference = soft_dtw_by_diagonals(x, y, 0.1)
    assert torch.equal(value, reference)
    weights = torch.rand(b, dtype=dtype, generator=generator)
    for got, want in zip(torch.autograd.grad((weights * value).sum(), (x, y)),
                         torch.autograd.grad((weights * reference).sum(), (x, y))):
        assert torch.equal(got, want)


@pytest.mark.parametrize("layout", LAYOUTS, ids=list(LAYOUTS))
def test_incremental_inference_equals_the_full_pass(layout):
    torch.manual_seed(0)
    model = StructuredTransformer(tiny_config(**LAYOUTS[layout])).eval()
    left, right_in = torch.randn(2, 16, 6), torch.randn(2, 16, 6)
    full = model(left, right_in)
    cache = {}
    steps = [model(left[:, t:t + 1], right_in[:, t:t + 1], cache, start=t)[:, 0] for t in range(16)]
    torch.testing.assert_close(torch.stack(steps, 1), full, atol=1e-5, rtol=1e-5)


def test_per_feature_layout_keeps_each_wok_feature_in_its_own_slot_through_the_encoder():
    torch.manual_seed(0)
    left = torch.randn(1, 16, 6)
    moved = left.clone()
    moved[..., 1] += 1.0  # only the wok's y
    for layout, separate in (("per_feature", True), ("graph", False)):
        model = StructuredTransformer(tiny_config(**LAYOUTS[layout])).eval()
        change = (model.encode(moved) - model.encode(left)).abs().unflatten(-1, (6, -1)).amax((0, 1, 3))
        assert change[1] > 1e-3
        others = torch.cat([change[:1], change[2:]])
        assert bool((others == 0).all()) == separate, (layout, change)


def test_token_layout_names_are_checked():
    with pytest.raises(ValueError, match="token_layout='diagonal'.*mixed, per_feature"):
        tiny_config(token_layout="diagonal")
    with pytest.raises(ValueError, match="needs use_graph=True"):
        tiny_config(token_layout="per_feature", use_graph=False)


def test_the_window_buffer_keeps_every_step_written_at_its_position():
    chunks = [torch.randn(2, 3, t, 4) for t in (1, 2, 5, 1)]
    cache, start = {}, 0
    for chunk in chunks:
        at = torch.arange(start, start + chunk.shape[2])
        k = write_window(cache, "k", chunk, at, window=12, dim=2)
        start += chunk.shape[2]
        assert k.shape == (2, 3, 12, 4)
        assert torch.equal(k[:, :, :start], torch.cat(chunks, 2)[:, :, :start]) and not k[:, :, start:].any()


@pytest.mark.parametrize("layout", LAYOUTS, ids=list(LAYOUTS))
def test_follower_reading_the_leaders_plan_ahead_equals_the_step_by_step_one(layout):
    torch.manual_seed(0)
    model = StructuredTransformer(tiny_config(**LAYOUTS[layout])).eval()  # context 16: the window slides twice
    old_plan, new_plan = torch.randn(2, 30, 6), torch.randn(2, 30, 6)
    new_plan[:, :13] = old_plan[:, :13]  # replanned at step 13, mid-window: the executed head is kept
    plan = old_plan
    ahead = IncrementalFollower(model, plan=lambda first, end: plan[:, first:end])
    stepwise = IncrementalFollower(model)
    ahead.reset(torch.zeros(2, 6))
    stepwise.reset(torch.zeros(2, 6))
    with torch.no_grad():
        for t in range(30):
            if t == 13:
                plan = new_plan
                ahead.replanned()
            torch.testing.assert_close(ahead.step(plan[:, t]), stepwise.step(plan[:, t]), atol=1e-5, rtol=1e-5)


def test_a_follower_window_that_keeps_more_steps_slides_more_often_and_still_reads_the_plan_ahead_exactly():
    torch.manual_seed(0)
    model = StructuredTransformer(tiny_config()).eval()  # context 16
    plan = torch.randn(2, 30, 6)
    ahead = IncrementalFollower(model, plan=lambda first, end: plan[:, first:end], keep=12)
    stepwise = IncrementalFollower(model, keep=12)
    ahead.reset(torch.zeros(2, 6))
    stepwise.reset(torch.zeros(2, 6))
    starts = []
    with torch.no_grad():
        for t in range(30):
            torch.testing.assert_close(ahead.step(plan[:, t]), stepwise.step(plan[:, t]), atol=1e-5, rtol=1e-5)
            starts.append(ahead.start)
    # full at 16 steps, it keeps the last 12 and fills again 5 steps later: slides at steps 16, 21, 26
    assert [t for t in range(1, 30) if starts[t] != starts[t - 1]] == [16, 21, 26] and starts[16] == 17 - 12
    assert IncrementalFollower(model).keep == 12  # by default, three quarters of the window
    with pytest.raises(ValueError, match="keeps 1 to 15 of its 16 steps"):
        IncrementalFollower(model, keep=16)
    with pytest.raises(ValueError, match="window_keep=64"):
        StructuredTransformerConfig(window_keep=64)


def test_a_results_file_names_how_many_steps_the_follower_s_window_keeps_and_whether_the_band_is_smooth():
    from types import SimpleNamespace

    from stirfry_eval.methods import follower_command

    cfg = StructuredTransformerConfig()
    assert follower_command(SimpleNamespace(config=cfg)) == dict(window_keep=48, blade_band_smooth=True)
    cfg.window_keep, cfg.blade_band_smooth = 32.0, 0.0  # as `--set` gives them
    assert follower_command(SimpleNamespace(config=cfg)) == dict(window_keep=32, blade_band_smooth=False)


def run_follower(follower: IncrementalFollower, plan: torch.Tensor) -> torch.Tensor:
    follower.reset(torch.zeros(len(plan), 6))
    with torch.no_grad():
        return torch.stack([follower.step(plan[:, t]) for t in range(plan.shape[1])], 1)


@pytest.mark.parametrize("layout", LAYOUTS, ids=list(LAYOUTS))
def test_the_frozen_window_gives_the_eager_models_outputs_and_follows_its_weights(layout):
    torch.manual_seed(0)
    model = StructuredTransformer(tiny_config(**LAYOUTS[layout])).eval()
    plan = torch.randn(2, 30, 6)  # the window slides twice; the last plan window is short
    frozen_follower = IncrementalFollower(model, plan=lambda first, end: plan[:, first:end])
    eager = IncrementalFollower(model, plan=lambda first, end: plan[:, first:end], frozen=False)
    assert eager.frozen is None
    assert frozen_follower.frozen is not None
    torch.testing.assert_close(run_follower(frozen_follower, plan), run_follower(eager, plan), atol=1e-6, rtol=1e-6)
    before = run_follower(IncrementalFollower(model, plan=lambda first, end: plan[:, first:end]), plan)
    with torch.no_grad():
        model.head.bias.add_(1.0)  # as an optimizer step or load_state_dict would: in place
    after = run_follower(IncrementalFollower(model, plan=lambda first, end: plan[:, first:end]), plan)
    assert not torch.allclose(before, after)
    torch.testing.assert_close(after, run_follower(eager, plan), atol=1e-6, rtol=1e-6)
    assert not any("frozen" in key for key in model.state_dict())


def test_rollout_beyond_the_context_is_finite_and_autoregressive():
    model = StructuredTransformer(tiny_config()).eval()
    out = model.rollout(torch.randn(1, 50, 6), torch.zeros(1, 6))
    assert out.shape == (1, 50, 6) and torch.isfinite(out).all()
    follower = IncrementalFollower(model)
    follower.reset(torch.zeros(1, 6))
    first = follower.step(torch.ones(1, 6))
    assert torch.equal(follower.right_hist[-1], first)  # the next input is the model's own output


def test_policy_rejects_wrong_feature_shapes():
    with pytest.raises(ValueError, match=r"observation.state. of shape \(12,\)"):
        StructuredTransformerPolicy(tiny_config(input_features={"observation.state": PolicyFeature(FeatureType.STATE, (7,))}))
    with pytest.raises(ValueError, match="12-D `action`"):
        StructuredTransformerPolicy(tiny_config(output_features={"action": PolicyFeature(FeatureType.ACTION, (14,))}))


def test_policy_without_a_fitted_leader_says_how_to_get_one():
    policy = StructuredTransformerPolicy(tiny_config())
    with pytest.raises(RuntimeError, match="train it with lerobot-train"):
        policy.select_action({"observation.state": torch.zeros(1, 12)})


def test_training_step_reduces_the_loss_and_rollout_follower_api():
    torch.manual_seed(0)
    demo = sample_demo(0)
    cfg = tiny_config()
    policy = StructuredTransformerPolicy(cfg, dataset_stats={
        "action": {"mean": demo.actions.mean(0), "std": demo.actions.std(0)},
        "observation.state": {"mean": demo.actions.mean(0), "std": demo.actions.std(0)}})
    policy.set_leader(StirFryLeader.fit([demo.left], [demo.phase], DT))
    policy.set_wok_frame_stats(*spatula_in_wok_frame_stats(Demonstrations([demo.actions], [demo.phase], [True])))
    norm = (demo.actions - demo.actions.mean(0)) / demo.actions.std(0)
    starts = np.arange(0, len(norm) - cfg.context - 1, 4)
    batch = torch.tensor(np.stack([norm[s:s + cfg.context + 1] for s in starts]), dtype=torch.float32)
    opt = torch.optim.Adam(policy.parameters(), lr=3e-3)
    losses = []
    for _ in range(40):
        loss, _ = policy.forward({"action": batch})
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.5 * losses[0]
    right = policy.rollout_follower(demo.left, demo.right[0])
    assert right.shape == demo.right.shape and np.isfinite(right).all()
    policy.config.feedback = False  # open loop: no camera here (the closed loop has tests/test_closed_loop.py)
    action = policy.select_action({"observation.state": torch.zeros(1, 12)})
    assert action.shape == (1, 12)


def test_the_follower_predicts_the_spatula_in_the_woks_frame_and_it_moves_with_the_wok():
    """pose_in_frame / pose_from_frame match scipy and invert each other; the policy's follower units map the
    spatula into the wok's frame and back, so one network output under a moved and turned wok is the same
    spatula carried rigidly with it; with follower_frame="world" it stays put. Without the frame's units, or
    with an unknown frame, one clear error."""
    from scipy.spatial.transform import Rotation
    from stirfry_tasks.poses import pose_from_frame, pose_in_frame

    rng = np.random.default_rng(0)
    frame, pose = rng.normal(size=(2, 5, 6)) * 0.5
    local = pose_in_frame(frame, pose)
    rot = Rotation.from_euler("xyz", frame[:, 3:])
    np.testing.assert_allclose(local[:, :3], rot.inv().apply(pose[:, :3] - frame[:, :3]), atol=1e-12)
    np.testing.assert_allclose(local[:, 3:], (rot.inv() * Rotation.from_euler("xyz", pose[:, 3:])).as_euler("xyz"), atol=1e-12)
    np.testing.assert_allclose(pose_from_frame(frame, local), pose, atol=1e-12)
    torch.testing.assert_close(pose_in_frame(torch.tensor(frame), torch.tensor(pose)), torch.tensor(local))

    demo = sample_demo(0)
    stats = {"mean": demo.actions.mean(0), "std": demo.actions.std(0)}
    policy = StructuredTransformerPolicy(tiny_config(), dataset_stats={"action": stats, "observation.state": stats})
    with pytest.raises(RuntimeError, match="set_wok_frame_stats"):
        policy.follower_normaliser
    policy.set_wok_frame_stats(*spatula_in_wok_frame_stats(Demonstrations([demo.actions], [demo.phase], [True])))
    wok, spatula = (torch.tensor(demo.actions[100:110, arm]) for arm in (slice(0, 6), slice(6, 12)))
    units = policy.follower_units(wok, spatula)
    assert units.abs().max() < 5  # normalised by the frame's own spread
    torch.testing.assert_close(policy.spatula_pose(wok, units), spatula)
    moved = wok + torch.tensor([0.05, -0.02, 0.03, 0.1, -0.2, 0.05], dtype=torch.float64)
    carried = policy.spatula_pose(moved, units)
    torch.testing.assert_close(pose_in_frame(moved, carried), pose_in_frame(wok, spatula))
    assert (carried[:, :3] - spatula[:, :3]).norm(dim=-1).min() > 0.02
    policy.config.follower_frame = "world"
    torch.testing.assert_close(policy.spatula_pose(moved, policy.follower_units(wok, spatula)), spatula)
    with pytest.raises(ValueError, match="follower_frame='table'"):
        tiny_config(follower_frame="table")


def test_unwarped_rmse_and_lag_measure_offset_rotation_and_delay():
    from scipy.spatial.transform import Rotation

    from stirfry_policy.metrics import lag_s, unwarped_rmse

    t = np.arange(300) * DT
    b = np.stack([0.1 * np.sin(2 * np.pi * t), 0.05 * np.cos(2 * np.pi * t), 0.02 * t, 0.2 * np.sin(2 * np.pi * t),
                  np.zeros_like(t), np.zeros_like(t)], 1)
    shifted = b + [0.01, 0, 0, 0, 0, 0]
    turned = b.copy()
    turned[:, 3:6] = (Rotation.from_euler("xyz", b[:, 3:6]) * Rotation.from_euler("z", 5, degrees=True)).as_euler("xyz")
    assert unwarped_rmse(b, b) == (0.0, 0.0)
    assert unwarped_rmse(shifted, b)[0] == pytest.approx(10.0) and unwarped_rmse(turned, b)[1] == pytest.approx(5.0)
    late = np.concatenate([np.repeat(b[:1], 5, 0), b[:-5]])  # 5 steps behind
    assert lag_s(late, b, DT) == pytest.approx(5 * DT) and lag_s(b, late, DT) == pytest.approx(-5 * DT)
    assert lag_s(b, b, DT) == 0.0
    # warping forgives the delay that the unwarped error and the lag report
    lo, hi = b.min(0), b.max(0)
    assert aligned_rmse(late, b, lo, hi)[0] < 0.5 * unwarped_rmse(late, b)[0]


def test_phase_correlation_tells_in_phase_from_anti_phase():
    from stirfry_policy.metrics import phase_correlation

    t = np.arange(300) * DT
    b = np.stack([0.05 * np.sin(2 * np.pi * 0.9 * t), 0.3 * np.sin(2 * np.pi * 0.9 * t - 0.5)] + [np.zeros_like(t)] * 4, 1)
    assert phase_correlation(b, b) == pytest.approx(1.0)
    assert phase_correlation(0.5 * b + 0.1, b) == pytest.approx(1.0)  # amplitude and offset do not matter
    assert phase_correlation(-b, b) == pytest.approx(-1.0)
    noise = np.random.default_rng(0).standard_normal(b.shape)
    assert abs(phase_correlation(noise, b)) < 0.15


def test_relative_frame_ridge_recovers_a_spatula_held_in_the_wok_frame_with_a_lag():
    from scipy.spatial.transform import Rotation

    from stirfry_policy.baselines import RelativeFrameRidge

    def spatula_of(left):  # 4 cm to the side of and 3 cm above the wok's pose 3 steps ago, its tilt halved
        past = left[np.maximum(np.arange(len(left)) - 3, 0)]
        rot = Rotation.from_euler("xyz", left[:, 3:6])
        out = left.copy()
        out[:, :3] = left[:, :3] + rot.apply(np.array([0.0, -0.04, 0.03])) + (past[:, :3] - left[:, :3])
        out[:, 3:6] = left[:, 3:6] * 0.5
        return out

    lefts = [np.array(sample_demo(s, n_cycles=2).left) for s in range(3)]
    model = RelativeFrameRidge(window=8, ridge=1e-8).fit(lefts[:2], [spatula_of(x) for x in lefts[:2]])
    held_out = lefts[2]
    error = np.abs(model.rollout_follower(held_out) - spatula_of(held_out))
    assert error[:, :3].max() < 2e-3 and error[:, 3:].max() < 0.02
    with pytest.raises(RuntimeError, match="fit"):
        RelativeFrameRidge().rollout_follower(held_out)


def test_train_follower_keeps_the_epoch_its_validation_scores_best():
    """benchmarks/coordination.py validates wok-frame followers in the world frame through `validate`."""
    from stirfry_policy.structured_transformer.network import StructuredTransformer
    from stirfry_policy.training import Episode, TrainConfig, fit_normaliser, train_follower

    torch.manual_seed(0)
    demo = sample_demo(0)
    episodes = [Episode(demo.left, demo.right)]
    model = StructuredTransformer(tiny_config(input_features={"observation.state": PolicyFeature(FeatureType.STATE, (6,))},
                                              output_features={"action": PolicyFeature(FeatureType.ACTION, (6,))}))
    scores, weights = iter([3.0, 1.0, 2.0]), []

    def validate(m):
        weights.append({k: v.clone() for k, v in m.state_dict().items()})
        return next(scores)

    hist = train_follower(model, episodes, episodes, fit_normaliser(episodes), TrainConfig(epochs=3, context=16, stride=32),
                          validate=validate)
    assert hist.val_ndtw == [3.0, 1.0, 2.0] and hist.best_epoch == 1
    for name, tensor in model.state_dict().items():
        torch.testing.assert_close(tensor, weights[1][name])


def test_the_band_report_measures_how_far_the_band_moved_the_blade_along_the_woks_axis():
    """blade_height_clipped's move and stirfry-eval's blade_band_clips: the report of how often the band clips,
    and by how much."""
    from stirfry_eval.scoring import blade_band_clips
    from stirfry_tasks.agents import blade_height_clipped
    from stirfry_tasks.poses import pose_in_frame

    demo = sample_demo(0)
    t = int(np.flatnonzero(demo.phase == 2)[5])  # mid-tilt: the wok turned, so its axis is not the world's z
    wok, spatula = demo.left[t], demo.right[t]
    assert blade_height_clipped(wok, spatula, -1.0, 1.0)[1] == 0.0  # inside a wide band
    raised, up = blade_height_clipped(wok, spatula, 0.05, 0.06)  # the band 5-6 cm over the bowl: the blade goes up
    lowered, down = blade_height_clipped(wok, raised, -0.01, 0.0)
    assert up > 0 and down < 0
    np.testing.assert_allclose(np.linalg.norm(raised[:3] - spatula[:3]), up, atol=1e-9)  # moved along the wok's axis
    np.testing.assert_allclose(pose_in_frame(wok, lowered)[2] - pose_in_frame(wok, raised)[2], down, atol=1e-9)
    report = blade_band_clips([0.0, up, 0.0, -0.002])
    assert report == dict(blade_band_clip_share=0.5, blade_band_raise_share=0.25,
                          blade_band_clip_mean_mm=round(1000 * (up + 0.002) / 2, 2), blade_band_clip_max_mm=round(1000 * up, 2))
    assert blade_band_clips(None) == {}


def test_the_bowl_frame_holds_the_blade_s_height_above_the_bowl_and_a_pressed_blade_stays_pressed_wherever_it_is():
    """to_bowl_frame's z is blade_height_above_bowl (the band's measure), batched in numpy and torch, and
    from_bowl_frame inverts it; a follower in the bowl frame maps the spatula there and back, and one output that
    presses the blade 4 mm into the bowl presses it 4 mm wherever over the bowl the blade is put."""
    from scipy.spatial.transform import Rotation

    from stirfry_tasks.agents import (blade_height_above_bowl, blade_meeting_heights, blade_resting_height,
                                      from_bowl_frame, to_bowl_frame)
    from stirfry_tasks.poses import pose_in_frame

    demo = sample_demo(0)
    wok, spatula = demo.actions[::7, :6], demo.actions[::7, 6:]
    bowl = to_bowl_frame(pose_in_frame(wok, spatula))
    np.testing.assert_allclose(bowl[:, 2], [blade_height_above_bowl(w, s) for w, s in zip(wok, spatula)], atol=1e-12)
    local = pose_in_frame(wok, spatula)
    np.testing.assert_allclose(blade_meeting_heights(local), [blade_resting_height(p[0], p[1], Rotation.from_euler(
        "xyz", p[3:])) for p in local], atol=1e-12)
    np.testing.assert_allclose(from_bowl_frame(bowl), local, atol=1e-12)
    torch.testing.assert_close(to_bowl_frame(torch.tensor(local)), torch.tensor(bowl))

    stats = {"mean": demo.actions.mean(0), "std": demo.actions.std(0)}
    policy = StructuredTransformerPolicy(tiny_config(follower_frame="bowl"),
                                         dataset_stats={"action": stats, "observation.state": stats})
    policy.set_wok_frame_stats(*spatula_in_wok_frame_stats(Demonstrations([demo.actions], [demo.phase], [True]), bowl=True))
    w, s = torch.tensor(wok), torch.tensor(spatula)
    torch.testing.assert_close(policy.spatula_pose(w, policy.follower_units(w, s)), s)
    pressed = torch.tensor(bowl)
    pressed[:, 2] = -0.004
    pressed[:, 0] = torch.linspace(-0.08, 0.08, len(pressed), dtype=torch.float64)  # the blade moved across the bowl
    units = policy.follower_normaliser.normalise(pressed, slice(None))
    placed = policy.spatula_pose(w, units).numpy()
    np.testing.assert_allclose([blade_height_above_bowl(a, b) for a, b in zip(wok, placed)], -0.004, atol=1e-9)
    np.testing.assert_allclose(pose_in_frame(wok, placed)[:, 0], pressed[:, 0].numpy(), atol=1e-9)
    assert np.ptp(pose_in_frame(wok, placed)[:, 2]) > 0.005  # the wok frame's z follows the bowl's curve
