"""WokServe-v1 with the serve demonstrator: what the spatula adds to the pour.

On N contents per seed (`stirfry_eval.cases`: rice / vegetables / sauce in turn, portions of 150-250 rice
grains' volume), two rows in the same run:
  demonstrator  the serve demonstrator's commanded motion (stirfry_datasets.serve_demonstrator), wok and spatula
  demonstrator_press_6mm  the same with the blade pressed 6 mm into the bowl instead of SERVE_PRESS (4 mm): the
                force a deeper press costs (ablation)
  wok_alone     the same wok motion, the spatula parked beside it (motions.park_spatula): the residue the
                spatula removes
  wok_alone_shaken  the wok alone, shaken 2 cm forward and back at 2.5 Hz while held tilted (ServeShape.shake):
                whether a cook's shake does the spatula's job
Per episode: the shares of particles on the plate (at rest), left in the wok (residue) and spilled, success
(WokServe-v1's rule at the last step), peak spatula-wok force and contact share. Rates with 95 % Wilson
intervals. The top camera's view of the wok once it is back at rest (the last step, 96 px as the datasets
record it) is measured too (`stirfry_policy.vision.residue_coverage`), against the simulator's residue: what a
closed loop that repeats the scrape would read. Beside the JSON: the shares over time of the first content's episodes (`*_shares.png`), a filmstrip
of its demonstrator and still-wok episodes (`*_filmstrip.png`), and their videos in outputs/serve/.
  Usage: python benchmarks/serve.py [--contents 20 --seeds 0 1 2 --workers 2 --out FILE]
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).parent))
from bench_common import save_result  # noqa: E402

METHODS = ("demonstrator", "demonstrator_press_6mm", "wok_alone", "wok_alone_shaken")
DEEP_PRESS = 0.006  # [m] the demonstrator_press_6mm row's press
SHAKE = 0.02  # [m] the wok_alone_shaken row's ServeShape.shake
OUT = Path(__file__).parent / "results" / "serve_demonstrator.json"


VIDEO_EVERY = 2  # render every 2nd control step: 25 fps


def run(job) -> dict:
    from stirfry_datasets.serve_demonstrator import SERVE_PRESS, sample_serve_demo
    from stirfry_policy.vision import residue_coverage
    from stirfry_tasks.motions import park_spatula
    from stirfry_tasks.rollout import TaskRollout
    from stirfry_tasks.spec import CONTROL_FREQ, SPATULA

    method, case, record = job
    actions = sample_serve_demo(case.seed, shake=SHAKE if method == "wok_alone_shaken" else 0.0,
                                press=DEEP_PRESS if method == "demonstrator_press_6mm" else SERVE_PRESS).actions
    if method.startswith("wok_alone"):
        actions[:, SPATULA] = park_spatula(len(actions), 1 / CONTROL_FREQ)
    force, shares, frames = [], [], []
    with TaskRollout(task="WokServe-v1", content=case.material, num_particles=case.particles, camera_hz=None,
                     max_episode_steps=len(actions) + 1, render_size=256 if record else None) as rollout:
        rollout.reset(seed=case.seed)
        for t, a in enumerate(actions):
            _, info = rollout.step(a)
            force.append(info.spatula_wok_force)
            shares.append((info.plate_share, info.residue_share, info.spilled_share))
            if record and t % VIDEO_EVERY == 0:
                frames.append(rollout.render())
        coverage = residue_coverage(rollout.task.top_image()[0].cpu().numpy())
    force = np.array(force)
    series = dict(shares=np.array(shares), force=force, frames=frames) if record else None
    return series, dict(method=method, content=case.material, particles=case.particles, seed=case.seed, success=info.success,
                plate_share_at_rest=round(info.plate_share_at_rest, 4), plate_share=round(info.plate_share, 4),
                residue_share=round(info.residue_share, 4), spilled_share=round(info.spilled_share, 4),
                peak_spatula_wok_force_N=round(float(force.max()), 2),
                spatula_contact_share=round(float(np.mean(force > 0)), 4),
                camera_residue_coverage=None if coverage is None else round(coverage, 5))


RESIDUE_GOAL = 0.02  # the share left in the wok above which the serve policy serves again (its config's residue_goal)


def camera_residue(rows: list[dict], fit_rows: list[dict]) -> dict:
    """How well the camera's coverage reads the simulator's residue: the least-squares share per unit coverage
    (through the origin) fitted on `fit_rows`, the error of the fitted share on `rows`, and, with the fitted
    threshold (RESIDUE_GOAL's coverage), how often the camera agrees that more than RESIDUE_GOAL is left."""
    seen = [r for r in rows if r["camera_residue_coverage"] is not None]
    fit = [r for r in fit_rows if r["camera_residue_coverage"] is not None]
    c, share = (np.array([r[k] for r in fit]) for k in ("camera_residue_coverage", "residue_share"))
    per_coverage = float(c @ share / max(c @ c, 1e-12))
    cam = np.array([r["camera_residue_coverage"] for r in seen]) * per_coverage
    sim = np.array([r["residue_share"] for r in seen])
    over, says_over = sim > RESIDUE_GOAL, cam > RESIDUE_GOAL
    return dict(frames=len(seen), frames_without_wok=len(rows) - len(seen), share_per_coverage=round(per_coverage, 4),
                mean_abs_error=round(float(np.abs(cam - sim).mean()), 4),
                correlation=round(float(np.corrcoef(cam, sim)[0, 1]), 3) if sim.std() > 0 and cam.std() > 0 else None,
                goal=RESIDUE_GOAL, episodes_over_goal=int(over.sum()), detected_over_goal=int((over & says_over).sum()),
                false_alarms=int((~over & says_over).sum()))


FILMSTRIP_TIMES = (0.0, 2.0, 3.5, 5.0, 6.5, 9.8, 15.8)  # [s]


def filmstrip(series: dict[str, dict], path: Path, times=FILMSTRIP_TIMES) -> None:
    """Frames of the human-view camera at `times` [s], one row per method."""
    import cv2

    rows = []
    for s in series.values():
        frames = s["frames"]
        picks = [frames[min(len(frames) - 1, int(round(t * 50 / VIDEO_EVERY)))] for t in times]
        rows.append(np.concatenate(picks, axis=1))
    cv2.imwrite(str(path), cv2.cvtColor(np.concatenate(rows, axis=0), cv2.COLOR_RGB2BGR))


def main(argv=None) -> int:
    from stirfry_eval.cases import sample_cases
    from stirfry_eval.serve import plot_shares, summarise
    from stirfry_tasks import episode_length
    from stirfry_tasks.rollout import one_torch_thread

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--contents", type=int, default=20)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--portion", type=int, nargs=2, default=(150, 250))
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", type=Path, default=OUT)
    p.add_argument("--fit-camera", type=Path, default=None,
                   help="fit the camera's share per unit coverage on this results file's episodes (the development "
                        "sets'), not this run's: for a fresh set")
    args = p.parse_args(argv)
    cases = [c for s in args.seeds for c in sample_cases(args.contents, s, tuple(args.portion))]
    jobs = [(m, c, k == 0) for k, c in enumerate(cases) for m in METHODS]  # the first content is recorded
    with ProcessPoolExecutor(args.workers, mp_context=get_context("forkserver"), initializer=one_torch_thread) as pool:
        results = list(tqdm(pool.map(run, jobs), total=len(jobs), desc="episodes", unit="ep"))
    rows = [row for _, row in results]
    recorded = {row["method"]: series for series, row in results if series is not None}
    from stirfry_eval.plots import save_video

    first = cases[0]
    plot_shares(recorded, f"WokServe-v1, {first.material}, {first.particles} particles, env seed {first.seed}",
                       args.out.with_name(args.out.stem + "_shares.png"))
    filmstrip({m: s for m, s in recorded.items() if m in ("demonstrator", "wok_alone")}, args.out.with_name(args.out.stem + "_filmstrip.png"))
    for method, s in recorded.items():
        save_video(s["frames"], Path("outputs/serve") / f"{args.out.stem}_{method}.mp4", fps=50 // VIDEO_EVERY)
    per_seed = {str(s): {m: summarise([r for r in rows if r["method"] == m and r["seed"] // 1000 == s]) for m in METHODS}
                for s in args.seeds}
    fit_rows = rows if args.fit_camera is None else json.loads(args.fit_camera.read_text())["episodes"]
    save_result(args.out, dict(command="python benchmarks/serve.py " + " ".join(argv if argv is not None else sys.argv[1:]),
                               camera_residue=camera_residue(rows, fit_rows),
                               contents=args.contents, seeds=args.seeds, filmstrip_times=list(FILMSTRIP_TIMES),
                               episode_steps=episode_length("WokServe-v1"), portion=list(args.portion),
                               methods={m: summarise([r for r in rows if r["method"] == m]) for m in METHODS},
                               per_seed=per_seed, episodes=rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
