"""The closed loop of one env (Liu et al., sec. VI-B): the leader's DMP plan, the camera's measure of the
content's displacement, and the feedback rounds that adjust the push and replan the remaining cycles
(`LeaderLoop`, StirFry-v1); in WokServe-v1 the leader's serve and the camera's look into the wok after it,
which serves again while food is left (`ServeLoop`).

Cycle k is scored over its window (feedback.cycle_windows), which ends 0.4 cycle into cycle k + 1; the
earliest boundary after that is the start of cycle k + 2, where the remaining cycles are replanned with the
new push. The first cycle run with a push settles and is not scored, so a round takes three cycles (the first
scores cycle 2, at the start of cycle 4); while the push holds, each cycle boundary runs a round that
averages every cycle scored with it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stirfry_tasks.motions import phase_progress

from ..dmp import CycleAdjustment, ServeLeader, StirFryLeader
from ..feedback import PortionTarget, PushController, cycle_windows
from ..vision import DisplacementTracker, residue_coverage
from .configuration_structured_transformer import StructuredTransformerConfig


@dataclass(frozen=True)
class FeedbackRound:
    """One feedback round, at the start of a cycle."""

    step: int                   # control step of the round (the cycle boundary)
    cycle: int                  # the last cycle scored
    measured: float | None      # camera measure: mean of the maxima of the cycles scored with the push; None: no usable frame
    push: float                 # [m] the leader's push from now on
    changed: bool               # the push changed, and the plan was replanned from this step
    flagged_frames: int         # frames so far in which the camera found no wok
    cycles_averaged: int = 0    # cycles behind `measured`
    target: float | None = None  # what the loop aims at: the demonstrations' measure less the target margin
    reach: tuple[float, float] | None = None  # camera: the highest (front, back) reach of those cycles
    reach_excess: float | None = None  # how far `reach` went past the demonstrations' envelope (> 0: the guard acted)
    portion_cue: float | None = None  # camera: the content's coverage at rest before the first push (None: not seen)


class PlannedLeader:
    """A leader's plan during an episode: `plan` (T, 6) wok poses and `phase` (T,) labels, with the progress
    through each phase kept beside them."""

    def pose(self, t: int) -> np.ndarray:
        return self.plan[min(t, len(self.plan) - 1)]

    def phase_at(self, t: int) -> tuple[int, float]:
        """(phase, progress 0 -> 1 through it) of the plan at step t."""
        t = min(t, len(self.plan) - 1)
        return int(self.phase[t]), float(self.progress[t])

    @property
    def phase(self) -> np.ndarray:
        return self._phase

    @phase.setter
    def phase(self, phase: np.ndarray) -> None:
        self._phase, self.progress = phase, phase_progress(phase)

    @staticmethod
    def frame_interval(leader: StirFryLeader | ServeLeader, config: StructuredTransformerConfig) -> int:
        """Control steps between the camera frames the loop measures (`feedback_hz`)."""
        return max(1, round(1.0 / (leader.dt * config.feedback_hz)))


class LeaderLoop(PlannedLeader):
    """One env's leader during an episode: the DMP plan and, with `config.feedback`, its closed loop.
    `rounds` holds the feedback rounds of the episode so far."""

    def __init__(self, leader: StirFryLeader, config: StructuredTransformerConfig, target: float, start: np.ndarray,
                 reach_limit: tuple[float, float] | None = None, portion: PortionTarget | None = None):
        cfg = config
        self.leader, self.start, self.cycles = leader, start, cfg.plan_cycles
        # (front, back): the demonstrations' highest camera reach, which the guard keeps the content within
        self.reach_limit = np.asarray(reach_limit, dtype=np.float64) if cfg.reach_guard and reach_limit is not None else None
        self.schedule = [CycleAdjustment(push=cfg.initial_push if cfg.feedback else 0.0)] * self.cycles
        self.plan, self.phase, self.cycle = self.leader.rollout(self.cycles, self.schedule, start=start)
        self.windows = cycle_windows(self.cycle)
        self.frame_every = self.frame_interval(leader, cfg)
        self.seen = np.full(len(self.plan), np.nan)
        self.seen_reach = np.full((len(self.plan), 2), np.nan)  # (front, back) per measured frame
        self.portion = portion
        self.at_rest_coverage: list[float] = []  # the portion cue's frames: measured at rest, before the first push
        self.tracker = DisplacementTracker()
        self.rounds: list[FeedbackRound] = []
        self.scored_from = 2  # first cycle scored with the current push (cycle 1 starts from rest)
        if cfg.feedback:
            if target <= 0:
                raise RuntimeError("this structured_transformer has no displacement target: train it with lerobot-train "
                                   "on a stirfry dataset with top-camera video, call set_target(), or set "
                                   "--policy.feedback=false")
            self.base_target = target - cfg.target_margin  # the constant target, less the margin
            self.controller = PushController(self.base_target, cfg.push_sensitivity, cfg.feedback_deadband,
                                             cfg.max_push_step, push=cfg.initial_push, raise_gain=cfg.raise_gain)

    def observe(self, t: int, frame: np.ndarray) -> bool:
        """Measure the frame (every `frame_every` steps) and, at a cycle boundary, run a feedback round.
        True when the round changed the push and the plan from step t on."""
        if t >= len(self.plan):
            return False
        if t % self.frame_every == 0:
            value, flagged = self.tracker.update(frame)
            self.seen[t] = np.nan if flagged else value  # a frame without the wok is not scored
            if not flagged:
                self.seen_reach[t] = self.tracker.reach
                if self.cycle[t] == 0:
                    self.at_rest_coverage.append(self.tracker.coverage)
        boundary = t > 0 and self.cycle[t] != self.cycle[t - 1]
        scored = int(self.cycle[t]) - 2
        if not boundary or scored < self.scored_from or scored not in self.windows:
            return False
        # the measure: the mean of the maxima of every cycle scored with the current push, so the rounds after
        # the first one average out the cycle-to-cycle noise instead of chasing it
        maxima = [np.nanmax(w) for w in (self.seen[self.windows[k]] for k in range(self.scored_from, scored + 1))
                  if np.isfinite(w).any()]
        if not maxima:  # no usable frame since the push changed: hold the push, flag it
            self.rounds.append(FeedbackRound(step=t, cycle=scored, measured=None, push=self.controller.push,
                                             changed=False, flagged_frames=self.tracker.flagged))
            return False
        measured, before = float(np.mean(maxima)), self.controller.push
        # the rounds come after the rest (cycle 0), so every round reads the same cue
        cue = float(np.median(self.at_rest_coverage)) if self.at_rest_coverage else None
        if self.portion is not None:
            self.controller.target = self.base_target + self.portion.offset(cue)
        reach, excess = self.reach_past_envelope(scored)
        push = self.controller.update(measured, excess)
        self.rounds.append(FeedbackRound(step=t, cycle=scored, measured=round(measured, 4), push=round(push, 4),
                                         changed=push != before, flagged_frames=self.tracker.flagged,
                                         cycles_averaged=len(maxima), target=round(self.controller.target, 4),
                                         reach=None if reach is None else tuple(round(float(r), 4) for r in reach),
                                         reach_excess=None if excess is None else round(excess, 4),
                                         portion_cue=None if cue is None else round(cue, 4)))
        if push == before:
            return False
        first = int(self.cycle[t])  # the cycle starting now
        self.schedule = self.schedule[:first - 1] + [CycleAdjustment(push=push)] * (self.cycles - first + 1)
        self.plan, self.phase, self.cycle = self.leader.rollout(self.cycles, self.schedule, start=self.start)
        self.scored_from = first + 1
        return True


    def reach_past_envelope(self, scored: int) -> tuple[np.ndarray | None, float | None]:
        """The camera's highest (front, back) reach over the cycles scored with the current push, and, with the
        reach guard, how far past the demonstrations' envelope the farther of the two went (None: no guard,
        or no frame measured)."""
        frames = np.concatenate([self.seen_reach[self.windows[k]] for k in range(self.scored_from, scored + 1)])
        frames = frames[np.isfinite(frames).all(1)]
        if not len(frames):
            return None, None
        reach = frames.max(0)
        return reach, (None if self.reach_limit is None else float((reach - self.reach_limit).max()))


@dataclass(frozen=True)
class ResidueCheck:
    """One look into the wok after a serve (WokServe-v1's closed loop)."""

    step: int                  # control step of the frame
    serve: int                 # the serve just done (1, 2, ...)
    coverage: float | None     # share of the rim's interior the camera sees covered; None: no wok in the frame
    residue: float | None      # the share of the portion that reads as (coverage x residue_per_coverage)
    serve_again: bool          # the leader plans another serve from this step


class ServeLoop(PlannedLeader):
    """One env's leader in WokServe-v1: the ServeLeader's plan (static, one serve, then at rest) and, with
    `config.feedback`, its closed loop: once the wok is back at rest for `residue_settle`, the next measured
    frame is read for the food left in the wok (`vision.residue_coverage`), and while more than `residue_goal`
    is left the leader serves again from where the wok rests, up to `max_serves` serves. (Tilted over the plate,
    the camera sees the wok's outside: the bowl can only be read at rest.) `rounds` holds the checks so far."""

    def __init__(self, leader: ServeLeader, config: StructuredTransformerConfig, target: float, start: np.ndarray):
        self.leader, self.cfg = leader, config
        self.plan, self.phase = leader.rollout(start=start)
        self.serves = 1
        self.settle = int(round(config.residue_settle / leader.dt))
        self.frame_every = self.frame_interval(leader, config)
        self.check_at: int | None = len(self.plan) + self.settle if config.feedback else None
        self.rounds: list[ResidueCheck] = []

    def phase_at(self, t: int) -> tuple[int, float]:
        """(phase, progress 0 -> 1 through it) of the plan at step t; at rest (static, done) after it."""
        if t >= len(self.plan):
            return 0, 1.0
        return super().phase_at(t)

    def observe(self, t: int, frame: np.ndarray) -> bool:
        """Read the frame when a check is due (the first measured frame after the wok has settled); True when
        the leader planned another serve from step t on."""
        if self.check_at is None or t < self.check_at or t % self.frame_every:
            return False
        coverage = residue_coverage(frame)
        residue = None if coverage is None else coverage * self.cfg.residue_per_coverage
        again = residue is not None and residue > self.cfg.residue_goal and self.serves < self.cfg.max_serves
        self.rounds.append(ResidueCheck(step=t, serve=self.serves, coverage=None if coverage is None else round(coverage, 5),
                                        residue=None if residue is None else round(residue, 4), serve_again=again))
        if not again:
            self.check_at = None
            return False
        rest = self.plan[-1]
        more, phase = self.leader.serve(rest)
        held = max(0, t - len(self.plan))
        self.plan = np.concatenate([self.plan, np.repeat(rest[None], held, 0), more])
        self.phase = np.concatenate([self.phase, np.zeros(held, int), phase])
        self.serves += 1
        self.check_at = len(self.plan) + self.settle
        return True


def leader_loop(task: str) -> type[LeaderLoop] | type[ServeLoop]:
    """The closed loop of the suite's task `task`."""
    loops = {"StirFry-v1": LeaderLoop, "WokServe-v1": ServeLoop}
    if task not in loops:
        raise ValueError(f"structured_transformer has no closed loop for task {task!r}; it runs {', '.join(loops)}")
    return loops[task]
