"""WokFlip-v1: what a toss within the Panda's published limits can do to the content.

A toss is a motion of the wok arm from its rest posture and back, in one of two families (`--family`), each
channel the sum of two smooth bumps (sin^2, centred at 30 % and 70 % of the toss, 60 % wide), so that a toss can
wind up, throw, flick and catch:
  joint      joints 1, 2, 4, 6 and 7 each move by their two bumps (10 amplitudes): any direction the arm moves
             fastest in, the wok's orientation free;
  cartesian  the wok's rim centre travels along a horizontal direction and up and down, and the wok tilts its far
             edge up about the axis across that direction (the direction and 6 amplitudes), through the arm's IK:
             the cook's jab, bounce and flick;
  bangbang   the same three channels, each a there-and-back excursion at constant acceleration (what reaches an
             excursion fastest under an acceleration limit, and sustains the wok's fall faster than gravity for
             longest), shifted in time against each other (the direction, 3 excursions, 2 shifts); its search
             starts from a 9 cm bounce, which lifts the whole pile within the limits. Its duration is the shortest at which the
executed motion stays within every limit of `stirfry_tasks.limits` (joint velocity and torque, the tool's
speed, acceleration, angular speed and angular acceleration), found by bisection on the planned path with a 5 %
margin, within the Panda's joint ranges and 1 cm clear of the table; the executed motion is checked against them, and a toss over any limit in the simulator (the PD drive
overshoots a sharp plan) is played again slower, twice at most; one still over them scores worst.

Per content type, a cross-entropy search over the family's parameters looks for the toss that flips the content
best (`--objective flip`, the score: the airborne peak, capped at 0.6, minus the turnover, minus 5 x the share
spilled; `--objective airborne`: the airborne peak alone, less the spill, a search for the lift a flip needs; a motion that
passes through the rest position is two tosses by the task's rule, and its better one counts), one motion per
candidate, in WokFlip-v1 with 200 particles, each candidate on its own content draw. Reported: the best
airborne share and the best (lowest) turnover any candidate reached, the best-scoring toss and its limit
loads, and that toss again on `--check-seeds` fresh contents; beside them, the fastest horizontal speed of the
wok's rim centre per direction that the joint velocity limits alone allow from the rest posture (a linear
programme), to show which limits bind. Ablation in the same run: the best toss played
faster than the limits allow (`--faster`, duration / 1.5), to show whether the limits are what binds.

Figures beside the JSON: `*_search.png` (every toss tried) and `*_filmstrip.png` (each content's best toss, side
camera); `--figures RESULTS` draws them again from a results file.
  Usage: python benchmarks/flip_limits.py [--contents rice vegetables sauce --generations 10 --population 14
         --workers 2 --out benchmarks/results/flip_limits.json]
"""

from __future__ import annotations

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from bench_common import save_result  # noqa: E402
from stirfry_tasks.envs.wok_flip import AIRBORNE_GOAL, TURNOVER_GOAL  # noqa: E402  the toss rule

OUT = Path(__file__).parent / "results" / "flip_limits.json"
DT = 0.02
JOINTS = (0, 1, 3, 5, 6)          # joints 1, 2, 4, 6 and 7 of the wok arm move (base swing, reach, height, wrist
                                  # tilt, the wok's swing about the flange); 3 and 5 hold
CENTRES, WIDTH = (0.3, 0.7), 0.6  # the bumps, as fractions of the toss's duration
LEAD, SETTLE = 0.3, 1.0           # [s] still before the toss, and after it for the content to land
MARGIN = 0.95                     # the planned path's worst limit use
TABLE_GAP = 0.01                  # [m] the least room a toss leaves between the wok's bottom and the table
SCORE_AIRBORNE_CAP = 0.6
WORST = -2.0                      # the score of a toss out of reach or over a limit as executed


def bumps(tau: np.ndarray) -> np.ndarray:
    """(T, 2) the two bump profiles at toss phases `tau` in [0, 1]."""
    out = np.zeros((len(tau), len(CENTRES)))
    for k, c in enumerate(CENTRES):
        u = (tau - (c - WIDTH / 2)) / WIDTH
        inside = (u >= 0) & (u <= 1)
        out[inside, k] = np.sin(np.pi * u[inside]) ** 2
    return out


def joint_path(amplitudes: np.ndarray, duration: float, rest: np.ndarray) -> np.ndarray:
    """(T, 7) the wok arm's joint path of one toss (amplitudes (joints, 2) [rad] per moving joint and bump)."""
    tau = np.arange(0, duration + DT / 2, DT) / duration
    path = np.tile(rest, (len(tau), 1))
    path[:, list(JOINTS)] += bumps(np.clip(tau, 0, 1)) @ amplitudes.T
    return path


# The Cartesian family: the wok's rim centre along a horizontal direction (forward-back), its height, and its
# tilt about the horizontal axis across that direction (the far edge up), each the sum of the same two bumps,
# and the direction itself. Parameters (7): direction [rad from +x]; along, height [m] x 2 bumps; tilt [rad] x 2.
CARTESIAN_SCALE = np.array([1.0, 0.05, 0.05, 0.04, 0.04, 0.3, 0.3])  # what one unit of the search's Gaussian is


# The bang-bang family: the same three channels, each a there-and-back excursion at constant acceleration (+A for
# a quarter of its time, -A for half, +A for the last quarter: the motion that reaches an excursion fastest under
# an acceleration limit, and the one that sustains the wok's fall faster than gravity for longest), each over the
# whole toss but shifted in time. Parameters (6): direction [rad]; along, height [m], tilt [rad] excursions; the
# along and tilt channels' starts relative to the height channel's, in toss durations.
BANGBANG_SCALE = np.array([1.0, 0.06, 0.06, 0.3, 0.25, 0.25])
# The bang-bang search's starting mean: a 9 cm bounce straight up and down, which within the limits lifts the whole
# pile off the wok at once (the wok falls faster than gravity for a tenth of a second); nothing turns it over.
BOUNCE = np.array([0.0, 0.0, 0.09, 0.0, 0.0, 0.0])


def bang_bang(excursion: float, start: float, t: np.ndarray) -> np.ndarray:
    """The position (T,) at times `t` (in units of the channel's duration, from `start`) of a there-and-back
    excursion of peak `excursion` at constant acceleration, still outside [start, start + 1]."""
    u = np.clip(t - start, 0.0, 1.0)
    # acceleration +16X, -16X, +16X over quarters [0, .25), [.25, .75), [.75, 1]: peak X at u = 0.5, back at u = 1
    first = 8 * excursion * u ** 2
    middle = excursion * (1 - 8 * (u - 0.5) ** 2)
    last = 8 * excursion * (1 - u) ** 2
    return np.where(u < 0.25, first, np.where(u < 0.75, middle, last))


def cartesian_poses(params: np.ndarray, duration: float, rest_pose: np.ndarray, family: str = "cartesian") -> np.ndarray:
    """(T, 6) world wok poses of one Cartesian or bang-bang toss (`params`: the search's unit-scaled vector)."""
    from scipy.spatial.transform import Rotation

    if family == "cartesian":
        heading, a1, a2, h1, h2, t1, t2 = np.asarray(params) * CARTESIAN_SCALE
        tau = np.arange(0, duration + DT / 2, DT) / duration
        b = bumps(np.clip(tau, 0, 1))
        along, height, tilt = b @ [a1, a2], b @ [h1, h2], b @ [t1, t2]
    else:
        heading, x_along, x_height, x_tilt, s_along, s_tilt = np.asarray(params) * BANGBANG_SCALE
        s_along, s_tilt = np.clip([s_along, s_tilt], -0.5, 0.5)
        first = min(0.0, s_along, s_tilt)
        span = 1.0 + max(0.0, s_along, s_tilt) - first
        tau = first + np.arange(0, span * duration + DT / 2, DT) / duration
        along, height, tilt = (bang_bang(x_along, s_along, tau), bang_bang(x_height, 0.0, tau),
                               bang_bang(x_tilt, s_tilt, tau))
    d = np.array([np.cos(heading), np.sin(heading), 0.0])
    across = np.cross([0.0, 0.0, 1.0], d)
    poses = np.tile(rest_pose, (len(tau), 1))
    poses[:, :3] += along[:, None] * d + height[:, None] * [0.0, 0.0, 1.0]
    poses[:, 3:] = (Rotation.from_rotvec(-tilt[:, None] * across) * Rotation.from_euler("xyz", rest_pose[3:])).as_euler("xyz")
    return poses


class Planner:
    """The arm's kinematics and dynamics off-line (the WokFlip-v1 wok arm's Pinocchio model)."""

    def __init__(self, model, tool_link: int, base_position: np.ndarray, rest: np.ndarray, payload_kg: float,
                 qlimits: np.ndarray):
        self.model, self.tool_link, self.base, self.rest, self.payload = model, tool_link, base_position, rest, payload_kg
        from stirfry_tasks.agents import WOK

        self.qlimits = qlimits  # (7, 2) the Panda's joint ranges
        # the rim centre's lowest height: the bowl's depth and wall below it, tilted or not (a conservative bound)
        self.lowest = TABLE_GAP + WOK.depth + WOK.wall

    def tool_poses(self, path: np.ndarray) -> np.ndarray:
        from scipy.spatial.transform import Rotation

        out = []
        for q in path:
            self.model.compute_forward_kinematics(q)
            pose = self.model.get_link_pose(self.tool_link)
            rpy = Rotation.from_quat(pose.q, scalar_first=True).as_euler("xyz")
            out.append(np.concatenate([pose.p + self.base, rpy]))
        return np.array(out)

    def joints_of(self, poses: np.ndarray) -> np.ndarray | None:
        """(T, 7) the joint path that puts the wok at the world poses (T, 6), each step's IK warm-started at the
        last; None where the IK fails (out of reach)."""
        import sapien
        from scipy.spatial.transform import Rotation

        q, out = self.rest.copy(), []
        for pose in poses:
            target = sapien.Pose(pose[:3] - self.base, Rotation.from_euler("xyz", pose[3:]).as_quat(scalar_first=True))
            q, ok, _ = self.model.compute_inverse_kinematics(self.tool_link, target, initial_qpos=q, max_iterations=200)
            if not ok:
                return None
            out.append(q.copy())
        return np.array(out)

    def path(self, family: str, params: np.ndarray, duration: float) -> np.ndarray | None:
        """(T, 7) the joint path of a toss of `family` lasting `duration`; None where it leaves the Panda's joint
        ranges or the IK's reach, or takes the wok's bottom within 1 cm of the table."""
        if family == "joint":
            path = joint_path(np.asarray(params).reshape(len(JOINTS), len(CENTRES)), duration, self.rest)
        else:
            path = self.joints_of(cartesian_poses(params, duration, self.tool_poses(self.rest[None])[0], family))
        if path is None or (path < self.qlimits[:, 0]).any() or (path > self.qlimits[:, 1]).any():
            return None
        if (self.tool_poses(path)[:, 2] < self.lowest).any():
            return None
        return path

    def load(self, path: np.ndarray):
        from stirfry_tasks.limits import motion_load

        return motion_load(path, self.tool_poses(path), DT, self.model, self.tool_link, self.payload)

    def shortest(self, family: str, params: np.ndarray, low: float = 0.12, high: float = 3.0) -> float | None:
        """The shortest duration [s] at which the toss's planned path stays within MARGIN of every limit (None:
        out of reach, or over the limits even at `high`)."""
        within = lambda duration: (path := self.path(family, params, duration)) is not None \
            and self.load(path).worst <= MARGIN  # noqa: E731
        if not within(high):
            return None
        for _ in range(12):
            mid = (low + high) / 2
            if within(mid):
                high = mid
            else:
                low = mid
        return high


def speed_bounds(planner: Planner, directions_deg=range(0, 360, 15)) -> dict:
    """The fastest horizontal speed [m/s] of the wok's rim centre from the rest posture, per direction (degrees
    from the world's +x), that the joint velocity limits allow with the wok's orientation free: a linear
    programme over the joint velocities (max d . J_v qdot, |qdot_i| <= qdot_max_i)."""
    from scipy.optimize import linprog

    from stirfry_tasks.limits import JOINT_VELOCITY

    planner.model.compute_full_jacobian(planner.rest)
    linear = planner.model.get_link_jacobian(planner.tool_link, local=True)[:3]
    out = {}
    for deg in directions_deg:
        d = np.array([np.cos(np.radians(deg)), np.sin(np.radians(deg)), 0.0])
        lateral = np.cross([0, 0, 1.0], d)
        # the motion along d only: no sideways or vertical speed
        res = linprog(-(d @ linear), A_eq=np.stack([lateral @ linear, linear[2]]), b_eq=[0, 0],
                      bounds=list(zip(-JOINT_VELOCITY, JOINT_VELOCITY)))
        out[int(deg)] = round(float(-res.fun), 3)
    return out


def toss_actions(path: np.ndarray, rest: np.ndarray) -> np.ndarray:
    """One candidate's episode of joint targets: still for LEAD, the toss's path, still for SETTLE."""
    return np.concatenate([np.tile(rest, (int(LEAD / DT), 1)), path, np.tile(rest, (int(SETTLE / DT), 1))])


_WORKER = {}


def _planner(content: str):
    """This process's env of `content` and its planner, built once."""
    from stirfry_tasks.rollout import TaskRollout

    if content not in _WORKER:
        rollout = TaskRollout(task="WokFlip-v1", content=content, camera_hz=None, control_mode="pd_joint_pos",
                              max_episode_steps=1000)
        rollout.reset(seed=0)
        env = rollout.task
        robot = env.left_agent.robot
        names = [link.name for link in robot.get_links()]
        payload = env.num_particles * env.content_params.mass
        planner = Planner(robot.create_pinocchio_model(), names.index("wok_frame"),
                          robot.pose.p[0].cpu().numpy().astype(np.float64),
                          robot.get_qpos()[0].cpu().numpy().astype(np.float64), payload,
                          robot.get_qlimits()[0].cpu().numpy().astype(np.float64))
        _WORKER[content] = (rollout, planner)
    return _WORKER[content]


def evaluate(job) -> dict:
    """One toss of `family` with `params` at its shortest duration within the limits (or `speedup` x faster) on the
    content drawn by `seed`: the task's toss measures and the executed motion's limit loads."""
    content, family, params, seed, speedup, objective = job
    rollout, planner = _planner(content)
    params = np.asarray(params, dtype=np.float64)
    shortest = planner.shortest(family, params)
    if shortest is None:  # out of reach or over the limits: the search's worst score
        return dict(content=content, seed=seed, family=family, params=np.round(params, 4).tolist(), duration_s=None,
                    speedup=speedup, tosses=0, airborne=0.0, turnover=1.0, spilled=0, score=WORST, succeeded=False,
                    within=False, planned_load=None, executed_load=None)
    duration = shortest / speedup
    for _ in range(3):  # within the limits: slowed until the executed motion is too (the PD overshoots a sharp plan)
        path = planner.path(family, params, duration)
        actions = toss_actions(path, planner.rest)
        rollout.reset(seed=seed)
        env = rollout.task
        qpos = []
        for a in actions:
            rollout.step(a)
            qpos.append(env.left_agent.robot.get_qpos()[0].cpu().numpy().astype(np.float64))
        executed = planner.load(np.array(qpos))
        if speedup != 1.0 or executed.worst <= 1.0:
            break
        duration *= 1.02 * np.sqrt(executed.worst)  # accelerations scale with 1 / duration^2
    outcome = env.toss_outcomes()[0].cpu().numpy()  # the task's tosses (a swing through rest makes two)
    if not len(outcome):
        outcome = np.array([[0.0, 1.0, 0.0]])
    scores = [(min(float(a), SCORE_AIRBORNE_CAP) - float(t) if objective == "flip" else float(a))
              - 5 * float(s) / env.num_particles for a, t, s in outcome]
    airborne, turnover, spilled = outcome[int(np.argmax(scores))]  # the candidate's best toss
    within = executed.within
    score = max(scores) if speedup != 1.0 or within else WORST  # still over the limits: the worst score
    return dict(content=content, seed=seed, family=family, params=np.round(params, 4).tolist(), duration_s=round(float(duration), 3),
                speedup=speedup, tosses=int(len(outcome)), airborne=round(float(airborne), 4),
                turnover=round(float(turnover), 4), spilled=int(spilled), score=round(score, 4),
                within=bool(within),
                succeeded=bool(within and airborne >= AIRBORNE_GOAL and turnover <= TURNOVER_GOAL and spilled == 0),
                planned_load=round(planner.load(path).worst, 4), executed_load=executed.to_dict())


def search(content: str, family: str, generations: int, population: int, elites: int, seed: int, pool,
           speedup: float = 1.0, objective: str = "flip") -> dict:
    """Cross-entropy search over the family's parameters (a diagonal Gaussian, its mean and spread refit to the elites
    each generation), every candidate played `speedup` x faster than the limits allow (1: within them)."""
    rng = np.random.default_rng(seed)
    dim = {"joint": len(JOINTS) * len(CENTRES), "cartesian": len(CARTESIAN_SCALE), "bangbang": len(BANGBANG_SCALE)}[family]
    mean, std = np.zeros(dim), np.full(dim, 0.5 if family == "joint" else 1.0)
    if family == "bangbang":  # start from the bounce that lifts the pile (BOUNCE); the search adds travel and tilt
        mean = BOUNCE / BANGBANG_SCALE
    history, best = [], None
    for g in range(generations):
        samples = mean + std * rng.standard_normal((population, dim))
        jobs = [(content, family, s, 1000 * seed + 100 * g + i, speedup, objective) for i, s in enumerate(samples)]
        results = list(pool.map(evaluate, jobs))
        history += [dict(generation=g, **r) for r in results]
        order = np.argsort([-r["score"] for r in results])
        elite = samples[order[:elites]]
        mean, std = elite.mean(0), np.maximum(elite.std(0), 0.05)
        top = results[order[0]]
        if best is None or top["score"] > best["score"]:
            best = top
        print(f"{content} gen {g}: best score {top['score']:+.3f} airborne {top['airborne']:.2f} "
              f"turnover {top['turnover']:+.2f} spilled {top['spilled']} duration {top['duration_s']} s", flush=True)
    return dict(best=best, history=history)


def within_limits(toss: dict) -> bool:
    """Whether a searched toss was played within every limit (files made before each toss kept `within` mark the
    others by their score, exactly WORST)."""
    return toss.get("within", toss["score"] != WORST)


def summarise(history: list[dict]) -> dict:
    """What the tosses tried reached, over those played within the limits: the best airborne share and turnover,
    each also among the tosses that spilled nothing (caught), the best turnover of a caught toss that lifted at
    least AIRBORNE_GOAL, and how many met the whole rule."""
    valid = [h for h in history if within_limits(h)]
    caught = [h for h in valid if h["spilled"] == 0]
    lifted = [h for h in caught if h["airborne"] >= AIRBORNE_GOAL]
    return dict(candidates=len(history), within=len(valid),
                best_airborne=max((h["airborne"] for h in valid), default=None),
                best_turnover=min((h["turnover"] for h in valid), default=None),
                best_caught_airborne=max((h["airborne"] for h in caught), default=None),
                best_caught_turnover=min((h["turnover"] for h in caught), default=None),
                best_lifted_turnover=min((h["turnover"] for h in lifted), default=None),
                candidates_succeeded=sum(h["turnover"] <= TURNOVER_GOAL for h in lifted))


FILMSTRIP_FRAMES = 8  # frames per toss, from its start to 0.6 s after it


def figures(path: Path) -> None:
    """From a results file: `<stem>_search.png` (every candidate within the limits, its airborne share against its
    turnover, per content,
    the rule's corner shaded, and the best score per generation) and `<stem>_filmstrip.png` (each content's best
    toss from the side camera, one row per content, replayed on its search draw)."""
    import json

    import cv2
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = json.loads(path.read_text())
    contents = d["contents"]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    palette = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, (content, c) in enumerate(contents.items()):
        h = [x for x in c["history"] if within_limits(x)]
        for caught, marker in ((True, "o"), (False, "x")):  # x: the toss spilled (not caught)
            pts = [x for x in h if (x["spilled"] == 0) == caught]
            axes[0].scatter([x["turnover"] for x in pts], [x["airborne"] for x in pts], s=14, alpha=0.6, marker=marker,
                            color=palette[i], label=f"{content}{'' if caught else ', spilled'}")
        generations = sorted({x["generation"] for x in h})
        axes[1].plot(generations, [max(x["score"] for x in h if x["generation"] == g) for g in generations],
                     marker="o", color=palette[i], label=content)
    axes[0].axvspan(-1, -0.3, ymin=0.3 / 1.05, ymax=1, color="green", alpha=0.12, label="a toss that meets the rule")
    axes[0].set(xlim=(-1, 1), ylim=(0, 1.05), xlabel="turnover (Spearman, before vs after)",
                ylabel="peak airborne share", title="every toss tried within the limits")
    axes[1].set(xlabel="generation", ylabel="best score in the generation", title="the search")
    for ax in axes:
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path.with_name(path.stem + "_search.png"), dpi=110)
    plt.close(fig)

    from stirfry_tasks.rollout import TaskRollout

    rows = []
    for content, c in contents.items():
        best = c["best"]
        _, planner = _planner(content)
        path_q = planner.path(best.get("family", "joint"), np.asarray(best.get("params", best.get("amplitudes"))).ravel(),
                              best["duration_s"])
        actions = toss_actions(path_q, planner.rest)
        frames = []
        with TaskRollout(task="WokFlip-v1", content=content, camera_hz=None, control_mode="pd_joint_pos",
                         max_episode_steps=len(actions) + 1, render_size=256) as rollout:
            rollout.reset(seed=best["seed"])
            for a in actions:
                rollout.step(a)
                frames.append(rollout.render())
        start, stop = int(LEAD / DT), min(len(frames) - 1, int((LEAD + best["duration_s"] + 0.6) / DT))
        picks = np.linspace(start, stop, FILMSTRIP_FRAMES).round().astype(int)
        rows.append(np.concatenate([frames[i] for i in picks], axis=1))
    cv2.imwrite(str(path.with_name(path.stem + "_filmstrip.png")), cv2.cvtColor(np.concatenate(rows, 0), cv2.COLOR_RGB2BGR))


def main() -> None:
    from stirfry_tasks.provenance import commit_stamp

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--contents", nargs="+", default=["rice", "vegetables", "sauce"])
    p.add_argument("--generations", type=int, default=10)
    p.add_argument("--population", type=int, default=14)
    p.add_argument("--elites", type=int, default=4)
    p.add_argument("--check-seeds", type=int, default=5, help="fresh contents the best toss is replayed on")
    p.add_argument("--faster", type=float, default=1.5, help="the ablation's speed-up beyond the limits")
    p.add_argument("--search-speedup", type=float, default=1.0,
                   help="search with every toss this much faster than the limits allow (ablation; 1: within them)")
    p.add_argument("--family", choices=("joint", "cartesian", "bangbang"), default="joint",
                   help="joint: bumps on joints 1, 2, 4, 6, 7; cartesian: bumps on the wok's travel along a direction "
                        "(searched), its height and its tilt, through the arm's IK; bangbang: the same channels at "
                        "constant acceleration, shifted in time")
    p.add_argument("--objective", choices=("flip", "airborne"), default="flip",
                   help="what the search maximises: flip (the score above) or airborne (the airborne peak alone, "
                        "less 5 x the share spilled: how much of the pile any toss gets off the wok at once)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", type=Path, default=OUT)
    p.add_argument("--figures", type=Path, default=None, metavar="RESULTS",
                   help="only draw the figures of an existing results file (no search)")
    args = p.parse_args()
    if args.figures is not None:
        figures(args.figures)
        return
    commit = commit_stamp()
    from stirfry_tasks.rollout import one_torch_thread

    bounds = speed_bounds(_planner(args.contents[0])[1])
    per_content = {}
    with ProcessPoolExecutor(args.workers, mp_context=get_context("spawn"), initializer=one_torch_thread) as pool:
        for content in args.contents:
            found = search(content, args.family, args.generations, args.population, args.elites, args.seed, pool,
                           args.search_speedup, args.objective)
            best = found["best"]
            checks = [(content, args.family, best["params"], 900_000 + s, args.search_speedup, args.objective)
                      for s in range(args.check_seeds)]
            faster = [(content, args.family, best["params"], 900_000 + s, args.faster, args.objective)
                      for s in range(args.check_seeds)]
            replay, ablation = list(pool.map(evaluate, checks)), list(pool.map(evaluate, faster))
            history = found["history"]
            history = [{k: h[k] for k in ("generation", "airborne", "turnover", "spilled", "score", "duration_s", "within")}
                       for h in history]
            per_content[content] = dict(
                **summarise(history), best=best, replay=replay, faster=ablation,
                replay_succeeded=sum(r["succeeded"] for r in replay),
                faster_succeeded=sum(r["succeeded"] for r in ablation), history=history)
    save_result(args.out, dict(
        benchmark="flip_limits", commit=commit,
        command="python benchmarks/flip_limits.py " + " ".join(sys.argv[1:]),
        family=args.family, objective=args.objective, generations=args.generations, population=args.population, elites=args.elites, particles=200,
        margin=MARGIN, faster=args.faster, search_speedup=args.search_speedup,
        joint_velocity_speed_bound_m_s=bounds, contents=per_content))
    figures(args.out)


if __name__ == "__main__":
    main()
