"""The evaluation cases of `stirfry-eval`: N randomised contents, the same for every method."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MATERIALS = ("rice", "vegetables", "sauce")  # taken in turn


@dataclass(frozen=True)
class EvalCase:
    """One episode's content: its material, its portion (particle count) and the env seed that draws the
    material's physical properties (StirFry-v1's randomisation)."""

    index: int
    material: str
    particles: int
    seed: int
    grains: float | None = None  # the portion drawn, in rice grains' volume


def sample_cases(n: int, seed: int, portion: tuple[int, int]) -> list[EvalCase]:
    """N cases: the material in turn, the portion drawn as a volume (`stirfry_tasks.portions`: in rice grains'
    worth, so a portion of bigger vegetable pieces has fewer of them: the same fill of the wok)."""
    from stirfry_tasks.portions import portion_particles

    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        material = MATERIALS[i % len(MATERIALS)]
        grains = rng.uniform(portion[0], portion[1])
        out.append(EvalCase(i, material, portion_particles(material, grains), seed * 1000 + i, round(float(grains), 2)))
    return out
