"""The methods `stirfry-eval` compares, and how each chooses its actions:

  closed_loop           the structured_transformer policy with visual feedback (adjusts its push every round),
                        the spatula at the demonstrated height (the checkpoint's `spatula_clearance`, 0 by default)
  closed_loop_clearance the same, the spatula commanded 2 cm above the follower (out of contact: an ablation)
  closed_loop_no_band   the same, the follower's spatula pose commanded as it is, its height not kept within the
                        demonstrated band (`blade_band` off: an ablation)
  closed_loop_band_lowering  the same with a band that lowers a blade commanded above it too (`blade_band_lowers`:
                        the default; an ablation of a checkpoint whose band only raises, make demo's)
  closed_loop_no_band_reach_guard  the same without the band, with the reach guard (`reach_guard`: the push comes
                        down when the camera sees the content reach past the demonstrated envelope toward a rim)
  closed_loop_parked    the same loop with the spatula parked beside the wok (the wok alone: an ablation)
  open_loop             the same checkpoint with feedback off (the demonstrated motion, unadjusted)
  act                   LeRobot's ACT, trained with stock lerobot-train on the same dataset
  replay                the first scale-1 training demonstration's commanded motion, its cycles repeated
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from stirfry_tasks.spec import ACTION, SPATULA


@dataclass(frozen=True)
class Method:
    """How one method acts: which checkpoint ("policy": the structured_transformer under evaluation, "act", or
    "replay" of a demonstration), with feedback or not, config overrides, and whether the spatula is parked."""

    checkpoint: str
    feedback: bool | None = None
    overrides: tuple[tuple[str, float | bool], ...] = ()
    parked_spatula: bool = False


CLEARANCE_ABLATION = 0.02  # [m] the spatula_clearance of the closed_loop_clearance ablation
METHODS = {
    "closed_loop": Method("policy", feedback=True),
    "closed_loop_clearance": Method("policy", feedback=True, overrides=(("spatula_clearance", CLEARANCE_ABLATION),)),
    "closed_loop_no_band": Method("policy", feedback=True, overrides=(("blade_band", False),)),
    "closed_loop_band_lowering": Method("policy", feedback=True, overrides=(("blade_band_lowers", True),)),
    "closed_loop_parked": Method("policy", feedback=True, parked_spatula=True),
    "closed_loop_reach_guard": Method("policy", feedback=True, overrides=(("reach_guard", True),)),
    "closed_loop_no_band_reach_guard": Method("policy", feedback=True,
                                              overrides=(("blade_band", False), ("reach_guard", True))),
    "open_loop": Method("policy", feedback=False),
    "act": Method("act"),
    "replay": Method("replay"),
}


def checkpoint_fingerprint(path: str | Path) -> str:
    """The first 12 hex digits of the SHA-256 of a checkpoint's config.json and model.safetensors: which
    checkpoint a results table was made with, so that rows of two checkpoints are never merged into one."""
    digest = hashlib.sha256()
    for name in ("config.json", "model.safetensors"):
        digest.update((Path(path) / name).read_bytes())
    return digest.hexdigest()[:12]


@lru_cache(maxsize=4)
def load_policy(path: str, feedback: bool | None, overrides: tuple[tuple[str, float], ...] = ()):
    """(policy, preprocessor, postprocessor) from a lerobot-train checkpoint, as lerobot-eval builds them;
    `feedback` (when given) and `overrides`, (config field, value) pairs, override the checkpoint's config."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    # registers structured_transformer with LeRobot (its CLIs do it through the plugin module)
    import stirfry_policy.structured_transformer  # noqa: F401

    cfg = PreTrainedConfig.from_pretrained(path)
    cfg.device = "cpu"
    policy = get_policy_class(cfg.type).from_pretrained(path, config=cfg)
    if feedback is not None:
        policy.config.feedback = feedback
    for name, value in overrides:
        setattr(policy.config, name, value)
    policy.eval()
    pre, post = make_pre_post_processors(cfg, pretrained_path=path,
                                         preprocessor_overrides={"device_processor": {"device": "cpu"}})
    return policy, pre, post


def policy_action(policy, pre, post, obs: dict, task: str) -> np.ndarray:
    """One control step of a LeRobot policy on one LeRobot-convention observation
    (stirfry_eval.lerobot_env.lerobot_observation), as lerobot-eval runs it."""
    return policy_actions(policy, pre, post, [obs], [task])[0]


def policy_actions(policy, pre, post, observations: list[dict], tasks: list[str]) -> np.ndarray:
    """(B, action dim) one control step of a LeRobot policy on a batch of LeRobot-convention observations, one
    per env, as lerobot-eval runs its vector envs."""
    import torch
    from lerobot.envs.utils import preprocess_observation

    stack = lambda key: np.stack([o[key] for o in observations])  # noqa: E731
    batch = preprocess_observation({"pixels": {"top": np.stack([o["pixels"]["top"] for o in observations])},
                                    "agent_pos": stack("agent_pos"), "environment_state": stack("environment_state")})
    batch["task"] = list(tasks)
    with torch.inference_mode():
        return post(policy.select_action(pre(batch))).numpy().astype(np.float64)


def follower_command(policy) -> dict:
    """How a structured_transformer policy shapes the spatula command it sends, for a results file's setup: the
    steps the follower's window keeps when it slides and whether the blade band is interpolated across its bins."""
    return dict(window_keep=policy.config.window_keep_steps, blade_band_smooth=bool(policy.config.blade_band_smooth))


def portion_target_setup(policy) -> dict:
    """How a structured_transformer's displacement target moves with the portion (feedback.PortionTarget), for a
    results file's setup: the slope it learned and kept, and the test that kept or dropped it."""
    fit = policy.portion_target
    return dict(used=bool(policy.config.portion_target), slope=round(fit.slope, 4),
                fitted_slope=round(fit.fitted_slope, 4), p_value=round(fit.p_value, 4) if np.isfinite(fit.p_value) else None,
                demonstrations=fit.demonstrations)


class Actor:
    """How one method chooses the actions of a batch of episodes run together, one per env: a checkpoint's policy
    as lerobot-eval runs it (one batched call a step, each env with its own closed loop), or a recorded motion
    (`replay`, held at its last pose past its end); the spatula parked when the method says so. `languages`:
    each env's task string."""

    def __init__(self, how: Method, policy: str, act: str | None, overrides: tuple, replay: np.ndarray | None,
                 length: int, languages: list[str]):
        from stirfry_tasks.motions import park_spatula
        from stirfry_tasks.spec import CONTROL_FREQ

        self.policy, self.actions, self.languages = None, replay, list(languages)
        if how.checkpoint == "policy":
            self.policy, self.pre, self.post = load_policy(policy, how.feedback, overrides + how.overrides)
        elif how.checkpoint == "act":
            self.policy, self.pre, self.post = load_policy(act, None)
        self.parked = park_spatula(length, 1 / CONTROL_FREQ) if how.parked_spatula else None

    def reset(self, seed: int) -> None:
        """Before the batch's first step; `seed` (the first episode's) seeds torch."""
        import torch

        if self.policy is not None:
            self.policy.reset()
        torch.manual_seed(seed)

    def blade_band_moves(self, env: int = 0) -> list[float] | None:
        """[m] per step of env `env`'s episode so far, how far the blade band moved the follower's blade (> 0
        raised); None for a method without the band (replay, ACT, `blade_band` off: the policy records no move)."""
        moves = getattr(self.policy, "blade_band_moves", None)
        if not moves:
            return None
        return [float(m[env]) for m in moves]

    def __call__(self, t: int, observations: list) -> np.ndarray:
        """(envs, 12) the actions of step t, given each env's observation (stirfry_tasks.rollout.Observation)."""
        from .lerobot_env import lerobot_observation

        if self.policy is not None:
            actions = policy_actions(self.policy, self.pre, self.post, [lerobot_observation(o) for o in observations],
                                     self.languages)
        else:
            actions = np.repeat(self.actions[min(t, len(self.actions) - 1)][None], len(observations), axis=0)
        if self.parked is not None:
            actions[:, SPATULA] = self.parked[t]
        return actions


@lru_cache(maxsize=2)  # the same demonstration for every content of a run
def replay_actions(dataset: Path, length: int) -> np.ndarray:
    """The first scale-1 train demonstration's commanded actions, its cycles repeated up to `length` steps.

    With three cycles or more, the head (cycle 0) and the first cycle play once and the cycles from the second to
    the one before the last repeat: the recording ends inside its last cycle's pull-back, before the spatula is
    back (its pitch still ~0.1 rad off), and the first cycle starts from rest, so wrapping from the last cycle to
    the first stepped the blade ~5-7° in one control step, a 50 N strike on the bowl at every wrap (the
    demonstration itself peaks at 14 N); the second cycle's start follows a cycle as every repeat's does."""
    from stirfry_datasets.record import read_episodes, read_splits

    meta = read_splits(dataset)
    train = set(meta["splits"]["train"])
    demo = next(r["episode_index"] for r in meta["episodes"] if r["episode_index"] in train and abs(r["scale"] - 1) < 1e-6)
    cols = read_episodes(dataset, (ACTION, "cycle"))[demo]
    actions, cycle = cols[ACTION].astype(np.float64), cols["cycle"][:, 0]
    last = int(cycle.max())
    if last >= 3:
        head, cycles = actions[cycle <= 1], actions[(cycle >= 2) & (cycle < last)]
    else:
        head, cycles = actions[cycle == 0], actions[cycle >= 1]
    reps = int(np.ceil(max(length - len(head), 0) / len(cycles))) + 1
    return np.concatenate([head, *[cycles] * reps])[:length]
