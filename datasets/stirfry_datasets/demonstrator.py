"""A stochastic, human-like bimanual stir-fry demonstrator.

**Wok (leader, left arm).** The canonical motion of `stirfry_tasks.motions` — static phase a, then K cycles of
push forward b, rotate/tilt c, pull back d between connection points, minimum-jerk within each phase —
with a human's variation drawn per demo: tempo (a speed factor in `DEMO_TEMPO_RANGE`), push / lift / tilt
amplitudes (±15 %), the static phase (0.4-0.8 s), per-cycle phase durations (±8 %) and amplitudes (±6 %),
and tremor: band-limited noise (1 mm, 0.3 deg RMS) from white noise through a 4 Hz low-pass.

**Spatula (follower, right arm).** The spatula works *in the wok's frame* and its motion depends on the
wok's history, nonlinearly and with lag, so it is not a function of the current wok pose. It does a cook's
three jobs, one per moving phase, and alternates contact with free motion:

1. Memory: an exponentially filtered forward speed of the wok, e(t) (time constant 0.25 s), and the wok's
   pitch rate.
2. *Stir* (push forward b, and the static phase a): the blade rests on the bowl and trails the wok's forward
   travel, dx = -A_x tanh(max(e, 0) / v0), with a sideways sweep that grows with |e| and a blade pitch stroke
   k_p tanh(pitch rate / w0): it follows the content up the back wall and keeps the bottom layer moving.
3. *Turn over* (tilt c): the blade lifts off by up to `lift`, rolls its tip up by up to `flip` (a sine-squared
   stroke over the phase, so it leaves and sets down without speed) and is carried `gather` forward over the
   pile, so what lies on it is lifted and turned as the wok throws the content forward; it is back down on
   the bowl, in front of the centre, as the tilt ends.
4. *Gather* (pull back d): on the bowl, the blade is drawn back by `gather` to the centre while the content
   surges forward: it holds back what rides up the front wall, instead of pushing the pile into it.
5. Contact is a resting height, not a fixed offset: on the bowl, the blade's lowest corner (of the blade box
   the URDF builds, at its current orientation) sits `press` below the bowl's inner surface at that corner,
   which the compliant arm turns into a light, bounded contact force. The heights are blended (80 ms), so
   the blade sets down and lifts off smoothly.
6. The blade's pose in the wok frame passes through a critically damped second-order filter (natural
   frequency `omega`), a human arm's low-pass: the blade's strokes lag the wok's history by roughly 2/omega.
   The filter acts in the wok's frame because the cook moves the spatula relative to the wok in the other
   hand; filtered in the world frame, the wok's 0.9 m/s pull-back would swing the blade ~10 cm through the
   bowl, into the pile and the front wall (the cause of the spill and of 40-60 N impacts).
7. The strokes stay within what the compliant arm tracks: rolled 0.35 rad within the tilt, the long tool leaves
   the arm 3-4 cm behind its target, and the blade strikes the bowl as the tilt ends.
8. Tremor as for the wok, drawn independently.

The demonstrator's own randomness for the spatula (tremor and ±10 % jitter of the coupling gains) is drawn
from its own generator, so two samples for the same wok motion give the *floor* of what any model can
reproduce (`follower(left, rng)` with two seeds). `follower(..., noise=False)` is the demonstrator without its
randomness (nominal coupling gains, no tremor): its response to a wok motion, the reference for wok motions
that no demonstration holds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import butter, sosfiltfilt
from scipy.spatial.transform import Rotation

from stirfry_tasks.agents import (SPATULA_REST_POSITION, WOK_REST_POSITION, blade_resting_height, from_bowl_frame,
                                  to_bowl_frame)
from stirfry_tasks.motions import DEMO_TEMPO_RANGE, PHASES, CycleShape, connection_points, min_jerk, phase_progress
from stirfry_tasks.poses import pose_from_frame, pose_in_frame

TILT, PULL_BACK = PHASES.index("c"), PHASES.index("d")
FULL_WOK_FILL = 1.5  # from this many times the usual portion up, the cook's push and tilt are the full wok's
FULL_WOK_PUSH = 0.8  # the full wok's push, a share of the usual push (`portion_push`)
FULL_WOK_TILT = 0.85  # the full wok's tilt, a share of the usual tilt (`portion_tilt`)


@dataclass(frozen=True)
class Coupling:
    lag_speed: float = 0.025     # A_x [m]: how far the blade trails the wok's travel
    sweep: float = 0.015         # sideways sweep amplitude [m]
    v0: float = 0.25             # speed scale of the tanh [m/s]
    pitch_stroke: float = 0.25   # blade pitch stroke [rad]
    w0: float = 1.5              # pitch-rate scale [rad/s]
    press: float = 0.006         # the blade's lowest corner below the inner surface while on the bowl [m]
    lift: float = 0.04           # extra height in the tilt phase [m]
    flip: float = 0.15           # roll of the blade (tip up) while lifted in the tilt phase [rad]
    gather: float = 0.02         # carried forward over the pile in the tilt, drawn back in the pull-back [m]
    omega: float = 18.0          # arm low-pass natural frequency [rad/s]
    memory: float = 0.25         # time constant of e(t) [s]

    def jittered(self, rng: np.random.Generator, rel: float = 0.10) -> "Coupling":
        return Coupling(**{k: v * (1 + rng.uniform(-rel, rel)) for k, v in self.__dict__.items()})


@dataclass
class Demo:
    left: np.ndarray    # (T, 6) world-frame wok poses
    right: np.ndarray   # (T, 6) world-frame spatula poses
    phase: np.ndarray   # (T,) 0..3 = a, b, c, d
    cycle: np.ndarray   # (T,) 0 in phase a, then 1..K

    @property
    def actions(self) -> np.ndarray:
        return np.concatenate([self.left, self.right], axis=1)


def tremor(rng: np.random.Generator, n: int, dt: float, pos_rms: float = 0.001, rot_rms: float = np.radians(0.3)):
    """(n, 6) band-limited noise: white noise through a 4 Hz zero-phase Butterworth low-pass."""
    sos = butter(2, 4.0, fs=1.0 / dt, output="sos")
    x = sosfiltfilt(sos, rng.standard_normal((n + 64, 6)), axis=0)[32:-32]
    x /= x.std(axis=0, keepdims=True) + 1e-12
    return x * np.array([pos_rms] * 3 + [rot_rms] * 3)


def full_wok_share(fill: float, full_share: float) -> float:
    """The share of a usual stroke a cook makes for a wok `fill` times the usual portion (`portions.USUAL_PORTION`):
    the whole stroke up to the usual portion, then less in proportion to the fill over it, down to `full_share`
    at `FULL_WOK_FILL` times the usual portion and no less beyond it. The cue is the portion, what a cook sees
    of how full the wok is."""
    return float(np.interp(fill, [1.0, FULL_WOK_FILL], [1.0, full_share]))


def portion_push(fill: float) -> float:
    """The cook's push for a wok `fill` times the usual portion, a share of the usual push (`full_wok_share`). A
    fuller pile starts nearer the back rim, and the pull-back throws its top layer back over it; the push sets
    how far (docs/design.md, "Portions and the content's reach")."""
    return full_wok_share(fill, FULL_WOK_PUSH)


def portion_tilt(fill: float) -> float:
    """The cook's tilt for a wok `fill` times the usual portion, a share of the usual tilt (`full_wok_share`): a
    cook lifts the front edge of a full wok less, as its load is heavier and nearer the rim. The push does most of
    keeping the content off the back rim; the tilt adds little (results: the demonstrator across portions)."""
    return full_wok_share(fill, FULL_WOK_TILT)


def wok_motion(rng: np.random.Generator, n_cycles: int, dt: float, tempo: float | None = None,
               push_share: float = 1.0, tilt_share: float = 1.0) -> tuple:
    """A human-like wok trajectory: (left[T, 6], phase[T], cycle[T]); every push `push_share` and every tilt
    `tilt_share` of its draw."""
    tempo = rng.uniform(*DEMO_TEMPO_RANGE) if tempo is None else tempo
    base = CycleShape()
    shape = CycleShape(push=base.push * rng.uniform(0.85, 1.15) * push_share, lift=base.lift * rng.uniform(0.85, 1.15),
                       tilt=base.tilt * rng.uniform(0.85, 1.15) * tilt_share, static=rng.uniform(0.4, 0.8)).scaled(tempo)
    n_static = int(round(shape.static / dt))
    rest = connection_points(shape)[0]
    poses, phases, cycles = [np.repeat(rest[None], n_static, 0)], [np.zeros(n_static, int)], [np.zeros(n_static, int)]
    for k in range(n_cycles):
        wobble = CycleShape(push=shape.push * rng.uniform(0.94, 1.06), lift=shape.lift,
                            tilt=shape.tilt * rng.uniform(0.94, 1.06))
        points = connection_points(wobble)
        for p, duration in enumerate(shape.durations):
            n = max(2, int(round(duration * rng.uniform(0.92, 1.08) / dt)))
            s = min_jerk(np.arange(1, n + 1) / n)[:, None]
            poses.append(points[p] + s * (points[p + 1] - points[p]))
            phases.append(np.full(n, p + 1))
            cycles.append(np.full(n, k + 1))
    left = np.concatenate(poses)
    return left + tremor(rng, len(left), dt), np.concatenate(phases), np.concatenate(cycles)


def periodic_wok_motion(frequency: float, seconds: float, dt: float, static: float = 0.5,
                        shape: CycleShape = CycleShape()) -> tuple[np.ndarray, np.ndarray]:
    """A smooth periodic wok motion that no demonstration holds: (left[T, 6], phase[T]).

    After `static` seconds at rest, the push is a raised cosine at `frequency` [Hz] with the demonstrations'
    amplitude, and the tilt (with its lift) the same curve a quarter period later. Phase labels, for the
    demonstrator's contact model: c while the front edge rises, else b moving forward and d moving back."""
    n_static, n = int(round(static / dt)), int(round(seconds / dt))
    t = np.arange(n) * dt
    push = 0.5 * (1 - np.cos(2 * np.pi * frequency * t))
    tilt = 0.5 * (1 - np.cos(2 * np.pi * frequency * np.maximum(t - 0.25 / frequency, 0.0)))
    rest, pushed, tilted, _ = connection_points(shape)
    moving = rest + push[:, None] * (pushed - rest) + tilt[:, None] * (tilted - pushed)
    left = np.concatenate([np.repeat(rest[None], n_static, 0), moving])
    phase = np.where(np.gradient(left[:, 4]) < -1e-9, TILT, np.where(np.gradient(left[:, 0]) >= 0, 1, 3))
    phase[:n_static] = 0
    return left, phase


def arm_lowpass(targets: list[np.ndarray], dt: float, omega: float) -> np.ndarray:
    """(T, 6) a human arm's low-pass of (T, 6) pose targets: critically damped at natural frequency `omega`,
    semi-implicit Euler, starting at rest on the first target."""
    y, v, smoothed = targets[0].copy(), np.zeros(6), []
    for target in targets:
        v += dt * (omega**2 * (target - y) - 2 * omega * v)
        y = y + dt * v
        smoothed.append(y.copy())
    return np.array(smoothed)


def in_world(left: np.ndarray, blade: np.ndarray) -> np.ndarray:
    """(T, 6) world-frame spatula poses of (T, 6) blade poses in the frame of the (T, 6) wok poses `left`."""
    wok_rot = Rotation.from_euler("xyz", left[:, 3:6])
    world_p = left[:, :3] + wok_rot.apply(blade[:, :3])
    world_rpy = (wok_rot * Rotation.from_euler("xyz", blade[:, 3:6])).as_euler("xyz")
    return np.concatenate([world_p, world_rpy], axis=1)


def follower(left: np.ndarray, phase: np.ndarray, dt: float, rng: np.random.Generator | None,
             coupling: Coupling = Coupling(), noise: bool = True) -> np.ndarray:
    """(T, 6) spatula poses for a wok trajectory; see the module docstring for the model. `noise=False`: the
    nominal coupling and no tremor (`rng` is not used)."""
    if noise and rng is None:
        raise ValueError("follower: pass an rng (or noise=False for the noise-free response)")
    c = coupling.jittered(rng) if noise else coupling
    home = SPATULA_REST_POSITION - WOK_REST_POSITION  # blade position in the wok frame at rest
    vel = np.gradient(left[:, 0], dt)
    pitch_rate = np.gradient(left[:, 4], dt)
    progress = phase_progress(phase)
    alpha, blend = dt / (c.memory + dt), dt / 0.08
    e, height, roll, blades = 0.0, 0.0, 0.0, []
    for t in range(len(left)):
        e += alpha * (vel[t] - e)
        drive = np.tanh(e / c.v0)
        # stir (b): trail the wok's forward travel, back up the back wall; sideways with the wok's speed either way
        local = home + np.array([-c.lag_speed * max(drive, 0.0), c.sweep * drive * abs(drive), 0.0])
        # turn over (c): lifted, tip rolled up, carried forward over the pile by `gather`, set down at the front;
        # gather (d): back on the bowl, drawn from there toward the centre as the content surges forward
        if phase[t] == TILT:
            local[0] += c.gather * min_jerk(progress[t])
        elif phase[t] == PULL_BACK:
            local[0] += c.gather * (1.0 - min_jerk(progress[t]))
        stroke = np.sin(np.pi * progress[t])**2 if phase[t] == TILT else 0.0  # sets down with no speed
        height += blend * (c.lift * stroke - height)
        roll += blend * (c.flip * stroke - roll)
        rpy = np.array([roll, c.pitch_stroke * np.tanh(pitch_rate[t] / c.w0), 0.0])
        local[2] = blade_resting_height(local[0], local[1], Rotation.from_euler("xyz", rpy)) - c.press + height
        blades.append(np.concatenate([local, rpy]))
    # the arm's low-pass acts on the blade's pose in the wok's frame: the cook moves the spatula relative to the
    # wok in their other hand, so a fast wok does not swing the blade through the bowl (critically damped,
    # semi-implicit Euler, starting at rest on the first target)
    out = in_world(left, arm_lowpass(blades, dt, c.omega))
    return out + (tremor(rng, len(out), dt) if noise else 0.0)


def sample_demo(seed: int, n_cycles: int = 4, dt: float = 0.02, fill: float = 1.0, tilt_rule: bool = True) -> Demo:
    """One demonstration for a wok `fill` times the usual portion: its push `portion_push(fill)` and, with
    `tilt_rule`, its tilt `portion_tilt(fill)` of the usual ones. The wok and the spatula draw from independent
    streams of `seed`, so the same seed at another fill is the same cook with another portion."""
    wok_rng, spatula_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
    left, phase, cycle = wok_motion(wok_rng, n_cycles, dt, push_share=portion_push(fill),
                                    tilt_share=portion_tilt(fill) if tilt_rule else 1.0)
    return Demo(left, follower(left, phase, dt, spatula_rng), phase, cycle)


BLADE_HEIGHTS = ("scaled", "kept")  # scale_demo's two treatments of the blade's height above the bowl


def scale_demo(demo: Demo, scale: float, blade_height: str = "scaled") -> Demo:
    """Scaled augmentation (the paper's): every pose dimension of both arms is scaled about that arm's
    time-averaged pose in this demo, p'(t) = mean + scale * (p(t) - mean); time, phases and cycles are kept.

    `blade_height="kept"`: the same, then the spatula is moved along the scaled wok's z axis so that its blade
    sits as high above where it meets the bowl as in the demonstration at that step (`agents.to_bowl_frame`):
    its place over the bowl and its turn stay scaled. Why: scaled about its mean, the blade's height over the
    bowl scales with the rest: the copies press the blade millimetres shallower (scale < 1) or deeper (> 1) into the
    bowl than the demonstration did, and the follower learns a press that follows the wok's amplitude instead
    of the cook's contact."""
    if blade_height not in BLADE_HEIGHTS:
        raise ValueError(f"blade_height={blade_height!r}: choose from {BLADE_HEIGHTS}")

    def about_mean(x):
        mean = x.mean(axis=0, keepdims=True)
        return mean + scale * (x - mean)

    left, right = about_mean(demo.left), about_mean(demo.right)
    if blade_height == "kept" and scale != 1.0:
        height = to_bowl_frame(pose_in_frame(demo.left, demo.right))[:, 2]
        bowl = to_bowl_frame(pose_in_frame(left, right))
        bowl[:, 2] = height
        right = pose_from_frame(left, from_bowl_frame(bowl))
    return Demo(left, right, demo.phase, demo.cycle)
