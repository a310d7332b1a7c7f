"""What the recorded motions ask of the Panda's joints: executed joint speeds against the published q_dot_max.

Reads a StirFry dataset's `joints.position` (both arms, the positions the simulation reached at 50 Hz) and, per
episode and arm, the joint speeds by central differences at the control rate (as `stirfry_tasks.limits` reads
a motion), each over its joint's q_dot_max. Reported per group of scales (the scale-1 demonstrations, the
paper's scaled copies below and above 1) and arm: the median and the largest of the episodes' peak ratio,
the joint that peaks most often, the share of control steps with some joint over its limit, and the
episodes that stay within it. Beside them, the commanded tool poses' (`action`) peak angular speed over the
Panda's end-effector limit (2.5 rad/s): where it is over 1, the motion asked for is beyond the arm before any
IK. A ratio above 1 is a motion a real Panda would refuse.

Writes benchmarks/results/joint_speed.json.   Usage: python benchmarks/joint_speed.py --dataset DIR
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from bench_common import save_result

RESULTS = Path(__file__).parent / "results" / "joint_speed.json"
ARMS = {"wok arm": slice(0, 7), "spatula arm": slice(7, 14)}  # joints.position: [wok arm 7 | spatula arm 7]
GROUPS = {"scale 1 (the demonstrations)": lambda s: s == 1.0, "scaled copies, scale < 1": lambda s: s < 1.0,
          "scaled copies, scale > 1": lambda s: s > 1.0}


def episode_loads(qpos: np.ndarray, actions: np.ndarray, dt: float) -> dict[str, dict]:
    """Per arm: the peak of |q_dot| / q_dot_max over the episode, the joint (1-7) where it peaks, the share of
    steps with some joint over its limit, and the commanded tool's peak angular speed over its limit."""
    from stirfry_tasks.limits import TOOL_ANGULAR_SPEED, joint_speed_ratios, tool_rates
    from stirfry_tasks.spec import SPATULA, WOK

    out = {}
    for (arm, joints), tool in zip(ARMS.items(), (WOK, SPATULA)):
        r = joint_speed_ratios(qpos[:, joints], dt)
        angular = tool_rates(actions[:, tool], dt)[2]
        out[arm] = dict(peak=float(r.max()), joint=int(np.unravel_index(r.argmax(), r.shape)[1]) + 1,
                        over_share=float((r.max(1) > 1).mean()), commanded_angular=float(angular.max() / TOOL_ANGULAR_SPEED))
    return out


def group_summary(loads: list[dict]) -> dict:
    peaks = np.array([x["peak"] for x in loads])
    joints = np.bincount([x["joint"] for x in loads], minlength=8)
    return dict(episodes=len(loads), median_peak_ratio=round(float(np.median(peaks)), 2),
                largest_peak_ratio=round(float(peaks.max()), 2), joint_peaking_most=int(joints.argmax()),
                steps_over_share=round(float(np.mean([x["over_share"] for x in loads])), 3),
                median_commanded_angular_ratio=round(float(np.median([x["commanded_angular"] for x in loads])), 2),
                episodes_within=int((peaks <= 1).sum()))


def main(argv=None) -> None:
    from stirfry_datasets.record import read_episodes, read_splits
    from stirfry_tasks.spec import ACTION, CONTROL_FREQ

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", type=Path, required=True, help="a StirFry-v1 dataset (stirfry-data generate)")
    args = p.parse_args(argv)
    splits = read_splits(args.dataset)
    meta = {e["episode_index"]: e for e in splits["episodes"]}
    loads = {e: episode_loads(cols["joints.position"], cols[ACTION], 1 / CONTROL_FREQ)
             for e, cols in read_episodes(args.dataset, ("joints.position", ACTION)).items()}
    rows = {}
    for group, member in GROUPS.items():
        chosen = [e for e in loads if member(float(meta[e]["scale"]))]
        if chosen:
            rows[group] = {arm: group_summary([loads[e][arm] for e in chosen]) for arm in ARMS}
    save_result(RESULTS, dict(dataset=str(args.dataset), made=splits.get("made"), rows=rows,
                              command=f"python benchmarks/joint_speed.py --dataset {args.dataset}"))


if __name__ == "__main__":
    main()
