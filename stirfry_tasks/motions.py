"""The scripted canonical stir-fry motion (static a, then cycles of push b, rotate/tilt c, pull back d).

Connection points between phases are poses; each phase moves between its two connection points along a
minimum-jerk profile, so position, velocity and acceleration are continuous at every boundary. The spatula
follows the wok with a fixed offset, a lag and a reduced amplitude: a sanity motion for tests and the base
that the demonstrator (stirfry_datasets.demonstrator) perturbs into a human-like one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from .agents import SPATULA_REST_POSITION, WOK_REST_POSITION, blade_resting_height
from .spec import CYCLE_REARM, CYCLE_START, DEFAULT_TASK

PHASES = ("a", "b", "c", "d")  # static, push forward, rotate/tilt, pull back
DEMO_TEMPO_RANGE = (0.8, 1.25)  # speed factors the demonstrator draws from; 1.25 is the fastest demo


@dataclass(frozen=True)
class CycleShape:
    push: float = 0.11          # forward travel of the wok in phase b [m]
    lift: float = 0.015         # rise during the tilt [m]
    tilt: float = 0.40          # pitch of the tilt, front edge up [rad]
    durations: tuple[float, float, float] = (0.45, 0.25, 0.30)  # phases b, c, d [s]
    static: float = 0.5         # phase a [s]

    def scaled(self, speed: float) -> "CycleShape":
        return CycleShape(self.push, self.lift, self.tilt, tuple(d / speed for d in self.durations), self.static)


def phases_of_wok_motion(wok: np.ndarray, dt: float, speed: float = 0.03, pitch_rate: float = 0.15,
                         smooth: int = 5) -> np.ndarray:
    """(T,) phase index (into PHASES) of each step of a (T, 6) wok trajectory, read from the motion itself, so
    that any method's executed wok can be split by phase: c while the front edge rises (pitch falling faster
    than `pitch_rate` rad/s), else b moving forward faster than `speed` m/s, d moving back or the pitch
    returning, a otherwise. Rates are taken after a `smooth`-step moving average (tremor)."""
    wok = np.asarray(wok, dtype=np.float64)
    kernel = np.ones(smooth) / smooth
    pad = smooth // 2
    x, pitch = (np.convolve(np.pad(wok[:, d], pad, mode="edge"), kernel, mode="valid")[:len(wok)] for d in (0, 4))
    vx, wp = np.gradient(x, dt), np.gradient(pitch, dt)
    return np.select([wp < -pitch_rate, vx > speed, (vx < -speed) | (wp > pitch_rate)],
                     [PHASES.index("c"), PHASES.index("b"), PHASES.index("d")], PHASES.index("a"))


def phase_progress(phase: np.ndarray) -> np.ndarray:
    """(T,) 0 -> 1 through each run of equal phase labels."""
    out = np.zeros(len(phase))
    starts = np.flatnonzero(np.r_[True, phase[1:] != phase[:-1]])
    for a, b in zip(starts, np.r_[starts[1:], len(phase)]):
        out[a:b] = np.arange(1, b - a + 1) / (b - a)
    return out


def press_into_bowl(depth: float = 0.01, steps: int = 150, ramp: int = 60,
                    spot: tuple[float, float] = (0.0, -0.06)) -> tuple[np.ndarray, float]:
    """A still wok and the blade lowered over `ramp` steps (then held) to `depth` below the height where it
    first meets the bowl, at `spot` (blade centre in the wok frame, clear of the content at the bottom centre).
    -> (actions[steps, 12], that first-contact height of the blade centre [m, world])."""
    x, y = spot
    meet = WOK_REST_POSITION[2] + blade_resting_height(x, y, Rotation.identity())
    rest = np.concatenate(rest_poses())
    actions = np.repeat(rest[None], steps, 0)
    actions[:, 6:8] = WOK_REST_POSITION[:2] + [x, y]
    actions[:, 8] = rest[8] + (meet - depth - rest[8]) * np.minimum(1.0, np.arange(steps) / ramp)
    return actions, float(meet)


def min_jerk(s: np.ndarray) -> np.ndarray:
    return s**3 * (10 - 15 * s + 6 * s**2)


# Where a parked spatula waits (world frame, identity orientation): 14 cm above its rest height and beside the
# wok's rim on the right arm's side, clear of the wok through its whole motion.
SPATULA_PARKED_POSITION = np.array([0.42, -0.30, 0.30])


def park_spatula(steps: int, dt: float, seconds: float = 0.8) -> np.ndarray:
    """(steps, 6) spatula poses that take the blade out of the wok and keep it parked: straight up from its
    rest pose over the first half of `seconds`, then sideways to SPATULA_PARKED_POSITION (minimum jerk each),
    so it does not sweep through the food on its way out."""
    _, rest = rest_poses()
    above = rest.copy()
    above[2] = SPATULA_PARKED_POSITION[2]
    parked = np.concatenate([SPATULA_PARKED_POSITION, np.zeros(3)])
    t = np.arange(1, steps + 1) * dt
    half = seconds / 2
    up = min_jerk(np.clip(t / half, 0, 1))[:, None]
    out = min_jerk(np.clip((t - half) / half, 0, 1))[:, None]
    return rest + up * (above - rest) + out * (parked - above)


def rest_poses() -> tuple[np.ndarray, np.ndarray]:
    zero = np.zeros(3)
    return np.concatenate([WOK_REST_POSITION, zero]), np.concatenate([SPATULA_REST_POSITION, zero])


def connection_points(shape: CycleShape) -> np.ndarray:
    """(4, 6) wok poses at the start of b, c, d and the end of d (= start of the next cycle)."""
    start, _ = rest_poses()
    pushed = start + [shape.push, 0, 0, 0, 0, 0]
    tilted = pushed + [0, 0, shape.lift, 0, -shape.tilt, 0]
    return np.stack([start, pushed, tilted, start])


def wok_trajectory(shape: CycleShape, n_cycles: int, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(left[T, 6], phase[T] as index into PHASES, cycle[T]) sampled every dt."""
    points = connection_points(shape)
    poses, phases, cycles = [], [], []
    n_static = int(round(shape.static / dt))
    poses.append(np.repeat(points[:1], n_static, axis=0))
    phases.append(np.zeros(n_static, int))
    cycles.append(np.zeros(n_static, int))
    for k in range(n_cycles):
        for p, duration in enumerate(shape.durations):
            n = max(2, int(round(duration / dt)))
            s = min_jerk(np.arange(1, n + 1) / n)[:, None]
            poses.append(points[p] + s * (points[p + 1] - points[p]))
            phases.append(np.full(n, p + 1))
            cycles.append(np.full(n, k + 1))
    return np.concatenate(poses), np.concatenate(phases), np.concatenate(cycles)


def follow(left: np.ndarray, dt: float, lag: float = 0.03, gain: float = 0.9) -> np.ndarray:
    """Spatula poses that copy the wok's motion (about its rest pose) with a lag and a gain."""
    wok_rest, spatula_rest = rest_poses()
    shift = int(round(lag / dt))
    delayed = np.concatenate([np.repeat(left[:1], shift, axis=0), left[: len(left) - shift]])
    return spatula_rest + gain * (delayed - wok_rest)


def scripted_stir_fry(n_cycles: int = 3, dt: float = 0.02, speed: float = 1.0, shape: CycleShape = CycleShape()):
    """12-D world-frame actions [left 6 | right 6] for the sanity motion, with phase and cycle labels."""
    left, phase, cycle = wok_trajectory(shape.scaled(speed), n_cycles, dt)
    return np.concatenate([left, follow(left, dt)], axis=1), phase, cycle


# ---- serving (WokServe-v1)
SERVE_PHASES = ("static", "lift", "pour", "scrape", "return")
WOK_LIP = np.array([0.168, 0.0, -0.004])  # the front lip's middle in the wok frame (rim + half the lip, lip height)


@dataclass(frozen=True)
class ServeShape:
    """The nominal serve: lift the wok with its front lip over the plate, tilt it front edge down about the lip,
    hold it tilted while the spatula scrapes, bring it back."""

    lift_height: float = 0.30     # rim centre height once lifted [m]
    lip_height: float = 0.05      # the lip's height above the plate while pouring [m] (3 cm above its rim)
    lip_ahead: float = -0.04      # the lip's x relative to the plate centre while pouring [m] (the arm's reach)
    tilt: float = 1.15            # pitch of the pour, front edge down [rad] (66 deg; the wok arm reaches 1.2)
    durations: tuple[float, float, float, float] = (1.2, 1.6, 2.4, 1.4)  # lift, pour, scrape, return [s]
    static: float = 0.4           # at rest before the lift [s]
    shake: float = 0.0            # while scraping, the wok may be shaken forward and back by this much [m] ...
    shake_hz: float = 2.5         # ... at this rate: at 66 deg the bowl's front wall meets the lip nearly level
                                  # (7 deg downhill), where sticky pieces rest, and 2 cm jolts slide them off
                                  # without the spatula (benchmarks/serve.py, row wok_alone_shaken)


def wok_pose_about_lip(lip: np.ndarray, pitch: float) -> np.ndarray:
    """(6,) the wok pose whose front lip is at `lip` (world) when pitched by `pitch` (front edge down > 0)."""
    rot = Rotation.from_euler("xyz", [0.0, pitch, 0.0])
    return np.concatenate([lip - rot.apply(WOK_LIP), [0.0, pitch, 0.0]])


def serve_connection_points(shape: ServeShape, plate: np.ndarray) -> np.ndarray:
    """(3, 6) wok poses: at rest, lifted with the lip over the plate, tilted about the lip."""
    rest, _ = rest_poses()
    lip_over = np.array([plate[0] + shape.lip_ahead, plate[1], shape.lift_height + WOK_LIP[2]])
    lifted = wok_pose_about_lip(lip_over, 0.0)
    tilted = wok_pose_about_lip(np.array([lip_over[0], lip_over[1], plate[2] + shape.lip_height]), shape.tilt)
    return np.stack([rest, lifted, tilted])


def serve_wok_trajectory(shape: ServeShape, plate: np.ndarray, dt: float, total: int | None = None):
    """(left[T, 6], phase[T] index into SERVE_PHASES): static, lift, pour (the tilt turns about the lip, which
    descends toward the plate), scrape (held tilted and shaken), return (the way back), then at rest (static
    again) until `total` steps."""
    rest, lifted, tilted = serve_connection_points(shape, plate)
    lip_up = lifted[:3] + WOK_LIP
    lip_down = tilted[:3] + Rotation.from_euler("xyz", tilted[3:]).apply(WOK_LIP)
    n_static = int(round(shape.static / dt))
    poses, phases = [np.repeat(rest[None], n_static, 0)], [np.zeros(n_static, int)]
    n = [max(2, int(round(d / dt))) for d in shape.durations]
    s = [min_jerk(np.arange(1, k + 1) / k)[:, None] for k in n]
    poses.append(rest + s[0] * (lifted - rest))
    pour = [wok_pose_about_lip(lip_up + u * (lip_down - lip_up), u * shape.tilt) for u in s[1][:, 0]]
    poses.append(np.array(pour))
    held = np.repeat(tilted[None], n[2], 0)
    t = np.arange(n[2]) * dt
    window = np.sin(np.pi * np.arange(1, n[2] + 1) / n[2]) ** 2  # the shake fades in and out
    held[:, 0] += shape.shake * window * np.sin(2 * np.pi * shape.shake_hz * t)
    poses.append(held)
    back = np.concatenate([np.array(pour[::-1]), lifted + s[0] * (rest - lifted)])  # untilt, then down
    idx = np.linspace(0, len(back) - 1, n[3]).round().astype(int)
    poses.append(back[idx])
    for p, k in enumerate(n, start=1):
        phases.append(np.full(k, p))
    left, phase = np.concatenate(poses), np.concatenate(phases)
    if total is not None and total > len(left):
        left = np.concatenate([left, np.repeat(left[-1:], total - len(left), 0)])
        phase = np.concatenate([phase, np.full(total - len(phase), SERVE_PHASES.index("static"))])
    return left, phase


def label_stir_fry(left: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(phase[T] into PHASES, cycle[T]) of a recorded (T, 6) stir-fry wok motion: cycles by StirFry-v1's own rule
    (a cycle starts when the wok passes spec.CYCLE_START forward of where it started, having come back within
    spec.CYCLE_REARM), a until the first; in each cycle b up to the most forward point, c until the strongest
    tilt after it, d to the next cycle start."""
    forward = left[:, 0] - left[0, 0]
    starts, armed = [], True
    for i, f in enumerate(forward):
        if armed and f > CYCLE_START:
            starts.append(i)
            armed = False
        elif f < CYCLE_REARM:
            armed = True
    phase, cycle = np.zeros(len(left), int), np.zeros(len(left), int)
    bounds = starts + [len(left)]
    for k, (s, e) in enumerate(zip(bounds[:-1], bounds[1:]), start=1):
        cycle[s:e] = k
        peak = s + int(np.argmax(forward[s:e]))
        tilt = peak + int(np.argmax(np.abs(left[peak:e, 4])))
        phase[s:peak], phase[peak:tilt], phase[tilt:e] = 1, 2, 3
    return phase, cycle


def label_serve(left: np.ndarray, rise: float = 0.005, tilt: float = 0.03, held: float = 0.98,
                back: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """(phase[T] into SERVE_PHASES, cycle[T] = 0) of a recorded (T, 6) serve of the wok: static until it has
    risen `rise` above where it started, lift until it tilts front edge down (pitch > `tilt`), pour until the
    pitch reaches `held` of its largest, scrape while it stays there, return until it is back within `back` of
    where it started and untilted, static (at rest) after. (The thresholds sit a few times above a human's
    tremor: 1 mm, 0.3 deg RMS.)"""
    pitch, up = left[:, 4], left[:, 2] - left[0, 2]
    phase = np.zeros(len(left), int)
    lifted = np.flatnonzero(up > rise)
    if not len(lifted):
        return phase, np.zeros(len(left), int)
    tilting = np.flatnonzero(pitch > tilt)
    top = held * pitch.max()
    at_top = np.flatnonzero(pitch >= top)
    t_lift = lifted[0]
    t_pour = tilting[0] if len(tilting) else len(left)
    t_scrape = at_top[0] if len(at_top) and pitch.max() > tilt else len(left)
    t_return = at_top[-1] + 1 if len(at_top) and pitch.max() > tilt else len(left)
    home = (np.linalg.norm(left[:, :3] - left[0, :3], axis=1) < back) & (np.abs(pitch) < tilt)
    rested = np.flatnonzero(home[t_return:])
    t_rest = t_return + rested[0] if len(rested) else len(left)
    phase[t_lift:] = SERVE_PHASES.index("lift")
    phase[t_pour:] = SERVE_PHASES.index("pour")
    phase[t_scrape:] = SERVE_PHASES.index("scrape")
    phase[t_return:] = SERVE_PHASES.index("return")
    phase[t_rest:] = SERVE_PHASES.index("static")
    return phase, np.zeros(len(left), int)


TASK_PHASES = {"StirFry-v1": PHASES, "WokServe-v1": SERVE_PHASES}  # what a `phase` label indexes, per task


def label_wok_motion(left: np.ndarray, task: str = DEFAULT_TASK) -> tuple[np.ndarray, np.ndarray]:
    """The suite's one phase labelling of a recorded wok motion (T, 6), per task: (phase[T], cycle[T])."""
    labellers = {"StirFry-v1": label_stir_fry, "WokServe-v1": label_serve}
    if task not in labellers:
        raise ValueError(f"no phase labelling for task {task!r}; the suite's tasks are {', '.join(labellers)}")
    return labellers[task](np.asarray(left, dtype=np.float64))
