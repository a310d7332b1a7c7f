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


def sample_cases(n: int, seed: int, portion: tuple[int, int], batch: int = 1) -> list[EvalCase]:
    """N cases: the material in turn, the portion drawn as a volume (`stirfry_tasks.portions`: in rice grains'
    worth, so a portion of bigger vegetable pieces has fewer of them: the same fill of the wok). With `batch` B
    > 1 (a GPU batch, which holds one material and particle count), each block of B cases shares its material
    and portion; B = 1 gives every case its own."""
    from stirfry_tasks.portions import portion_particles

    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        if i % batch == 0:
            material = MATERIALS[i // batch % len(MATERIALS)]
            grains = rng.uniform(portion[0], portion[1])
        out.append(EvalCase(i, material, portion_particles(material, grains), seed * 1000 + i, round(float(grains), 2)))
    return out


def batches(cases: list[EvalCase], size: int, shared: bool) -> list[list[EvalCase]]:
    """The cases in runs of at most `size`, in order; `shared`: each run's cases share material and particle
    count (a GPU batch), so a run ends where either changes."""
    out = []
    for case in cases:
        last = out[-1] if out else None
        if last and len(last) < size and (not shared or (last[0].material, last[0].particles) == (case.material, case.particles)):
            last.append(case)
        else:
            out.append([case])
    return out
