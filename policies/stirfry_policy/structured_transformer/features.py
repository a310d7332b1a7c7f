"""The policy's view of the 12-D pose vector and its feature keys, written once.

The wok leads and the spatula follows: the leader is the wok's pose (the left arm's tool), the follower the
spatula's (the right arm's). The keys are the datasets' (stirfry_tasks.spec).
"""

import numpy as np

from stirfry_tasks.motions import phase_progress
from stirfry_tasks.spec import ACTION, ENV_STATE, IMAGE, POSE_DIM, SPATULA, STATE, WOK

LEADER = WOK          # slice of the wok pose in [leader | follower]
FOLLOWER = SPATULA    # slice of the spatula pose
POSES = 2 * POSE_DIM  # the 12-D [leader | follower] vector of actions and observation.state

__all__ = ["ACTION", "CLOCK_HARMONICS", "ENV_STATE", "FOLLOWER", "IMAGE", "LEADER", "POSES", "POSE_DIM", "STATE",
           "clock_width", "labelled_clock", "leader_clock"]


CLOCK_HARMONICS = 6  # sin/cos pairs of the phase progress: up to 6 periods in a phase (a serve's 3 strokes need 3)


def clock_width(phases: int) -> int:
    """Channels of the leader's clock for a task with `phases` phase labels (`leader_clock`)."""
    return phases + 1 + 2 * CLOCK_HARMONICS


def leader_clock(phase: np.ndarray, progress: np.ndarray, phases: int) -> np.ndarray:
    """(..., clock_width(phases)) the leader's phase (one-hot) and its progress p (0 -> 1 through the phase): p
    itself and sin/cos(2 pi k p), k = 1..CLOCK_HARMONICS. What the follower reads beside the wok's pose with
    `phase_input`: the leader's plan knows both, and the demonstrations' labels give them in training."""
    phase, progress = np.asarray(phase, dtype=int), np.asarray(progress, dtype=np.float64)
    angles = 2 * np.pi * progress[..., None] * np.arange(1, CLOCK_HARMONICS + 1)
    return np.concatenate([np.eye(phases)[phase], progress[..., None], np.sin(angles), np.cos(angles)], -1)


def labelled_clock(phase: np.ndarray, phases: int) -> np.ndarray:
    """(T, clock_width(phases)) the clock of a motion from its (T,) phase labels alone (a demonstration's, or
    a recorded wok motion's): the progress through each run of one phase (motions.phase_progress)."""
    phase = np.asarray(phase, dtype=int)
    return leader_clock(phase, phase_progress(phase), phases)
