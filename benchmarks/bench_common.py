"""What every benchmark does with its result: stamp the commit, write the committed JSON, print it."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path


def save_result(path: Path, result: dict) -> None:
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                            cwd=Path(__file__).parent).stdout.strip()
    result = {**result, "commit": commit}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


def camera_run(actions, content: str, seed: int, lighting: float = 0.0, every: int = 5) -> dict:
    """Execute `actions` in StirFry-v1 with the 96 px top camera measured every `every` steps (10 Hz).

    Per step t: `camera[t]`, the vision displacement of the frame before the step (NaN between frames or
    where no wok was found); `before[t]` / `after[t]`, the simulator's delta before / after the step; `spill`."""
    import gymnasium as gym
    import numpy as np

    import stirfry_tasks  # noqa: F401  registers StirFry-v1
    from lerobot_policy_stirfry.vision import measure

    env = gym.make("StirFry-v1", obs_mode="state", render_backend="cpu", content=content, top_camera_size=96,
                   lighting_randomization=lighting)
    camera, before, after = (np.full(len(actions), np.nan) for _ in range(3))
    try:
        env.reset(seed=seed)
        info = env.unwrapped.get_info()
        for t, a in enumerate(actions):
            if t % every == 0:
                m = measure(env.unwrapped.top_image()[0].numpy())
                camera[t] = np.nan if m is None else m.displacement
            before[t] = info["displacement"].item()
            *_, info = env.step(a)
            after[t] = info["displacement"].item()
        spill = int(info["spill_count"].item())
    finally:
        env.close()
    return dict(camera=camera, before=before, after=after, spill=spill)
