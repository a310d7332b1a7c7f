"""The top-camera displacement against the simulator's privileged delta, across content types and lighting.

The scripted a/b/c/d motion (3 cycles) for every content type, with the default lights and with
`lighting_randomization=0.4` (intensity x U(0.6, 1.4), per-channel tint x U(0.8, 1.2)), several seeds; the
vision pipeline (stirfry_policy.vision) on each 10 Hz frame of the 96 px top camera. Reports the mean
absolute error, the mean signed error (bias), the correlation, and the frames where no wok was found; for the
scenes drawn now and, in the same run, at full detail (`stirfry_tasks.render_meshes.full_detail`: the Panda's own
meshes and SAPIEN's sphere, the images before the low-polygon meshes).
Writes benchmarks/results/vision_accuracy.json.   Usage: python benchmarks/vision_accuracy.py [--seeds 2]
"""

from __future__ import annotations

import argparse
import contextlib
from pathlib import Path

import numpy as np
from tqdm import tqdm

from bench_common import camera_run, save_result
from stirfry_tasks.content import CONTENT_TYPES
from stirfry_tasks.motions import scripted_stir_fry
from stirfry_tasks.render_meshes import full_detail

RESULTS = Path(__file__).parent / "results" / "vision_accuracy.json"
LIGHTING = (0.0, 0.4)
FRAME_EVERY = 5  # 10 Hz


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=2)
    args = parser.parse_args()
    actions, *_ = scripted_stir_fry(n_cycles=3)
    runs = [(k, light, seed) for k in sorted(CONTENT_TYPES) for light in LIGHTING for seed in range(args.seeds)]
    frames = np.arange(0, len(actions), FRAME_EVERY)
    pairs = {}
    for kind, light, seed in tqdm(runs, desc="episodes"):
        for scenes, drawn in (("now", contextlib.nullcontext), ("full_detail", full_detail)):
            with drawn():  # the scene is built at the rollout's reset, inside
                r = camera_run(actions, kind, seed, lighting=light, every=FRAME_EVERY)
            pairs.setdefault(scenes, {}).setdefault((kind, light), []).extend(zip(r["camera"][frames], r["before"][frames]))
    result = {}
    for scenes, by_case in pairs.items():
        rows, pairs_all = {}, []
        for (kind, light), p in by_case.items():
            image, truth = np.array(p).T
            seen = np.isfinite(image)
            err = image[seen] - truth[seen]
            pairs_all.append(err)
            rows[f"{kind}, lighting {light}"] = dict(frames=len(p), missed=int((~seen).sum()), mae=round(float(np.abs(err).mean()), 4),
                                                     bias=round(float(err.mean()), 4),
                                                     r=round(float(np.corrcoef(image[seen], truth[seen])[0, 1]), 3))
        everything = np.concatenate(pairs_all)
        result[scenes] = dict(overall=dict(mae=round(float(np.abs(everything).mean()), 4),
                                           bias=round(float(everything.mean()), 4)), per_case=rows)
    save_result(RESULTS, dict(motion="scripted_stir_fry(n_cycles=3)", seeds=args.seeds, camera="96 px top, 10 Hz",
                              goal_mae=0.03, **result["now"], full_detail=result["full_detail"]))


if __name__ == "__main__":
    main()
