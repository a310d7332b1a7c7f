"""The closed loop's measurement and update rule (Liu et al., sec. VI-B), shared by the policy and the target.

Per-cycle measure. The content's displacement peaks after the wok stops at the end of the pull back,
0.3-0.65 of a cycle into the next one (benchmarks/push_sensitivity.py). So cycle k is scored
over the window [start_k + lag, start_{k+1} + lag) with lag = `PEAK_LAG` of a cycle, and its maximum is the
cycle's displacement. The target is the mean of these maxima over the demonstrations, measured the same way.

The content takes about a cycle to settle, from rest and after each push change (a changed push shows
fully in the second cycle run with it), so the first cycle run with a push is not scored.

Update rule (`PushController`). The push amplitude is the knob: in StirFry-v1 the per-cycle maximum grows
almost linearly with it (d delta / d push 2.65-3.05 per metre across the content types), while tilt
moves it little. Each round measures the mean of the maxima of the cycles scored with the current push (one
right after a change, more while the push holds: the cycle-to-cycle noise is +-0.03, beyond the dead band).
Error e = target - measured; inside the dead band nothing changes; otherwise
push += clip(e / slope, +-max_step), kept within `push_range`; a step that raises the displacement (e > 0)
is scaled by `raise_gain` first. The slope starts at the prior and, once two
rounds with different pushes exist, becomes their secant, clipped to [0.75, 1.5] x prior: a content that
reacts up to twice more or less than the prior still converges, and a noisy secant cannot triple a step. A
secant of the wrong sign (less push, more displacement: cycle noise or a lagging content) carries no slope,
and the prior is kept.
The loop can aim `target_margin` below the target (policy config): with the spatula's blade in the content
the spill hazard rises steeply with the displacement (benchmarks/spill_hazard.py), while success allows the
tolerance on either side.
Reach guard (`reach_excess`, the policy's `reach_guard`). A round may also carry how far the content reached
past the demonstrations' envelope toward the front or back rim (the camera's per-cycle maxima of
`vision.Measurement.reach_front` / `reach_back` over the cycles scored, less the demonstrations' highest,
which never spilled). Past it, the push steps down at least by the excess over the slope, whatever the
displacement asks: a pile moved by the push carries its edges with its centroid, so the reach answers the push
with the displacement's slope. A full wok reaches the back rim before its centroid reaches the target.
The target is approached from below, because an overshooting stroke can spill content and an undershooting
one cannot: the first push is below the demonstrated one (`initial_push` in the policy config), and with
`raise_gain` < 1 a step up covers only part of the estimated distance, so a content that reacts more than the
prior (or shows a change late) is not pushed past the target; steps down are taken in full.
Portion target (`PortionTarget`, the policy's `portion_target`). The target may depend on the portion: a line
through the demonstrations' per-episode displacement against the camera's portion cue (the share of the rim's
interior the content covers at rest, before the first push), kept only where its slope differs from zero at
the 5 % level over the demonstrations (each one a unit: its cycles share a cook and a portion), else zero, the
constant target. The cue is held within the demonstrated range, so the aim never leaves what was shown.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

PEAK_LAG = 0.4  # fraction of a cycle by which the scoring window trails the cycle
PORTION_SIGNIFICANCE = 0.05  # the portion's slope is kept where its two-sided p-value is below this


def cycle_windows(cycle: np.ndarray, lag: float = PEAK_LAG) -> dict[int, slice]:
    """{cycle k: steps of its scoring window} for every cycle k >= 1 whose window fits in `cycle` (T,)."""
    starts = {int(k): int(np.argmax(cycle == k)) for k in np.unique(cycle) if k >= 1}
    windows = {}
    for k, s in starts.items():
        if k + 1 in starts:
            shift = int(round(lag * (starts[k + 1] - s)))
            if starts[k + 1] + shift <= len(cycle):
                windows[k] = slice(s + shift, starts[k + 1] + shift)
    return windows


def cycle_maxima(displacement: np.ndarray, cycle: np.ndarray, lag: float = PEAK_LAG) -> dict[int, float]:
    """Per-cycle maximum of a (T,) displacement series (NaN = no measurement at that step)."""
    out = {}
    for k, w in cycle_windows(cycle, lag).items():
        seen = displacement[w][np.isfinite(displacement[w])]
        if len(seen):
            out[k] = float(seen.max())
    return out


@dataclass
class PushController:
    target: float
    sensitivity: float = 2.7        # prior d(delta)/d(push) [1/m]
    deadband: float = 0.02
    max_step: float = 0.04          # [m] per round
    push_range: tuple[float, float] = (-0.06, 0.05)  # [m] relative to the leader's demonstrated push
    push: float = 0.0
    raise_gain: float = 1.0         # scales the steps that raise the displacement (< 1: approach from below)
    history: list[tuple[float, float]] = field(default_factory=list)  # (push, measured) per round

    def update(self, measured: float, reach_excess: float | None = None) -> float:
        """One feedback round: the new push given the measured maximum displacement of the current push and,
        with the reach guard, how far the content reached past the demonstrated envelope (> 0: past it)."""
        self.history.append((self.push, measured))
        error = self.target - measured
        guard = reach_excess is not None and reach_excess > 0
        if abs(error) <= self.deadband and not guard:
            return self.push
        slope = self.slope(measured)
        step = 0.0 if abs(error) <= self.deadband else error / slope * (self.raise_gain if error > 0 else 1.0)
        if guard:
            step = min(step, -reach_excess / slope)
        self.push = float(np.clip(self.push + float(np.clip(step, -self.max_step, self.max_step)), *self.push_range))
        return self.push

    def slope(self, measured: float) -> float:
        """d(delta)/d(push) for this round: the secant through the latest round with another push, within
        [0.75, 1.5] x the prior, or the prior."""
        slope = self.sensitivity
        for p, m in reversed(self.history[:-1]):  # the secant through the latest round with another push
            if abs(self.push - p) > 0.005:
                secant = (measured - m) / (self.push - p)
                if secant > 0:  # a wrong-signed secant is noise or lag, not a response: keep the prior
                    slope = float(np.clip(secant, 0.75 * self.sensitivity, 1.5 * self.sensitivity))
                break
        return slope


@dataclass(frozen=True)
class PortionTarget:
    """How the displacement target moves with the portion, as the demonstrations show it (`fit_portion_target`):
    target(cue) = the constant target + slope x (cue held within [cue_low, cue_high] - cue_mean)."""

    slope: float           # d target / d cue, kept (0: the demonstrations show no significant dependence)
    fitted_slope: float    # the least-squares slope over the demonstrations, kept or not
    p_value: float         # two-sided, of the fitted slope against zero (nan: too few demonstrations)
    cue_mean: float        # the cue at which the line meets the constant target: the mean over the demonstrated cycles
    cue_low: float         # the demonstrated range of the cue
    cue_high: float
    demonstrations: int    # the units of the fit

    def offset(self, cue: float | None) -> float:
        """What to add to the constant target for a content whose cue is `cue` (None: not seen, 0)."""
        if cue is None or not np.isfinite(cue) or self.slope == 0.0:
            return 0.0
        return float(self.slope * (np.clip(cue, self.cue_low, self.cue_high) - self.cue_mean))

    def to_array(self) -> np.ndarray:
        return np.array([getattr(self, f) for f in self.__dataclass_fields__], dtype=np.float64)

    @classmethod
    def from_array(cls, values: np.ndarray) -> PortionTarget:
        fields = list(cls.__dataclass_fields__)
        kwargs = {f: float(v) for f, v in zip(fields, values)}
        kwargs["demonstrations"] = int(kwargs["demonstrations"])
        return cls(**kwargs)


NO_PORTION_TARGET = PortionTarget(0.0, 0.0, float("nan"), float("nan"), float("nan"), float("nan"), 0)  # not learned


def fit_portion_target(cues: list[float], maxima: list[list[float]]) -> PortionTarget:
    """The portion target from each demonstration's cue and its per-cycle maxima of the displacement: the
    least-squares slope of the demonstrations' mean maxima on their cues (scipy.stats.linregress), kept where its
    p-value is below `PORTION_SIGNIFICANCE`. With fewer than three demonstrations, or one cue for all, the
    slope cannot be tested and is zero."""
    from scipy import stats

    cues_arr = np.asarray(cues, dtype=np.float64)
    if len(cues_arr) != len(maxima) or any(len(m) == 0 for m in maxima):
        raise ValueError("one cue and at least one cycle maximum per demonstration")
    weights = np.array([len(m) for m in maxima], dtype=np.float64)
    cue_mean = float(np.average(cues_arr, weights=weights))
    low, high = float(cues_arr.min()), float(cues_arr.max())
    if len(cues_arr) < 3 or np.ptp(cues_arr) == 0.0:
        return PortionTarget(0.0, 0.0, float("nan"), cue_mean, low, high, len(cues_arr))
    fit = stats.linregress(cues_arr, [float(np.mean(m)) for m in maxima])
    slope, p = float(fit.slope), float(fit.pvalue)
    return PortionTarget(slope if p < PORTION_SIGNIFICANCE else 0.0, slope, p, cue_mean, low, high, len(cues_arr))
