"""What every benchmark does with its result: stamp the commit it started at, write the committed JSON, print it."""

from __future__ import annotations

import json
from pathlib import Path

from stirfry_tasks.provenance import commit_stamp

STARTED_AT = commit_stamp()  # the code a benchmark runs is the tree it started from, not the one it ends at


def save_result(path: Path, result: dict) -> None:
    from stirfry_eval.results import save_json

    from stirfry_tasks.render_meshes import VISUAL_MESHES

    result = {**result, "commit": STARTED_AT, "visual_meshes": VISUAL_MESHES}
    save_json(result, path)  # atomic: a half-written results file never replaces a whole one
    print(json.dumps(result, indent=2))


def camera_run(actions, content: str, seed: int, lighting: float = 0.0, every: int = 5) -> dict:
    """Execute `actions` in StirFry-v1 with the 96 px top camera measured every `every` steps (10 Hz).

    Per step t: `camera[t]`, the vision displacement of the frame before the step (NaN between frames or
    where no wok was found); `before[t]` / `after[t]`, the simulator's delta before / after the step; `spill`."""
    import numpy as np

    from stirfry_policy.vision import measure
    from stirfry_tasks.rollout import TaskRollout
    from stirfry_tasks.spec import CONTROL_FREQ

    camera, before, after = (np.full(len(actions), np.nan) for _ in range(3))
    with TaskRollout(content=content, camera_size=96, camera_hz=CONTROL_FREQ // every, lighting_randomization=lighting,
                     max_episode_steps=len(actions) + 1) as rollout:
        obs, info = rollout.reset(seed=seed)
        for t, a in enumerate(actions):
            if obs.new_frame:
                m = measure(obs.image)
                camera[t] = np.nan if m is None else m.displacement
            before[t] = info.displacement
            obs, info = rollout.step(a)
            after[t] = info.displacement
    return dict(camera=camera, before=before, after=after, spill=info.spill_count)


FRAMES = ("world", "wok")  # the frames a coordination follower predicts the spatula in (the policy's follower_frame)


def model_key(name: str, frame: str) -> str:
    """A learned follower's key in coordination.json: its name and the frame it predicts in."""
    return f"{name}_{frame}_frame"


def split_model_key(key: str) -> tuple[str, str | None]:
    """model_key's inverse: (the model's name, its frame), the frame None for a key that names none."""
    for frame in FRAMES:
        if key.endswith(f"_{frame}_frame"):
            return key[: -len(f"_{frame}_frame")], frame
    return key, None
