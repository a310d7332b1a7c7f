"""Bring existing recordings in: two-hand IMU exports (CSV / .npy) and ManiSkill `RecordEpisode` files.

**Hand recordings.** A CSV with a header, or a .npy array, one row per sample:

* CSV columns: `t` (seconds), `{left,right}_{x,y,z}` (metres), and the orientation either as
  `{left,right}_{qw,qx,qy,qz}` or as `{left,right}_{roll,pitch,yaw}` (radians, R = Rz Ry Rx). Xsens-style
  prefixes `LeftHand_` / `RightHand_` are accepted for `left_` / `right_`.
* .npy: shape (T, 13) = [t, left xyz rpy, right xyz rpy] or (T, 15) = [t, left xyz qwxyz, right xyz qwxyz].

**Human -> robot mapping** (`HandMapping`), applied per hand h with its tool's rest pose (p_h0, R = I):
p_robot(t) = p_h0 + R_map · s · (p(t) − mean_t p), R_robot(t) = R_map · R(t) · R(0)ᵀ · R_mapᵀ.
R_map (given as roll/pitch/yaw) turns the recording frame into the world frame (x forward, z up); s is given,
or fitted so that the left hand's forward excursion (5th–95th percentile) equals the canonical push amplitude;
orientations are taken relative to the first sample, since an IMU's absolute heading is arbitrary. The result
is resampled to the control rate (linear in position, slerp in rotation), validated (NaN, monotonic time,
reachability, each error naming file and row), labelled with phases/cycles from the wok's motion, and then
executed in StirFry-v1.

**Xsens MVNX** (the paper's capture format): `stirfry_datasets.mvnx` reads the hands' segments, turns them
into tool poses, and maps them as above.

**ManiSkill trajectories.** `RecordEpisode` .h5 + .json of StirFry-v1 in its default control mode (`pd_ee_pose_compliant`): each
episode's actions are re-executed from its recorded reset seed (physx_cpu is deterministic), so images and
content state are regenerated exactly.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

import stirfry_tasks
from stirfry_tasks.motions import CycleShape, label_wok_motion, rest_poses
from stirfry_tasks.spec import DEFAULT_CONTROL_MODE, DEFAULT_TASK, WOK

from .record import EpisodeSpec, validate_actions

ORIENTATIONS = {"quat": ("qw", "qx", "qy", "qz"), "rpy": ("roll", "pitch", "yaw")}
ALIASES = {"lefthand_": "left_", "righthand_": "right_"}


@dataclass(frozen=True)
class HandMapping:
    scale: float | None = None                      # None: fitted to the canonical push amplitude
    rotation_rpy: tuple[float, float, float] | None = (0.0, 0.0, 0.0)  # None: MVNX's, fitted (stirfry_datasets.mvnx)

    def apply(self, hands: dict[str, tuple[np.ndarray, Rotation]]) -> dict[str, np.ndarray]:
        if self.rotation_rpy is None:
            raise ValueError("no recording-to-world rotation: pass --rotation ROLL PITCH YAW")
        r_map = Rotation.from_euler("xyz", self.rotation_rpy)
        scale = self.scale
        if scale is None:
            forward = r_map.apply(hands["left"][0] - hands["left"][0].mean(0))[:, 0]
            excursion = np.percentile(forward, 95) - np.percentile(forward, 5)
            if excursion < 1e-6:
                raise ValueError("cannot fit the scale: the left hand does not move; pass --scale")
            scale = CycleShape().push / excursion
        out = {}
        for (name, (pos, rot)), rest in zip(hands.items(), rest_poses()):
            p = rest[:3] + scale * r_map.apply(pos - pos.mean(0))
            relative = r_map * rot * rot[0].inv() * r_map.inv()
            out[name] = np.concatenate([p, relative.as_euler("xyz")], axis=1)
        return out


DELIMITERS = {",": "comma", ";": "semicolon", "\t": "tab"}
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6}
# what a hand recording may look like once its timestamps are in seconds; anything else is refused before
# it is resampled and simulated (a recording read in the wrong unit would otherwise run for hours)
DURATION_RANGE_S = (1.0, 600.0)  # at least one stir-fry cycle, at most ten minutes
RATE_RANGE_HZ = (10.0, 5000.0)


def _read_csv(path: Path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """A header and numeric rows; a UTF-8 byte-order mark and blank lines are ignored, the delimiter (comma,
    semicolon or tab) is detected from the header."""
    with open(path, newline="", encoding="utf-8-sig") as f:
        lines = [(i, line) for i, line in enumerate(f.read().splitlines(), start=1) if line.strip()]
    if not lines:
        raise ValueError(f"{path}: empty file")
    header_no, header = lines[0]
    found = [d for d in DELIMITERS if d in header]
    if len(found) > 1:
        raise ValueError(f"{path}: the header mixes delimiters ({', '.join(DELIMITERS[d] for d in found)}); "
                         "use one of comma, semicolon or tab throughout")
    delimiter = found[0] if found else ","
    rows = list(csv.reader((line for _, line in lines), delimiter=delimiter))
    cols = [h.strip().lower() for h in rows[0]]
    for alias, canon in ALIASES.items():
        cols = [c.replace(alias, canon) if c.startswith(alias) else c for c in cols]
    data = []
    for (i, line), row in zip(lines[1:], rows[1:]):
        if len(row) != len(cols):
            other = [DELIMITERS[d] for d in DELIMITERS if d != delimiter and d in line]
            hint = f" (it contains a {other[0]}: mixed delimiters?)" if other else ""
            raise ValueError(f"{path}: line {i} has {len(row)} {DELIMITERS[delimiter]}-separated fields, the header "
                             f"has {len(cols)}{hint}")
        try:
            data.append([float(x) for x in row])
        except ValueError:
            bad = next(j for j, x in enumerate(row) if not _is_number(x))
            hint = " (a decimal comma? write decimals with a point)" if "," in row[bad] else ""
            raise ValueError(f"{path}: line {i}, column {cols[bad]!r}: {row[bad]!r} is not a number{hint}") from None
    arr = np.array(data, dtype=np.float64).reshape(-1, len(cols))
    return arr, {c: arr[:, j] for j, c in enumerate(cols)}


def _is_number(text: str) -> bool:
    try:
        float(text)
        return True
    except ValueError:
        return False


def _load_npy(path: Path) -> np.ndarray:
    try:
        arr = np.load(path, allow_pickle=False)
    except (ValueError, OSError) as exc:
        raise ValueError(f"{path}: not a numeric .npy array ({exc})") from None
    if not np.issubdtype(arr.dtype, np.number):
        raise ValueError(f"{path}: dtype {arr.dtype} is not numeric; save the recording as a float array")
    return arr.astype(np.float64)


def check_timing(path: Path, t: np.ndarray) -> None:
    """Refuse timestamps that no hand recording has (in seconds), and name the unit they look like."""
    span, rate = float(t[-1] - t[0]), float((len(t) - 1) / max(t[-1] - t[0], 1e-12))
    (shortest, longest), (lo, hi) = DURATION_RANGE_S, RATE_RANGE_HZ
    plausible = lambda span, rate: shortest <= span <= longest and lo <= rate <= hi  # noqa: E731
    if plausible(span, rate):
        return
    fits = [u for u, f in TIME_UNITS.items() if f != 1.0 and plausible(span * f, rate / f)]
    hint = f": they look like {dict(ms='milliseconds', us='microseconds')[fits[0]]}; pass --time-unit {fits[0]}" \
        if fits else f"; a recording lasts {shortest:.0f}-{longest:.0f} s, sampled at {lo:.0f}-{hi:.0f} Hz"
    span_text = f"{span:,.0f}".replace(",", " ") if span >= 1 else f"{span:.3g}"
    raise ValueError(f"{path}: timestamps span {span_text} s at {rate:.3g} Hz{hint}")


def read_hands(path: Path, time_unit: str = "s") -> tuple[np.ndarray, dict[str, tuple[np.ndarray, Rotation]]]:
    """-> (timestamps[T] in seconds, {"left": (positions[T, 3], rotations), "right": ...}); validated.
    `time_unit`: the unit of the file's timestamps (s, ms or us)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(path)
    if time_unit not in TIME_UNITS:
        raise ValueError(f"time unit {time_unit!r}: use one of {', '.join(TIME_UNITS)}")
    if path.suffix == ".npy":
        arr = _load_npy(path)
        if arr.ndim != 2 or arr.shape[1] not in (13, 15):
            raise ValueError(f"{path}: expected shape (T, 13) [t, left xyz rpy, right xyz rpy] or (T, 15) with "
                             f"quaternions, got {arr.shape}")
        k = 6 if arr.shape[1] == 13 else 7
        kind = "rpy" if k == 6 else "quat"
        columns = {"t": arr[:, 0]}
        for h, start in (("left", 1), ("right", 1 + k)):
            for j, axis in enumerate(("x", "y", "z") + ORIENTATIONS[kind]):
                columns[f"{h}_{axis}"] = arr[:, start + j]
        data = arr
    else:
        data, columns = _read_csv(path)
    missing = [c for c in ("t", "left_x", "left_y", "left_z", "right_x", "right_y", "right_z") if c not in columns]
    kinds = [k for k, names in ORIENTATIONS.items() if all(f"{h}_{n}" in columns for h in ("left", "right") for n in names)]
    if missing or not kinds:
        need = missing + ([] if kinds else ["{left,right}_{qw,qx,qy,qz} or {left,right}_{roll,pitch,yaw}"])
        raise ValueError(f"{path}: missing columns: {', '.join(need)}")
    bad = np.nonzero(~np.isfinite(data).all(axis=1))[0]
    if len(bad):
        raise ValueError(f"{path}: data row {bad[0]} contains NaN/inf")
    t = columns["t"] * TIME_UNITS[time_unit]
    if len(t) < 2:
        raise ValueError(f"{path}: needs at least 2 samples")
    back = np.nonzero(np.diff(t) <= 0)[0]
    if len(back):
        raise ValueError(f"{path}: timestamps not strictly increasing at data row {back[0] + 1} "
                         f"({columns['t'][back[0]]} -> {columns['t'][back[0] + 1]})")
    check_timing(path, t)
    hands = {}
    for h in ("left", "right"):
        pos = np.stack([columns[f"{h}_{a}"] for a in "xyz"], 1)
        if kinds[0] == "quat":
            q = np.stack([columns[f"{h}_{n}"] for n in ORIENTATIONS["quat"]], 1)
            norm = np.linalg.norm(q, axis=1)
            zero = np.nonzero(norm < 1e-6)[0]
            if len(zero):
                raise ValueError(f"{path}: {h} quaternion is zero at data row {zero[0]}")
            rot = Rotation.from_quat(q / norm[:, None], scalar_first=True)
        else:
            rot = Rotation.from_euler("xyz", np.stack([columns[f"{h}_{n}"] for n in ORIENTATIONS["rpy"]], 1))
        hands[h] = (pos, rot)
    return t, hands


def export_hands_csv(path: Path, left: np.ndarray, right: np.ndarray, dt: float = 0.02, rate_hz: float = 100.0,
                     quaternions: bool = True, offset=(0.3, -0.2, 1.0), heading: float = 0.7) -> None:
    """Write two (T, 6) pose trajectories in the hand-recording CSV format above, as an IMU would export them:
    resampled to `rate_hz`, positions offset, orientations seen through an arbitrary IMU heading. A template
    for real recordings, and what the importer's round-trip test and benchmark read."""
    t = np.arange(len(left)) * dt
    grid = np.arange(0, t[-1], 1.0 / rate_hz)
    imu = Rotation.from_euler("z", heading)
    header, cols = ["t"], [grid]
    for name, poses in (("LeftHand", left), ("RightHand", right)):
        for k, axis in enumerate("xyz"):
            header.append(f"{name}_{axis}")
            cols.append(np.interp(grid, t, poses[:, k]) + offset[k])
        rot = Rotation.from_euler("xyz", np.stack([np.interp(grid, t, poses[:, 3 + k]) for k in range(3)], 1))
        if quaternions:
            header += [f"{name}_{n}" for n in ORIENTATIONS["quat"]]
            cols += list((imu * rot * imu.inv()).as_quat(scalar_first=True).T)
        else:
            header += [f"{name}_{n}" for n in ORIENTATIONS["rpy"]]
            cols += list(rot.as_euler("xyz").T)
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(header)
        writer.writerows(np.stack(cols, 1).tolist())


def resample(t: np.ndarray, poses: np.ndarray, fps: int) -> np.ndarray:
    """(T, 6) xyz+rpy at arbitrary times -> uniform `fps` (linear position, slerp rotation)."""
    grid = np.arange(t[0], t[-1] + 1e-9, 1.0 / fps)
    pos = np.stack([np.interp(grid, t, poses[:, i]) for i in range(3)], 1)
    rot = Slerp(t, Rotation.from_euler("xyz", poses[:, 3:6]))(grid).as_euler("xyz")
    return np.concatenate([pos, rot], 1)


def hands_to_episode(path: Path, mapping: HandMapping, content: str, env_seed: int,
                     time_unit: str = "s", task: str = DEFAULT_TASK) -> EpisodeSpec:
    t, hands = read_hands(path, time_unit)
    return tools_to_episode(path, t, hands, mapping, content, env_seed, task, source=f"hands:{Path(path).name}")


def tools_to_episode(path: Path, t: np.ndarray, tools: dict[str, tuple[np.ndarray, Rotation]], mapping: HandMapping,
                     content: str, env_seed: int, task: str, source: str, extra: dict | None = None) -> EpisodeSpec:
    """Recorded tool poses ({"left": the wok's, "right": the spatula's}, at times `t` in seconds) -> an episode:
    mapped (HandMapping), resampled to the control rate, checked (naming `path`) and labelled from the wok;
    `extra`: the recording's metadata, kept with the episode (meta/stirfry_episodes.json)."""
    mapped = mapping.apply(tools)
    fps = stirfry_tasks.CONTROL_FREQ
    left, right = (resample(t, mapped[h], fps) for h in ("left", "right"))
    actions = np.concatenate([left, right], 1)
    validate_actions(actions, str(path))
    phase, cycle = label_wok_motion(left, task)
    return EpisodeSpec(actions, phase, cycle, content=content, env_seed=env_seed, source=source, task=task,
                       extra=dict(extra or {}))


def maniskill_episodes(h5_path: Path, task: str = DEFAULT_TASK) -> tuple[list[EpisodeSpec], dict]:
    """(episodes, env kwargs) of a ManiSkill RecordEpisode file pair (.h5 + .json) of `task` in its default control mode."""
    import h5py

    h5_path = Path(h5_path)
    meta_path = h5_path.with_suffix(".json")
    if not meta_path.exists():
        raise FileNotFoundError(f"{meta_path}: RecordEpisode writes a .json beside the .h5; both are needed")
    meta = json.loads(meta_path.read_text())
    env_info = meta.get("env_info", {})
    if str(env_info.get("env_id")).split(":")[-1] != task:  # RecordEpisode writes stirfry_tasks:<task>
        raise ValueError(f"{meta_path}: env_id is {env_info.get('env_id')!r}, not the --task {task}: pass "
                         f"--task {str(env_info.get('env_id')).split(':')[-1]} if it is one of the suite's tasks")
    kwargs = env_info.get("env_kwargs", {})
    if kwargs.get("control_mode") not in (None, DEFAULT_CONTROL_MODE):  # re-executed in the default mode
        raise ValueError(f"{meta_path}: control_mode {kwargs['control_mode']!r}; the import re-executes the actions in "
                         f"{task}'s default {DEFAULT_CONTROL_MODE!r}, so record with that one (or leave it unset)")
    specs = []
    with h5py.File(h5_path, "r") as f:
        for ep in meta["episodes"]:
            key = f"traj_{ep['episode_id']}"
            if key not in f:
                raise ValueError(f"{h5_path}: {key} listed in the .json is missing")
            actions = np.asarray(f[key]["actions"], dtype=np.float64).reshape(-1, 12)
            validate_actions(actions, f"{h5_path}:{key}")
            seed = ep.get("reset_kwargs", {}).get("seed", ep.get("episode_seed", 0))
            seed = int(np.atleast_1d(seed)[0])
            phase, cycle = label_wok_motion(actions[:, WOK], task)
            specs.append(EpisodeSpec(actions, phase, cycle, content=kwargs.get("content", "rice"), env_seed=seed,
                                     source=f"maniskill:{h5_path.name}:{key}", task=task))
    return specs, kwargs
