"""Coordination learning benchmark: can the follower generate the spatula for a wok motion it never saw?

Followers: the Structured-Transformer (the paper's mixed layout, and the per-feature layout), a vanilla
Transformer (no graph), an LSTM seq2seq (same splits, same budget: epochs, windows, optimiser, loss), a
relative-frame ridge regression (the spatula in the wok's frame from the wok's recent motion, closed form) and
LeRobot's ACT; and the demonstrator's own floor.

Three test sets, from the commanded trajectories a `stirfry-data generate` dataset holds in its `action`
column (no simulation is needed to learn the left -> right mapping):

  paper            --demos base demos, each at the paper's scales (train 0.5-1.5 step 0.1, val 0.65/0.75, test
                   0.85). Interpolation: the 0.85 episode is the midpoint of the 0.8 and 0.9 training copies
                   of the same demonstration.
  held_out         --held-out-demos base demos (seeds --seed ...): the first HELD_OUT["train"] at the paper's
                   train scales train the models; the next HELD_OUT["val"] validate and the last
                   HELD_OUT["test"] test, at scale 1, never seen at any scale in training.
  adjusted_leader  wok motions of the DMP leader fitted to the held-out train split (as the policy fits it),
                   with the push moved per cycle across the closed loop's range (PushController.push_range),
                   the tilt by up to +-15 % and the tempo across the demonstrator's range, per episode. The
                   reference is the demonstrator's noise-free response to the same wok motion
                   (`demonstrator.follower(noise=False)`: nominal coupling, no tremor). The models trained
                   for held_out are tested here.

Each learned follower is trained in each of `--frames`: `world` (the paper's: the spatula's world pose) and
`wok` (the policy's default, `follower_frame="wok"`: the spatula's pose in the wok's frame, mapped back to the
world with the given wok pose); its key names the frame (`structured_transformer_wok_frame`). Each is trained
with teacher forcing and soft-DTW, validated fully auto-regressively every epoch in the world frame (so that
the two frames' epochs compare), the best validation epoch is kept, and each test episode is generated fully
auto-regressively from its left motion. Whether the budget suffices: the learned models' ranking by validation
nDTW at every epoch, and the last epoch at which it changed (`ranking_by_epoch`). Metrics: nDTW (metrics.py, with the training split's range), aligned RMSE, and the two that do not
forgive timing: unwarped RMSE and the lag behind the reference. Floor: the same metrics between two
demonstrator samples for the same wok motion (adjusted_leader: one sample against the noise-free reference).

ACT is trained with stock lerobot-train on a `stirfry-data generate` dataset of the paper split's demos, on
its train split. It maps observations to both arms, so "left given, right generated" means: in StirFry-v1, the
wok executes the test episode's left motion, the spatula executes ACT's right output, ACT observes the result
(camera, tool poses) and its left output is discarded. It is scored on the paper set only.

Writes benchmarks/results/coordination.json, coordination_test_rollouts.npz (every test set's episodes and
every model's rollouts), the plots coordination_test_rollout.png (one episode per test set) and
coordination_loss_curves.png (each model's training loss and validation nDTW by epoch; also in
outputs/coordination/). `--models` retrains only the listed models and keeps the others' results from
the previous run. `--set FIELD=VALUE` changes a structured_transformer config field of the Transformers (an
ablation; give it its own `--results DIR`).
Usage: python benchmarks/coordination.py [--demos 3 --held-out-demos 12 --epochs 20 --seed 0 --frames world,wok]
       [--act CKPT --act-dataset DIR] [--set feedforward_dim=420 --results outputs/coordination_ff420]
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from bench_common import FRAMES, model_key, save_result, split_model_key

from lerobot.configs.types import FeatureType, PolicyFeature
from stirfry_datasets import demonstrator
from stirfry_datasets.cli import PAPER_SPLITS, TRAIN_SCALES
from stirfry_eval.cli import parse_overrides
from stirfry_policy.baselines import LSTMSeq2Seq, RelativeFrameRidge
from stirfry_policy.dmp import CycleAdjustment, StirFryLeader
from stirfry_policy.feedback import PushController
from stirfry_policy.metrics import aligned_rmse, lag_s, ndtw, unwarped_rmse
from stirfry_policy.normalise import PoseNormaliser
from stirfry_policy.structured_transformer.configuration_structured_transformer import StructuredTransformerConfig
from stirfry_policy.structured_transformer.features import ACTION, FOLLOWER, IMAGE, POSES, STATE
from stirfry_policy.structured_transformer.network import StructuredTransformer
from stirfry_policy.training import Episode, TrainConfig, fit_normaliser, generate, train_follower
from stirfry_tasks.motions import DEMO_TEMPO_RANGE
from stirfry_tasks.poses import pose_from_frame, pose_in_frame
from stirfry_tasks.spec import CONTROL_FREQ

RESULTS = Path(__file__).parent / "results"
PLOTS = Path("outputs/coordination")
PAPER_NDTW = 0.003
DT = 1 / CONTROL_FREQ
HELD_OUT = dict(train=8, val=2, test=2)  # base demos per split of the held-out set
TILT_RANGE = 0.15  # adjusted leader: the tilt within +-15 % of the leader's (the demonstrator's own spread)
MODELS = ("structured_transformer", "per_feature_transformer", "structured_transformer_noise_0.3",
          "vanilla_transformer", "lstm_seq2seq", "relative_frame_ridge", "act")
ABLATION_NOISE = 0.3  # structured_transformer_noise_0.3: the former default teacher-forcing noise
TRANSFORMERS = ("structured_transformer", "per_feature_transformer")  # judged against every baseline
BASELINES = ("vanilla_transformer", "lstm_seq2seq", "relative_frame_ridge", "act")
UNFRAMED = ("relative_frame_ridge", "act")  # the ridge is in the wok's frame by construction; ACT sees the world


def base_name(key: str) -> str:
    """A results key's model name (one of MODELS)."""
    return split_model_key(key)[0]


def in_wok_frame(episodes: list[Episode]) -> list[Episode]:
    """The episodes with the spatula's pose in the wok's frame (what a `follower_frame="wok"` follower learns)."""
    return [Episode(e.left, pose_in_frame(e.left, e.right)) for e in episodes]


def settled_epoch(histories: dict[str, list[float]]) -> tuple[list[list[str]], int]:
    """The models' ranking by validation nDTW (best so far) at each epoch, and the first epoch from which it
    no longer changes."""
    epochs = min(len(h) for h in histories.values())
    ranking = [sorted(histories, key=lambda k: min(histories[k][: e + 1])) for e in range(epochs)]
    last_change = max((e for e in range(1, epochs) if ranking[e] != ranking[e - 1]), default=0)
    return ranking, last_change
# goals (issue: the follower generalises)
HELD_OUT_FLOOR_RATIO = 0.6     # held_out: nDTW <= 0.6 x that set's demonstrator floor
ADJUSTED_NDTW, ADJUSTED_RMSE_MM, ADJUSTED_LAG_MS = PAPER_NDTW, 5.0, 20.0


@dataclass
class TrainingSet:
    """What one group of models is trained and validated on, and the test sets they are scored on."""

    name: str
    train: list[Episode]
    val: list[Episode]
    tests: dict[str, list[Episode]]
    floors: dict[str, tuple[list[np.ndarray], list[np.ndarray]]]  # test set -> (samples, references)
    stride: int
    norm: PoseNormaliser = field(init=False)

    def __post_init__(self):
        self.norm = fit_normaliser(self.train)


def two_samples(left: np.ndarray, phase: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two demonstrator spatula samples for one wok motion, differing only in the demonstrator's randomness."""
    a, b = (demonstrator.follower(left, phase, DT, np.random.default_rng(1000 + k)) for k in (0, 1))
    return a, b


def paper_set(demos: int, cycles: int, seed: int, stride: int, blade_height: str = "scaled") -> TrainingSet:
    split = {"train": [], "val": [], "test": []}
    floor_a, floor_b = [], []
    for d in range(demos):
        demo = demonstrator.sample_demo(seed + d, n_cycles=cycles)
        for name, scale in PAPER_SPLITS:
            s = demonstrator.scale_demo(demo, scale, blade_height)
            split[name].append(Episode(s.left, s.right))
        # the floor at the test scale: the demo's wok motion, two spatula samples, both scaled alike
        a, b = (demonstrator.scale_demo(demonstrator.Demo(demo.left, r, demo.phase, demo.cycle), 0.85, blade_height).right
                for r in two_samples(demo.left, demo.phase))
        floor_a.append(a)
        floor_b.append(b)
    return TrainingSet("paper", split["train"], split["val"], {"paper": split["test"]}, {"paper": (floor_a, floor_b)},
                       stride)


def held_out_set(demos: int, cycles: int, seed: int, stride: int, adjusted: int,
                 blade_height: str = "scaled") -> TrainingSet:
    if demos < sum(HELD_OUT.values()):
        raise SystemExit(f"--held-out-demos {demos}: needs at least {sum(HELD_OUT.values())} "
                         f"({HELD_OUT['train']} train, {HELD_OUT['val']} val, {HELD_OUT['test']} test)")
    base = [demonstrator.sample_demo(seed + d, n_cycles=cycles) for d in range(demos)]
    n_val, n_test = HELD_OUT["val"], HELD_OUT["test"]
    train_demos, val_demos, test_demos = base[:demos - n_val - n_test], base[-n_val - n_test:-n_test], base[-n_test:]
    train = [Episode(s.left, s.right) for d in train_demos
             for s in (demonstrator.scale_demo(d, x, blade_height) for x in TRAIN_SCALES)]
    val = [Episode(d.left, d.right) for d in val_demos]
    test = [Episode(d.left, d.right) for d in test_demos]
    held_floor = [two_samples(d.left, d.phase) for d in test_demos]
    # the adjusted leader: the DMP leader of the train split (all its scaled episodes, as the policy fits it)
    scaled = [demonstrator.scale_demo(d, x) for d in train_demos for x in TRAIN_SCALES]
    leader = StirFryLeader.fit([s.left for s in scaled], [s.phase for s in scaled], DT)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 20]))
    low, high = PushController(target=0.0).push_range  # (the range is a default; the target does not matter)
    adjusted_eps, sampled, references = [], [], []
    for _ in range(adjusted):
        tempo, tilt = rng.uniform(*DEMO_TEMPO_RANGE), rng.uniform(-TILT_RANGE, TILT_RANGE) * leader_tilt(leader)
        schedule = [CycleAdjustment(push=rng.uniform(low, high), tilt=tilt, tempo=tempo) for _ in range(cycles)]
        left, phase, _ = leader.rollout(cycles, schedule)
        reference = demonstrator.follower(left, phase, DT, None, noise=False)
        adjusted_eps.append(Episode(left, reference))
        sampled.append(demonstrator.follower(left, phase, DT, np.random.default_rng(1000)))
        references.append(reference)
    return TrainingSet("held_out", train, val, {"held_out": test, "adjusted_leader": adjusted_eps},
                       {"held_out": ([a for a, _ in held_floor], [b for _, b in held_floor]),
                        "adjusted_leader": (sampled, references)}, stride)


def leader_tilt(leader: StirFryLeader) -> float:
    """The leader's pitch change over the tilt phase [rad] (connection points c0 -> d0)."""
    return float(abs(leader.points[2, 4] - leader.points[1, 4]))


def scores(generated: list[np.ndarray], truth: list[np.ndarray], norm: PoseNormaliser) -> dict:
    """Means over episodes: nDTW, aligned RMSE, unwarped RMSE and lag."""
    lo, hi = norm.lo[FOLLOWER], norm.hi[FOLLOWER]
    aligned = [aligned_rmse(g, t, lo, hi) for g, t in zip(generated, truth)]
    unwarped = [unwarped_rmse(g, t) for g, t in zip(generated, truth)]
    return dict(ndtw=round(float(np.mean([ndtw(g, t, lo, hi) for g, t in zip(generated, truth)])), 6),
                rmse_mm=round(float(np.mean([r[0] for r in aligned])), 2),
                rmse_deg=round(float(np.mean([r[1] for r in aligned])), 3),
                unwarped_rmse_mm=round(float(np.mean([r[0] for r in unwarped])), 2),
                unwarped_rmse_deg=round(float(np.mean([r[1] for r in unwarped])), 3),
                lag_ms=round(1000 * float(np.mean([lag_s(g, t, DT) for g, t in zip(generated, truth)])), 1))


def act_rollouts(checkpoint: Path, dataset: Path, test: list[Episode]) -> tuple[list[np.ndarray], int]:
    """ACT's generated right poses for each test episode (the wok follows the given left motion in the simulator)."""
    from stirfry_datasets.record import read_episodes, read_splits, task_string
    from stirfry_eval.lerobot_env import lerobot_observation
    from stirfry_eval.methods import load_policy, policy_action
    from stirfry_tasks.rollout import TaskRollout

    policy, pre, post = load_policy(str(checkpoint), None)
    meta = read_splits(dataset)
    records = {r["episode_index"]: r for r in meta["episodes"]}
    actions = read_episodes(dataset, (ACTION,))
    out = []
    for e, episode in zip(meta["splits"]["test"], test):
        given = np.concatenate([episode.left, episode.right], 1)
        if actions[e][ACTION].shape != given.shape or not np.allclose(actions[e][ACTION], given, atol=1e-4):
            raise ValueError(f"{dataset}: test episode {e} is not this benchmark's test demo; generate it with "
                             "`stirfry-data generate` with the same --demos/--cycles/--seed")
        content = records[e]["content"]
        with TaskRollout(content=content, max_episode_steps=len(given), render_size=256,
                         camera_size=policy.config.input_features[IMAGE].shape[-1]) as rollout:
            obs, _ = rollout.reset(seed=records[e]["env_seed"], target_displacement=0.35)
            policy.reset()
            right = []
            for t in range(len(given)):
                action = policy_action(policy, pre, post, lerobot_observation(obs), task_string(content))
                right.append(action[FOLLOWER])
                obs, _ = rollout.step(np.concatenate([episode.left[t], action[FOLLOWER]]))
        out.append(np.stack(right))
    return out, sum(p.numel() for p in policy.parameters())


def networks(seed: int, changes: dict):
    """(name, network, its config) of the trained followers, each built from the same seed; the LSTM is
    trained with the Transformers' teacher-forcing noise."""
    feats = dict(input_features={STATE: PolicyFeature(FeatureType.STATE, (POSES,))},
                 output_features={ACTION: PolicyFeature(FeatureType.ACTION, (POSES,))}, device="cpu")
    variants = {"structured_transformer": dict(token_layout="mixed"), "per_feature_transformer": dict(token_layout="per_feature"),
                "structured_transformer_noise_0.3": dict(token_layout="mixed", teacher_noise=ABLATION_NOISE),
                "vanilla_transformer": dict(use_graph=False, token_layout="mixed")}
    for name, variant in variants.items():
        torch.manual_seed(seed)
        cfg = StructuredTransformerConfig(**feats, **{**changes, **variant})
        yield name, StructuredTransformer(cfg), cfg
    torch.manual_seed(seed)
    yield "lstm_seq2seq", LSTMSeq2Seq(), StructuredTransformerConfig(**feats, **changes)


def plot(histories: dict, rollouts: dict, tests: dict[str, list[Episode]], results: Path, curves: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves.mkdir(parents=True, exist_ok=True)
    if histories:  # (a run that retrains nothing keeps the previous loss curves)
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.5))
        for name, h in histories.items():
            axes[0].plot(h.train_loss, label=name)
            axes[1].plot(h.val_ndtw, label=name)
        axes[0].set(xlabel="epoch", ylabel="train soft-DTW / step", yscale="log")
        axes[1].set(xlabel="epoch", ylabel="validation nDTW (auto-regressive)", yscale="log")
        axes[1].legend(fontsize=6)
        fig.tight_layout()
        fig.savefig(curves / "loss_curves.png", dpi=120)
        if results == RESULTS:  # committed beside the table: the epochs the budget allows, and where it settles
            fig.savefig(results / "coordination_loss_curves.png", dpi=120)
        plt.close(fig)
    rows = ((0, "spatula x [m]"), (2, "spatula z [m]"), (4, "spatula pitch [rad]"))
    fig, axes = plt.subplots(len(rows), len(tests), figsize=(5 * len(tests), 7), sharex="col", squeeze=False)
    for col, (test_set, episodes) in enumerate(tests.items()):
        t = np.arange(len(episodes[0].right)) * DT
        for row, (d, label) in enumerate(rows):
            ax = axes[row, col]
            ax.plot(t, episodes[0].right[:, d], "k", lw=2, label="reference")
            for name, r in rollouts.get(test_set, {}).items():
                ax.plot(t, r[0][:, d], lw=1, label=name)
            ax.set_ylabel(label) if col == 0 else None
        axes[0, col].set_title(test_set, fontsize=10)
        axes[-1, col].set_xlabel("time [s] (fully generated)")
    axes[0, 0].legend(fontsize=6, ncol=2)
    fig.tight_layout()
    fig.savefig(results / "coordination_test_rollout.png", dpi=90)  # committed: docs/results.md shows it
    plt.close(fig)


def goals(test_sets: dict) -> dict:
    """Each goal of the benchmark with the figure it is judged on and whether it holds, for the Structured-
    Transformers in the policy's frame (the wok's; in the world's where only that was trained)."""
    def best_baseline(test_set: str, key: str) -> float:
        return min(row[key] for name, row in test_sets[test_set]["models"].items() if base_name(name) in BASELINES)

    def best_learned(test_set: str, key: str) -> float:
        return min(row[key] for name, row in test_sets[test_set]["models"].items() if name not in UNFRAMED)

    out = {}
    held, adjusted = test_sets["held_out"], test_sets["adjusted_leader"]
    judged = [k for k in held["models"] if base_name(k) in TRANSFORMERS and k in adjusted["models"]]
    judged = [k for k in judged if k.endswith("_wok_frame")] or judged  # the policy's frame where it was trained
    for name in judged:
        h, a = held["models"][name], adjusted["models"][name]
        out[name] = dict(
            held_out_ndtw_vs_floor=dict(value=round(h["ndtw"] / held["floor"]["ndtw"], 3), goal=HELD_OUT_FLOOR_RATIO,
                                        met=h["ndtw"] <= HELD_OUT_FLOOR_RATIO * held["floor"]["ndtw"]),
            adjusted_ndtw=dict(value=a["ndtw"], goal=ADJUSTED_NDTW, met=a["ndtw"] <= ADJUSTED_NDTW),
            adjusted_rmse_mm=dict(value=a["unwarped_rmse_mm"], goal=ADJUSTED_RMSE_MM, met=a["unwarped_rmse_mm"] <= ADJUSTED_RMSE_MM),
            adjusted_lag_ms=dict(value=a["lag_ms"], goal=ADJUSTED_LAG_MS, met=abs(a["lag_ms"]) <= ADJUSTED_LAG_MS),
            **{f"lowest_of_the_learned_{s}_{k}": dict(value=test_sets[s]["models"][name][k], goal=best_learned(s, k),
                                                      met=test_sets[s]["models"][name][k] <= best_learned(s, k))
               for s in ("held_out", "adjusted_leader") for k in ("ndtw", "unwarped_rmse_mm")},
            **{f"no_worse_than_baselines_{s}_{k}": dict(value=test_sets[s]["models"][name][k], goal=best_baseline(s, k),
                                                        met=test_sets[s]["models"][name][k] <= best_baseline(s, k))
               for s in ("held_out", "adjusted_leader") for k in ("ndtw", "unwarped_rmse_mm")})
        out[name]["all_met"] = all(g["met"] for g in out[name].values())
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--demos", type=int, default=3, help="base demos of the paper set")
    parser.add_argument("--held-out-demos", type=int, default=12, help="base demos of the held-out set")
    parser.add_argument("--adjusted", type=int, default=6, help="wok motions of the adjusted-leader set")
    parser.add_argument("--cycles", type=int, default=4)
    parser.add_argument("--epochs", type=int, default=20)
    parser.add_argument("--stride", type=int, default=8, help="window stride of the paper set's training")
    parser.add_argument("--held-out-stride", type=int, default=16,
                        help="window stride of the held-out training (2.7x the episodes: about as many windows)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--models", default=",".join(MODELS))
    parser.add_argument("--frames", default=",".join(FRAMES), help="the frames the learned followers predict in")
    parser.add_argument("--act", type=Path, help="ACT checkpoint: stock lerobot-train on --act-dataset's train split")
    parser.add_argument("--act-dataset", type=Path, help="stirfry-data generate --demos D --cycles C --seed S")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="FIELD=VALUE",
                        help="a structured_transformer config field for the Transformers (repeatable)")
    parser.add_argument("--blade-height", choices=demonstrator.BLADE_HEIGHTS, default="scaled",
                        help="the training copies: the paper's scaling, or keeping the demonstration's press "
                             "(demonstrator.scale_demo; the held-out and adjusted-leader test sets are the same either way)")
    parser.add_argument("--results", type=Path, default=RESULTS, help="where the json, npz and plot go")
    args = parser.parse_args()
    changes = {name: type(getattr(StructuredTransformerConfig, name))(value)  # 420.0 -> 420 for an int field
               for name, value in parse_overrides(parser, args.overrides)}
    unknown = set(args.models.split(",")) - set(MODELS)
    if unknown:
        parser.error(f"--models: unknown {', '.join(sorted(unknown))}; choose from {', '.join(MODELS)}")
    frames = args.frames.split(",")
    if set(frames) - set(FRAMES):
        parser.error(f"--frames {args.frames}: choose from {', '.join(FRAMES)}, comma-separated")
    results_dir = args.results
    results_dir.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(2)
    wanted = set(args.models.split(","))
    sets = [paper_set(args.demos, args.cycles, args.seed, args.stride, args.blade_height),
            held_out_set(args.held_out_demos, args.cycles, args.seed, args.held_out_stride, args.adjusted,
                         args.blade_height)]
    tests = {name: episodes for s in sets for name, episodes in s.tests.items()}
    json_path, npz_path = results_dir / "coordination.json", results_dir / "coordination_test_rollouts.npz"
    previous = json.loads(json_path.read_text()) if json_path.exists() else {}
    old_arrays = dict(np.load(npz_path)) if npz_path.exists() else {}
    test_sets = {name: dict(models={}) for name in tests}
    training, histories, rollouts = {}, {}, {name: {} for name in tests}

    def record(s: TrainingSet, name: str, model_row: dict, generate_on) -> None:
        for test_set, episodes in s.tests.items():
            generated = [generate_on(e) for e in episodes]
            rollouts[test_set][name] = generated
            test_sets[test_set]["models"][name] = scores(generated, [e.right for e in episodes], s.norm)
        model_row["val"] = scores([generate_on(e) for e in s.val], [e.right for e in s.val], s.norm)
        training[s.name]["models"][name] = model_row
        print(s.name, name, {t: test_sets[t]["models"][name] for t in s.tests})

    for s in sets:
        training[s.name] = dict(episodes=dict(train=len(s.train), val=len(s.val), **{t: len(e) for t, e in s.tests.items()}),
                                stride=s.stride, models={})
        for test_set, (samples, references) in s.floors.items():
            test_sets[test_set]["floor"] = scores(samples, references, s.norm)
        for frame in frames:
            train, val = (s.train, s.val) if frame == "world" else (in_wok_frame(s.train), in_wok_frame(s.val))
            norm = s.norm if frame == "world" else fit_normaliser(train)
            for name, model, model_cfg in networks(args.seed, changes):
                if name not in wanted:
                    continue
                key = model_key(name, frame)

                def generate_on(e: Episode, m=model, n=norm, world=frame == "world") -> np.ndarray:
                    if world:
                        return generate(m, e, n)
                    return pose_from_frame(e.left, generate(m, Episode(e.left, pose_in_frame(e.left, e.right)), n))

                def validate(m, _generate=generate_on) -> float:  # in the world frame, whatever the model's
                    return float(np.mean([ndtw(_generate(e, m), e.right, s.norm.lo[FOLLOWER], s.norm.hi[FOLLOWER])
                                          for e in s.val]))

                cfg = TrainConfig(epochs=args.epochs, stride=s.stride, seed=args.seed, teacher_noise=model_cfg.teacher_noise,
                                  gamma=model_cfg.soft_dtw_gamma, mse_weight=model_cfg.mse_weight)
                hist = train_follower(model, train, val, norm, cfg, desc=f"{s.name} {key}", validate=validate)
                histories[f"{s.name} {key}"] = hist
                record(s, key, dict(params=sum(p.numel() for p in model.parameters()), train_seconds=round(hist.seconds, 1),
                                    best_epoch=hist.best_epoch, teacher_noise=cfg.teacher_noise, frame=frame,
                                    val_ndtw_by_epoch=[round(v, 6) for v in hist.val_ndtw]), generate_on)
        learned = {k: row["val_ndtw_by_epoch"] for k, row in training[s.name]["models"].items() if "val_ndtw_by_epoch" in row}
        if len(learned) > 1:
            ranking, last_change = settled_epoch(learned)
            training[s.name]["ranking_by_epoch"] = dict(ranking=ranking, last_change_epoch=last_change)
        if "relative_frame_ridge" in wanted:
            start = time.perf_counter()
            ridge = RelativeFrameRidge().fit([e.left for e in s.train], [e.right for e in s.train])
            record(s, "relative_frame_ridge", dict(params=int(ridge.weights.size), train_seconds=round(time.perf_counter() - start, 1)),
                   lambda e, r=ridge: r.rollout_follower(e.left))
    if "act" in wanted and args.act is not None:
        generated, params = act_rollouts(args.act, args.act_dataset, tests["paper"])
        train_cfg = json.loads((args.act / "train_config.json").read_text())
        rollouts["paper"]["act"] = generated
        test_sets["paper"]["models"]["act"] = scores(generated, [e.right for e in tests["paper"]], sets[0].norm)
        training["paper"]["models"]["act"] = dict(params=params, checkpoint=str(args.act), train_steps=train_cfg["steps"],
                                                  batch_size=train_cfg["batch_size"],
                                                  protocol="in StirFry-v1, wok on the given left motion")
    elif "act" in wanted:
        print("no --act checkpoint: ACT left out")
    # models not retrained this run: their rows and rollouts of the previous run, rescored
    for s in sets:
        for name, row in previous.get("training", {}).get(s.name, {}).get("models", {}).items():
            if base_name(name) in wanted and not (name == "act" and args.act is None):
                continue
            if name in training[s.name]["models"]:
                continue
            training[s.name]["models"][name] = {**row, "kept_from_commit": row.get("kept_from_commit", previous.get("commit"))}
            for test_set, episodes in s.tests.items():
                keys = [f"{test_set}/right_{name}_{i}" for i in range(len(episodes))]
                if all(k in old_arrays for k in keys):
                    rollouts[test_set][name] = [old_arrays[k] for k in keys]
                    test_sets[test_set]["models"][name] = scores(rollouts[test_set][name], [e.right for e in episodes], s.norm)
    order = [k for name in MODELS for k in ([name] if name in UNFRAMED else [model_key(name, f) for f in FRAMES])]
    for test_set in test_sets.values():
        test_set["models"] = {k: test_set["models"][k] for k in order if k in test_set["models"]}
    result = dict(
        demos=args.demos, held_out_demos=args.held_out_demos, held_out_split=HELD_OUT, adjusted=args.adjusted,
        cycles=args.cycles, seed=args.seed, epochs=args.epochs, window=TrainConfig.context, paper_ndtw=PAPER_NDTW,
        test_sets=test_sets, training=training,
        frames=frames, goals=goals(test_sets),
        command=f"python benchmarks/coordination.py --demos {args.demos} --held-out-demos {args.held_out_demos} "
                f"--epochs {args.epochs} --seed {args.seed} --frames {args.frames}"
                + (f" --models {args.models}" if args.models != ",".join(MODELS) else "")
                + (f" --act {args.act} --act-dataset {args.act_dataset}" if args.act else "")
                + "".join(f" --set {item}" for item in args.overrides)
                + (f" --blade-height {args.blade_height}" if args.blade_height != "scaled" else "")
                + (f" --results {results_dir}" if results_dir != RESULTS else ""),
        config_changes=changes, blade_height=args.blade_height)
    save_result(json_path, result)
    arrays = {}
    for s in sets:
        arrays[f"{s.name}/lo"], arrays[f"{s.name}/hi"] = s.norm.lo, s.norm.hi
    for test_set, episodes in tests.items():  # episodes differ in length: one array per episode and model
        for i, e in enumerate(episodes):
            arrays[f"{test_set}/left_{i}"], arrays[f"{test_set}/right_truth_{i}"] = e.left, e.right
            for name, generated in rollouts[test_set].items():
                arrays[f"{test_set}/right_{name}_{i}"] = generated[i]
    np.savez_compressed(npz_path, **arrays)
    plot(histories, rollouts, tests, results_dir, PLOTS if results_dir == RESULTS else results_dir)


if __name__ == "__main__":
    raise SystemExit(main())
