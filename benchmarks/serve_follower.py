"""The serve policy's follower through the scrape: does the Structured-Transformer make the demonstrated strokes?

The serve demonstrator holds the wok still while its spatula strokes from the back of the bowl to the lip three
times; only tremor moves the wok. A follower generated from the wok's motion alone then has nothing that tells it
when to stroke; one that also reads the leader's clock (`phase_input`, the phase and the progress through it)
does. For demonstrations of the training set and unseen ones (stirfry_datasets.serve_demonstrator,
their own seeds), the follower (`policy.rollout_follower`) is run on the demonstration's wok motion, and the
blade's travel along the bowl (x in the wok's frame, toward the lip) during the scrape is compared with the
demonstrator's, beside how much the wok itself moves then. No simulator: the commanded poses only. Beside the JSON:
the blade's x over the first training and the first unseen demonstration (`*_scrape.png`).
  Usage: python benchmarks/serve_follower.py --policy CKPT [--train-seeds 500 501 502 --unseen-seeds 900 901 902]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from bench_common import save_result  # noqa: E402

OUT = Path(__file__).parent / "results" / "serve_follower.json"
SCRAPE = 3  # motions.SERVE_PHASES index


def blade_x(seed: int, policy) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(wok poses, phases, demonstrator's blade x, follower's blade x) of demo `seed`, x in the wok's frame."""
    from stirfry_datasets.serve_demonstrator import sample_serve_demo
    from stirfry_tasks.poses import pose_in_frame

    demo = sample_serve_demo(seed)
    generated = policy.rollout_follower(demo.left, demo.right[0], demo.phase)
    shown, made = (pose_in_frame(demo.left, s)[:, 0] for s in (demo.right, generated))
    return demo.left, demo.phase, shown, made


def scrape_travel(policy, seed: int) -> dict:
    """The blade's x (wok frame) during the scrape: demonstrator and follower, and the wok's own motion."""
    left, phase, shown, made = blade_x(seed, policy)
    scrape = phase == SCRAPE
    shown, made, wok = shown[scrape], made[scrape], left[scrape]
    return dict(seed=seed, scrape_steps=int(scrape.sum()),
                demonstrator_x_range_mm=round(1000 * float(np.ptp(shown)), 1),
                follower_x_range_mm=round(1000 * float(np.ptp(made)), 1),
                follower_x_rms_to_demonstrator_mm=round(1000 * float(np.sqrt(np.mean((made - shown) ** 2))), 1),
                wok_position_std_mm=round(1000 * float(wok[:, :3].std(0).max()), 2),
                wok_angle_std_deg=round(float(np.degrees(wok[:, 3:].std(0).max())), 2))


def plot_blade_x(policy, seeds: list[int], path: Path) -> None:
    """The blade's x in the wok's frame over a serve, demonstrator against follower, the scrape shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from stirfry_tasks.spec import CONTROL_FREQ

    fig, axes = plt.subplots(len(seeds), 1, figsize=(9, 2.6 * len(seeds)), sharex=True, squeeze=False)
    for ax, seed in zip(axes[:, 0], seeds):
        _, phase, shown, made = blade_x(seed, policy)
        t = np.arange(len(phase)) / CONTROL_FREQ
        ax.fill_between(t, 0, 1, where=phase == SCRAPE, color="0.9", transform=ax.get_xaxis_transform(), label="scrape")
        ax.plot(t, 1000 * shown, label="demonstrator")
        ax.plot(t, 1000 * made, label="follower")
        ax.set_ylabel("blade x in the wok [mm]")
        ax.set_title(f"demo seed {seed}", fontsize=9)
    axes[0, 0].legend(fontsize=8, loc="upper right")
    axes[-1, 0].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    from stirfry_eval.methods import checkpoint_fingerprint
    from stirfry_policy.structured_transformer.modeling_structured_transformer import StructuredTransformerPolicy

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", type=Path, required=True, help="a WokServe-v1 structured_transformer checkpoint")
    p.add_argument("--train-seeds", type=int, nargs="+", default=[500, 501, 502], help="demo seeds it was trained on")
    p.add_argument("--unseen-seeds", type=int, nargs="+", default=[900, 901, 902])
    p.add_argument("--out", type=Path, default=OUT)
    args = p.parse_args(argv)
    policy = StructuredTransformerPolicy.from_pretrained(args.policy)
    if policy.task != "WokServe-v1":
        p.error(f"--policy {args.policy} is a {policy.task} policy; give a WokServe-v1 checkpoint")
    rows = {name: [scrape_travel(policy, s) for s in seeds]
            for name, seeds in (("training_demos", args.train_seeds), ("unseen_demos", args.unseen_seeds))}
    plot_blade_x(policy, [args.train_seeds[0], args.unseen_seeds[0]], args.out.with_name(args.out.stem + "_scrape.png"))
    save_result(args.out, dict(command="python benchmarks/serve_follower.py " + " ".join(argv if argv is not None else sys.argv[1:]),
                               policy=str(args.policy), policy_sha256=checkpoint_fingerprint(args.policy), rows=rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
