"""The leader: three discrete Dynamic Movement Primitives per stir-fry cycle (phases b, c, d), per pose dim.

    tau^2 y'' = alpha_y (beta_y (g - y) - tau y') + f(x),   tau x' = -alpha_x x,
    f(x) = (sum_i psi_i(x) w_i / sum_i psi_i(x)) x (g - y0),   psi_i = exp(-h_i (x - c_i)^2)   (seed eq. 1)

Written here rather than taken from `movement_primitives` (its forcing term omits the (g - y0) scaling of
eq. 1) or `pydmps` (unmaintained since 2017, GPL). Where |g - y0| is tiny (a dimension that does not move in
a phase) the scaling would amplify noise without bound, so such dimensions use a unit scale instead.

The connection points (the poses at the phase boundaries) are the adjustable parameters: moving one moves the
goal of one DMP and the start of the next. Rollouts chain the phases with position *and* velocity carried
across each boundary, so the motion is continuous in both; `tau` scales time, not shape.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MOVING = 1e-4  # |g - y0| below this: unit forcing scale (pose units: m or rad)


@dataclass
class DMP:
    """A discrete DMP over D dimensions, fitted to one demonstration segment."""

    weights: np.ndarray       # (D, n_basis)
    y0: np.ndarray            # (D,) demonstrated start
    goal: np.ndarray          # (D,) demonstrated goal
    duration: float           # demonstrated duration [s]
    alpha_y: float = 60.0
    alpha_x: float = 6.0

    @property
    def beta_y(self) -> float:
        return self.alpha_y / 4.0  # critically damped

    @staticmethod
    def basis(n_basis: int, alpha_x: float) -> tuple[np.ndarray, np.ndarray]:
        centres = np.exp(-alpha_x * np.linspace(0, 1, n_basis))
        widths = n_basis**1.5 / centres / alpha_x
        return centres, widths

    @classmethod
    def fit(cls, y: np.ndarray, dt: float, n_basis: int = 40, alpha_y: float = 60.0, alpha_x: float = 6.0) -> "DMP":
        """Locally weighted regression of the forcing term on a (T, D) segment sampled every dt.

        Phases are short (10-25 control steps), so the segment is first upsampled 10x with a cubic spline,
        whose exact derivatives replace finite differences of coarse samples."""
        from scipy.interpolate import CubicSpline

        y = np.asarray(y, dtype=np.float64)
        tau = (len(y) - 1) * dt
        spline = CubicSpline(np.linspace(0, tau, len(y)), y, axis=0)
        fine = np.linspace(0, tau, 10 * (len(y) - 1) + 1)
        y, yd, ydd = spline(fine), spline(fine, 1), spline(fine, 2)
        y0, g = y[0], y[-1]
        x = np.exp(-alpha_x * np.linspace(0, 1, len(y)))
        beta_y = alpha_y / 4.0
        f_target = tau**2 * ydd - alpha_y * (beta_y * (g - y) - tau * yd)
        centres, widths = cls.basis(n_basis, alpha_x)
        psi = np.exp(-widths * (x[:, None] - centres) ** 2)
        phi = psi / psi.sum(1, keepdims=True) * x[:, None]  # (T, n): f = phi @ w * scale
        scale = _forcing_scale(y0, g)
        # Global ridge least squares rather than per-basis LWR: several times more accurate on short phases.
        gram = phi.T @ phi + 1e-8 * np.eye(n_basis)
        weights = np.linalg.solve(gram, phi.T @ (f_target / scale)).T  # (D, n)
        return cls(weights, y0, g, tau, alpha_y, alpha_x)

    def rollout(self, y0: np.ndarray, goal: np.ndarray, v0: np.ndarray, tau: float, dt: float,
                substeps: int = 100) -> tuple[np.ndarray, np.ndarray]:
        """(positions[n, D], final velocity) over `tau` seconds sampled every dt (n = round(tau/dt))."""
        centres, widths = self.basis(self.weights.shape[1], self.alpha_x)
        # the mode (scaled or unit forcing) is the one the weights were fitted with
        scale = np.where(np.abs(self.goal - self.y0) < MOVING, 1.0, goal - y0)
        n = max(1, int(round(tau / dt)))
        k = 1.0 / (n * substeps)  # h / tau, with the substep h = tau / (n * substeps)
        # Semi-implicit Euler with 100 substeps per sample (integration error ~0.2 % of range). The canonical
        # system does not depend on y, so x and the forcing term are computed for all substeps at once, and the
        # (y, z = tau y') recursion is linear: s' = A s + b u with u = k (alpha beta g + f). It is applied a
        # sample at a time as s <- A^S s + sum_j A^(S-1-j) b u_j, the same arithmetic as the substep loop.
        x = (1 - k * self.alpha_x) ** np.arange(n * substeps)
        psi = np.exp(-widths * (x[:, None] - centres) ** 2)
        f = (psi @ self.weights.T) / (psi.sum(1, keepdims=True) + 1e-10) * x[:, None] * scale
        ab = self.alpha_y * self.beta_y
        u = (k * (ab * goal + f)).reshape(n, substeps, -1)
        a = np.array([[1 - k * k * ab, k * (1 - k * self.alpha_y)], [-k * ab, 1 - k * self.alpha_y]])
        powers = [np.eye(2)]
        for _ in range(substeps - 1):
            powers.append(a @ powers[-1])
        gain = np.stack(powers[::-1]) @ np.array([k, 1.0])  # (S, 2): A^(S-1-j) b
        a_step = a @ powers[-1]  # A^S
        state = np.stack([y0.astype(np.float64), tau * v0.astype(np.float64)])  # rows: y, z
        out = np.empty((n, len(y0)))
        for i in range(n):
            state = a_step @ state + gain.T @ u[i]
            out[i] = state[0]
        return out, state[1] / tau


def mean_phase_segments(trajectories: list[np.ndarray], phases: list[np.ndarray], wanted: tuple[int, ...], dt: float,
                        missing: str) -> tuple[dict[int, np.ndarray], float]:
    """({phase: (L, D) mean segment}, mean static duration [s], the leading run of phase 0: a serve is at rest
    again after its return) of labelled demonstrations: every run of a wanted
    phase (at least 3 samples, with the sample before it and the one after, so that a segment ends where the next
    begins) time-normalised to the phase's mean length and averaged. `missing`: the error when a phase has none."""
    segments = {p: [] for p in wanted}
    statics = []
    for traj, ph in zip(trajectories, phases):
        statics.append((np.argmax(ph != 0) if (ph != 0).any() else len(ph)) * dt)
        edges = np.flatnonzero(np.diff(ph) != 0) + 1
        for s, e in zip(np.r_[0, edges], np.r_[edges, len(ph)]):
            if ph[s] in segments and e - s >= 3:
                segments[ph[s]].append(traj[s - 1 if s > 0 else s: min(e + 1, len(traj))])
    if any(not segs for segs in segments.values()):
        raise ValueError(missing)
    means = {}
    for p in wanted:
        length = int(round(np.mean([len(s) for s in segments[p]])))
        grid = np.linspace(0, 1, length)
        resampled = [np.stack([np.interp(grid, np.linspace(0, 1, len(s)), s[:, d]) for d in range(s.shape[1])], 1)
                     for s in segments[p]]
        means[p] = np.mean(resampled, axis=0)
    return means, float(np.mean(statics))


class ServeLeader:
    """The leader of WokServe-v1: a static phase and one DMP per serve phase (lift, pour, scrape, return) for the
    6-D wok pose, fitted from labelled demonstrations (`motions.SERVE_PHASES`). `rollout(scrapes=k)` holds the
    wok tilted for k scrapes; `serve(start)` plans one more serve from the wok at rest: what a closed loop that
    sees food left in the wok after the serve asks of it."""

    PHASES = (1, 2, 3, 4)  # lift, pour, scrape, return (0 = static)
    META_FIELDS = ("duration_lift", "duration_pour", "duration_scrape", "duration_return", "static", "dt", "alpha_y",
                   "alpha_x")

    def __init__(self, dmps: list[DMP], points: np.ndarray, static: float, dt: float):
        self.dmps, self.points, self.static, self.dt = dmps, points, static, dt  # points: (5, 6) phase boundaries

    @classmethod
    def fit(cls, trajectories: list[np.ndarray], phases: list[np.ndarray], dt: float, n_basis: int = 40) -> "ServeLeader":
        means, static = mean_phase_segments(trajectories, phases, cls.PHASES, dt,
                                            "serve demonstrations need labelled phases lift, pour, scrape and return "
                                            "(phase values 1, 2, 3, 4: motions.SERVE_PHASES)")
        dmps = [DMP.fit(means[p], dt, n_basis) for p in cls.PHASES]
        points = np.stack([means[1][0], means[2][0], means[3][0], means[4][0], means[4][-1]])
        return cls(dmps, points, static, dt)

    def rollout(self, scrapes: int = 1, start: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(poses[T, 6], phase[T]) at the control rate: static, lift, pour, `scrapes` times the scrape, return."""
        rest = self.points[0] if start is None else np.asarray(start, np.float64)
        n = int(round(self.static / self.dt))
        poses, phase = self.serve(rest, scrapes)
        return np.concatenate([np.repeat(rest[None], n, 0), poses]), np.concatenate([np.zeros(n, int), phase])

    def serve(self, start: np.ndarray, scrapes: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """(poses[T, 6], phase[T]) of one serve from the wok at rest at `start`: lift, pour, `scrapes` times the
        scrape, return (to `start`)."""
        if scrapes < 1:
            raise ValueError(f"scrapes={scrapes}: a serve scrapes at least once")
        points = self.points + (np.asarray(start, np.float64) - self.points[0])
        poses, phase = [], []
        y, v = points[0].copy(), np.zeros(6)
        plan = [(0, points[1]), (1, points[2])] + [(2, points[3])] * scrapes + [(3, points[4])]
        for i, goal in plan:
            dmp = self.dmps[i]
            seg, v = dmp.rollout(y, goal, v, dmp.duration, self.dt)
            y = seg[-1]
            poses.append(seg)
            phase.append(np.full(len(seg), self.PHASES[i]))
        return np.concatenate(poses), np.concatenate(phase)

    # ---- (de)serialisation into flat arrays, as StirFryLeader's (`meta` named by META_FIELDS)
    def to_arrays(self) -> dict[str, np.ndarray]:
        return _dmps_to_arrays(self, self.META_FIELDS)

    @classmethod
    def from_arrays(cls, a: dict[str, np.ndarray]) -> "ServeLeader":
        return cls(*_dmps_from_arrays(a, cls.META_FIELDS, len(cls.PHASES)))


def _dmps_to_arrays(leader, fields: tuple[str, ...]) -> dict[str, np.ndarray]:
    """A leader's DMPs, connection points and timing as flat arrays; `fields` name `meta`'s entries, the DMPs'
    durations first."""
    n = len(leader.dmps)
    meta = dict(zip(fields[:n], (d.duration for d in leader.dmps)), static=leader.static, dt=leader.dt,
                alpha_y=leader.dmps[0].alpha_y, alpha_x=leader.dmps[0].alpha_x)
    return dict(weights=np.stack([d.weights for d in leader.dmps]), y0=np.stack([d.y0 for d in leader.dmps]),
                goal=np.stack([d.goal for d in leader.dmps]), meta=np.array([meta[name] for name in fields]),
                points=leader.points)


def _dmps_from_arrays(a: dict[str, np.ndarray], fields: tuple[str, ...], n: int) -> tuple[list[DMP], np.ndarray, float, float]:
    """(dmps, points, static, dt) of a leader's flat arrays (`to_arrays`), its first n `fields` the DMPs' durations."""
    meta = {name: float(x) for name, x in zip(fields, np.asarray(a["meta"], dtype=np.float64))}
    dmps = [DMP(np.asarray(a["weights"][i], np.float64), np.asarray(a["y0"][i], np.float64),
                np.asarray(a["goal"][i], np.float64), meta[duration], meta["alpha_y"], meta["alpha_x"])
            for i, duration in enumerate(fields[:n])]
    return dmps, np.asarray(a["points"], np.float64), meta["static"], meta["dt"]


def _forcing_scale(y0: np.ndarray, goal: np.ndarray) -> np.ndarray:
    delta = goal - y0
    return np.where(np.abs(delta) < MOVING, 1.0, delta)


@dataclass
class CycleAdjustment:
    """The closed loop's knobs in task terms, applied to the connection points and tau."""

    push: float = 0.0    # extra forward travel of the wok at the end of phase b [m]
    tilt: float = 0.0    # extra pitch at the end of phase c [rad] (negative = front edge higher)
    tempo: float = 1.0   # speed factor (> 1 faster)


class StirFryLeader:
    """Static phase + three DMPs per cycle for the 6-D wok pose, fitted from labelled demonstrations."""

    PHASES = (1, 2, 3)  # b, c, d (0 = static a)

    def __init__(self, dmps: list[DMP], points: np.ndarray, static: float, dt: float):
        self.dmps, self.points, self.static, self.dt = dmps, points, static, dt  # points: (4, 6) b0, c0, d0, b0'

    @classmethod
    def fit(cls, trajectories: list[np.ndarray], phases: list[np.ndarray], dt: float, n_basis: int = 40) -> "StirFryLeader":
        """trajectories: (T, 6) wok poses; phases: (T,) 0..3. Each phase's cycles are time-normalised to their
        mean length and averaged, then one DMP is fitted per phase."""
        means, static = mean_phase_segments(trajectories, phases, cls.PHASES, dt,
                                            "demonstrations need labelled phases b, c and d (phase values 1, 2, 3)")
        dmps = [DMP.fit(means[p], dt, n_basis) for p in cls.PHASES]
        points = np.stack([means[1][0], means[2][0], means[3][0], means[3][-1]])
        return cls(dmps, points, static, dt)

    def connection_points(self, adjust: CycleAdjustment = CycleAdjustment()) -> np.ndarray:
        """(4, 6) connection points after an adjustment (push moves b's goal and c's start and goal)."""
        p = self.points.copy()
        p[1:3, 0] += adjust.push
        p[2, 4] += adjust.tilt
        return p

    def rollout(self, n_cycles: int, adjust: CycleAdjustment | list[CycleAdjustment] = CycleAdjustment(),
                start: np.ndarray | None = None, with_static: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(poses[T, 6], phase[T], cycle[T]) at the control rate. `adjust`: one for every cycle, or a list with
        one per cycle (the closed loop's schedule: a replanned tail is continuous with the executed head)."""
        schedule = list(adjust) if isinstance(adjust, (list, tuple)) else [adjust] * n_cycles
        if len(schedule) != n_cycles:
            raise ValueError(f"{len(schedule)} adjustments for {n_cycles} cycles")
        shift = 0.0 if start is None else np.asarray(start) - self.points[0]
        rest = self.points[0] + shift  # adjustments never move the rest pose (the cycle's start and end)
        poses, phase, cycle = [], [], []
        if with_static:
            n = int(round(self.static / self.dt))
            poses.append(np.repeat(rest[None], n, 0))
            phase.append(np.zeros(n, int))
            cycle.append(np.zeros(n, int))
        y, v = rest.copy(), np.zeros(6)
        for k, adj in enumerate(schedule):
            points = self.connection_points(adj) + shift
            for i, (dmp, p) in enumerate(zip(self.dmps, self.PHASES)):
                seg, v = dmp.rollout(y, points[i + 1], v, dmp.duration / adj.tempo, self.dt)
                y = seg[-1]
                poses.append(seg)
                phase.append(np.full(len(seg), p))
                cycle.append(np.full(len(seg), k + 1))
        return np.concatenate(poses), np.concatenate(phase), np.concatenate(cycle)

    # ---- (de)serialisation into flat arrays, so the policy can keep the leader in registered buffers.
    # `meta` is one float64 vector whose entries are named by META_FIELDS.
    META_FIELDS = ("duration_push", "duration_tilt", "duration_pull", "static", "dt", "alpha_y", "alpha_x")

    def to_arrays(self) -> dict[str, np.ndarray]:
        return _dmps_to_arrays(self, self.META_FIELDS)

    @classmethod
    def from_arrays(cls, a: dict[str, np.ndarray]) -> "StirFryLeader":
        return cls(*_dmps_from_arrays(a, cls.META_FIELDS, len(cls.PHASES)))
