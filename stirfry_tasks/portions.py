"""Portions: how much content goes into the wok, and how much it holds.

A portion is measured as a volume, in rice grains' worth: a portion of bigger vegetable pieces has fewer of
them, and fills the wok as the same portion of rice does. `stirfry-eval --portion` and `stirfry-data generate
--portion` draw portions in these units. The wok holds a portion when its pieces, packed as an episode starts
(`bowl_pack`), lie below the rim at the largest piece size any content of the suite draws.
"""

from __future__ import annotations

import numpy as np

from .agents import WOK
from .content import CONTENT_TYPES

RICE = "rice"  # the unit's material
USUAL_PORTION = 200  # rice grains' volume: the datasets' default portion (`--particles 200` of rice)


def bowl_pack(radius: float) -> np.ndarray:
    """(M, 3) the places, in the wok's rest frame, of pieces of `radius` packed in the bottom of the bowl, lowest
    layer first and each layer from the axis outward: where an episode's content starts (jittered)."""
    step = 2.05 * radius
    span = np.arange(-WOK.rim_radius, WOK.rim_radius + 1e-9, step)
    grid = np.stack(np.meshgrid(span, span, np.arange(-WOK.depth + radius, 0.1, step), indexing="ij"), -1).reshape(-1, 3)
    centre = np.array([0, 0, WOK.sphere_centre_z])
    inside = np.linalg.norm(grid - centre, axis=1) < WOK.sphere_radius - 1.3 * radius
    grid = grid[inside]
    return grid[np.lexsort((np.linalg.norm(grid[:, :2], axis=1), grid[:, 2]))]


def piece_volume(material: str) -> float:
    """A material's mean piece volume, up to the constant 4/3 pi (its mean radius cubed)."""
    return float(np.mean(CONTENT_TYPES[material].radius) ** 3)


def portion_particles(material: str, grains: float) -> int:
    """The pieces of `material` in a portion of `grains` rice grains' volume (at least one)."""
    return max(1, int(round(grains * piece_volume(RICE) / piece_volume(material))))


def wok_capacity_grains() -> int:
    """The largest portion, in rice grains' volume, whose pieces all pack below the rim for every material at its
    largest piece size."""
    return min(int((bowl_pack(max(kind.radius))[:, 2] < 0).sum() * piece_volume(name) / piece_volume(RICE))
               for name, kind in CONTENT_TYPES.items())


def check_portion(portion: tuple[float, float], what: str = "--portion") -> tuple[float, float]:
    """`portion` (low, high), in rice grains' volume, or one error that says what the wok holds."""
    low, high = portion
    capacity = wok_capacity_grains()
    if not 1 <= low <= high <= capacity:
        raise ValueError(f"{what} {low:g} {high:g}: give LOW <= HIGH within 1..{capacity} rice grains' volume "
                         f"(the most the wok holds below its rim; the datasets' default portion is 200)")
    return low, high
