"""`make demo`: the main job end to end on small defaults, everything written under outputs/demo/.

Stages: (1) scripted stir-fry in StirFry-v1 for every content type (video, delta curves, metrics);
later stages (demonstrations -> LeRobot dataset -> training -> closed-loop lerobot-eval) run when built,
and the demo says which are still missing.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from stirfry_tasks import CONTROL_FREQ
from stirfry_tasks.content import CONTENT_TYPES
from stirfry_tasks.motions import scripted_stir_fry

from .rollout import plot_displacement, run, save_json, save_video

MISSING = [
    ("demonstrations -> LeRobot dataset (stirfry-data generate)", "issue 4"),
    ("DMP leader + Structured-Transformer training (lerobot-train)", "issue 5/6"),
    ("closed-loop evaluation (lerobot-eval --env.type=stirfry)", "issue 6/7"),
]


def scripted_stage(out: Path, cycles: int, seed: int) -> dict:
    actions, *_ = scripted_stir_fry(n_cycles=cycles)
    rollouts = {}
    for kind in sorted(CONTENT_TYPES):
        rollouts[kind] = run(actions, seed=seed, render=kind == "rice", content=kind, progress=f"scripted {kind}")
    save_video(rollouts["rice"].frames, out / "scripted_rice.mp4", fps=CONTROL_FREQ)
    plot_displacement(rollouts, out / "scripted_displacement.png", dt=1.0 / CONTROL_FREQ)
    metrics = {kind: r.metrics() for kind, r in rollouts.items()}
    save_json(metrics, out / "scripted_metrics.json")
    return metrics


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("outputs/demo"))
    parser.add_argument("--cycles", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    start = time.time()
    print(f"[demo] 1/{1 + len(MISSING)} scripted stir-fry in StirFry-v1 -> {args.out}")
    metrics = scripted_stage(args.out, args.cycles, args.seed)
    for kind, m in metrics.items():
        print(f"  {kind:<11} cycle max delta {m['cycle_max_displacement']}  spill {m['spilled_particles']}"
              f"  max spatula-wok force {m['max_spatula_wok_force_N']} N")
    for i, (stage, issue) in enumerate(MISSING, start=2):
        print(f"[demo] {i}/{1 + len(MISSING)} {stage}: not built yet ({issue})")
    print(f"[demo] done in {time.time() - start:.0f} s; outputs in {args.out}/")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
