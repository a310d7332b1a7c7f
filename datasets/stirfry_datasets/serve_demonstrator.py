"""A stochastic, human-like bimanual serve demonstrator (WokServe-v1): the wok pours, the spatula scrapes.

**Wok (leader, left arm).** `stirfry_tasks.motions.serve_wok_trajectory`: at rest, *lift* (the front lip
carried over the plate), *pour* (tilted front edge down about the lip, which descends toward the plate, so the
content slides out over it), held tilted while the spatula *scrapes*, *return* the way it came. A human's
variation per demo: tempo (x0.85-1.15 on every phase), tilt (1.05-1.2 rad; the wok arm reaches 1.2), the lip's
height over the plate (+-1 cm around 5 cm), the rest before the lift (0.3-0.6 s), and tremor (1 mm, 0.3 deg RMS,
4 Hz).

**Spatula (follower, right arm).** It works in the wok's frame, as a cook moves the spatula relative to the wok
in the other hand:
1. static: at rest in the bowl, as StirFry-v1 starts;
2. lift and pour: lifted 2 cm off the bowl, riding with the wok, drawn to the back of the bowl;
3. scrape: `strokes` strokes, each set down on the bowl behind the residue and pushed along the bowl to the
   lip, its edge first (the blade pitched along the bowl's slope, its lowest corner `press` below the inner
   surface, so the compliant arm presses lightly: SERVE_PRESS), lifted and drawn back; successive strokes sweep a little to
   either side. The blade's world pitch stays within MAX_BLADE_PITCH (0.5 rad), where the spatula arm reaches:
   with the wok tilted, it meets the upper bowl at an angle and scrapes with its edge. (Tip first, the blade turned by 90 deg, the spatula arm's IK finds no posture with the wok
   tilted over the plate: the handle would point back through the wok arm.)
4. return: lifted, turned back and home.
Every target passes through the stir-fry demonstrator's arm low-pass (`demonstrator.arm_lowpass`) in the wok's
frame, and gets its own tremor. Phases are labelled (`motions.SERVE_PHASES`).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from stirfry_tasks.agents import SPATULA_REST_POSITION, WOK, WOK_REST_POSITION, blade_resting_height
from stirfry_tasks.envs.wok_serve import PLATE_POSITION, SERVE_EPISODE_LENGTH
from stirfry_tasks.motions import SERVE_PHASES, ServeShape, min_jerk, phase_progress, serve_wok_trajectory

from .demonstrator import Demo, arm_lowpass, in_world, tremor

LIFT, POUR, SCRAPE, RETURN = (SERVE_PHASES.index(p) for p in ("lift", "pour", "scrape", "return"))


def serve_wok_motion(rng: np.random.Generator, dt: float, total: int = SERVE_EPISODE_LENGTH, shake: float = 0.0):
    """A human-like serve of the wok: (left[T, 6], phase[T]); `shake` [m]: ServeShape.shake."""
    base = ServeShape()
    tempo = rng.uniform(0.85, 1.15)
    shape = ServeShape(lift_height=base.lift_height, lip_height=base.lip_height + rng.uniform(-0.01, 0.01),
                       lip_ahead=base.lip_ahead, tilt=rng.uniform(1.05, 1.2),
                       durations=tuple(d / tempo for d in base.durations), static=rng.uniform(0.3, 0.6), shake=shake)
    left, phase = serve_wok_trajectory(shape, PLATE_POSITION, dt, total)
    return left + tremor(rng, len(left), dt), phase


MAX_BLADE_PITCH = 0.5  # [rad] the blade's world pitch the spatula arm reaches beside the tilted wok
# [m] the blade's lowest corner below the bowl's inner surface while it scrapes. The compliant arm turns the press
# into force: 4 mm stays under 10 N where a stroke meets the steeper upper bowl, 6 mm reached 17 N there
# (benchmarks/serve.py's demonstrator_press_6mm row), and it scrapes as clean.
SERVE_PRESS = 0.004


def _on_bowl(x: float, y: float, press: float, wok_pitch: float, along: float = 1.0) -> tuple[float, np.ndarray]:
    """(blade-centre height, rpy) in the wok frame of a blade at (x, y) pitched to lie along the bowl's slope in
    x (in proportion `along`, 0: flat), but never beyond MAX_BLADE_PITCH in the world under a wok pitched by
    `wok_pitch` (there it scrapes with its edge), its lowest corner `press` below the bowl's inner surface."""
    slope = x / np.sqrt(max(WOK.sphere_radius**2 - x**2 - y**2, 1e-6))
    rpy = np.array([0.0, min(-np.arctan(slope) * along, MAX_BLADE_PITCH - wok_pitch), 0.0])
    return blade_resting_height(x, y, Rotation.from_euler("xyz", rpy)) - press, rpy


def serve_follower(left: np.ndarray, phase: np.ndarray, dt: float, rng: np.random.Generator | None,
                   strokes: int = 3, press: float = SERVE_PRESS, back: float = -0.02, lip: float = 0.10,
                   omega: float = 18.0, noise: bool = True) -> np.ndarray:
    """(T, 6) spatula poses for a serve of the wok; see the module docstring."""
    if noise and rng is None:
        raise ValueError("serve_follower: pass an rng (or noise=False for the noise-free response)")
    home = SPATULA_REST_POSITION - WOK_REST_POSITION
    progress = phase_progress(phase)
    sides = (-0.02, 0.02, 0.0) if not noise else tuple(rng.uniform(-0.025, 0.025, strokes))
    targets = []
    for t in range(len(left)):
        p = phase[t]
        if p in (LIFT, POUR) or (p == RETURN and progress[t] < 0.5):
            u = min_jerk(progress[t]) if p == LIFT else 1.0
            if p == RETURN:
                u = 1.0 - min_jerk(2 * progress[t])
            x, y = home[0] + u * (back - home[0]), home[1]
            height, rpy = _on_bowl(x, y, press, left[t, 4], u)
            local = np.array([x, y, height + 0.02 * (min_jerk(min(1.0, 4 * progress[t])) if p == LIFT else 1.0), *rpy])
        elif p == SCRAPE:
            k = min(int(progress[t] * strokes), strokes - 1)
            s = progress[t] * strokes - k  # 0 -> 1 through this stroke
            push = min_jerk(np.clip((s - 0.15) / 0.5, 0, 1))
            draw_back = min_jerk(np.clip((s - 0.8) / 0.2, 0, 1))
            x = back + (lip - back) * (push - draw_back)
            down = min_jerk(np.clip(s / 0.15, 0, 1)) - min_jerk(np.clip((s - 0.65) / 0.15, 0, 1))
            y = sides[k]
            height, rpy = _on_bowl(x, y, press, left[t, 4])
            local = np.array([x, y, height + 0.02 * (1 - down), *rpy])
        else:  # static, and the second half of the return: at rest
            lifted = 0.02 * (1 - min_jerk(np.clip(2 * progress[t] - 1, 0, 1))) if p == RETURN else 0.0
            local = np.array([home[0], home[1], home[2] + lifted, 0.0, 0.0, 0.0])
        targets.append(local)
    out = in_world(left, arm_lowpass(targets, dt, omega))
    return out + (tremor(rng, len(out), dt) if noise else 0.0)


def sample_serve_demo(seed: int, dt: float = 0.02, total: int = SERVE_EPISODE_LENGTH, shake: float = 0.0,
                      press: float = SERVE_PRESS) -> Demo:
    """One serve demonstration; the wok and the spatula draw from independent streams of `seed`. `cycle` is 0
    throughout (a serve has no cycles). `shake` [m]: the wok shaken while the spatula scrapes, and `press` [m]: the
    blade's press (ablations)."""
    wok_rng, spatula_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
    left, phase = serve_wok_motion(wok_rng, dt, total, shake)
    return Demo(left, serve_follower(left, phase, dt, spatula_rng, press=press), phase, np.zeros(len(left), int))
