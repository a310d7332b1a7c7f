"""Xsens MVNX (version 4, the XML export of MVN Analyze, the paper's capture format) in: the hands' segment
poses -> the wok's and the spatula's tool poses -> an episode (`stirfry-data import mvnx`).

**The file.** `<mvnx version="4">` holds `<mvn version build>`, `<comment>`, and `<subject label frameRate
segmentCount recDate recDateMSecsSinceEpoch configuration userScenario>` with its `<segments>` (labels, each
with body points), optional `<sensors>` / `<joints>` / ergonomic angles, and `<frames>`. A frame's `type` is
`identity`, `tpose`, `tpose-isb` (calibration poses, skipped) or `normal` (the recording: `index`, `time` in ms
from the start). A normal frame holds, per segment in the order of `<segments>`, `<orientation>` (q0 q1 q2 q3 =
w x y z, segment to global) and `<position>` (x y z in metres, global frame: z up, x the heading at reset), and
other modalities (velocity, joint angles, ...) that are skipped. Parsed with the standard library's
ElementTree (why not the `mvnx` package: docs/design.md).

**Hands to tools.** The hand segment's origin is the wrist; its frame, at the T-pose, is the global one
(x: the thumb's side, y: to the left, so toward the fingers of the left hand and away from those of the
right, z: up). A cook holds a handle in a power grip: the tool runs through the fist along the thumb. The
default grip offset (`default_grip`), the tool frame's origin in the hand's frame, is then
(tool length, ±FIST_REACH, 0): the tool's length from the robot's tool models (`agents.tool_length`: 0.30 m for
the wok to its rim centre, 0.34 m for the spatula to its blade centre) and the fist's centre 8 cm from the
wrist along the fingers. Tool position p_tool = p_hand + R_hand · offset; a constant grip rotation cancels in
the relative orientations `HandMapping` takes (R(t) R(0)^T), so the offset alone is an option. Which hand holds
the wok is an option (left by default, as in the paper).

**World alignment.** Given (`--rotation`, as for `import hands`), or fitted from the first second: the yaw that
turns the pelvis' mean forward axis (x) over it to the robot's +x (MVN's global z is already up). Then the
`HandMapping` of `import hands` (scale given or fitted, orientations relative to the first frame), resampled to
the control rate, labelled and executed as any hand recording.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

VERSIONS = ("4",)                 # the MVNX versions this reader reads
FIST_REACH = 0.08                 # [m] wrist (the hand segment's origin) to the fist's centre, along the fingers
FIT_SECONDS = 1.0                 # the world alignment is fitted over this much of the recording's start
HANDS = {"left": "LeftHand", "right": "RightHand"}
MVN_SEGMENTS = ("Pelvis", "L5", "L3", "T12", "T8", "Neck", "Head", "RightShoulder", "RightUpperArm", "RightForeArm",
                "RightHand", "LeftShoulder", "LeftUpperArm", "LeftForeArm", "LeftHand", "RightUpperLeg",
                "RightLowerLeg", "RightFoot", "RightToe", "LeftUpperLeg", "LeftLowerLeg", "LeftFoot", "LeftToe")
CALIBRATION_FRAMES = ("identity", "tpose", "tpose-isb")


@dataclass
class MvnxRecording:
    """What an MVNX file holds of a recording: its metadata and, per normal frame, every segment's pose."""

    segments: tuple[str, ...]
    frame_index: np.ndarray                      # (T,) int, the frames' `index`
    time_ms: np.ndarray                          # (T,) int, the frames' `time` (ms from the start)
    positions: np.ndarray                        # (T, S, 3) [m], global frame
    orientations: np.ndarray                     # (T, S, 4) w x y z, segment to global
    frame_rate: float
    subject: str = ""
    recording_date: str = ""
    recording_date_ms: int | None = None
    configuration: str = ""
    user_scenario: str = ""
    comment: str = ""
    mvn_version: str = ""
    mvn_build: str = ""
    version: str = "4"
    extra: dict = field(default_factory=dict)    # what the writer adds beyond this (not read back)

    def pose(self, segment: str) -> tuple[np.ndarray, Rotation]:
        """(positions (T, 3), rotations) of one segment."""
        k = self.segments.index(segment)
        return self.positions[:, k], Rotation.from_quat(self.orientations[:, k], scalar_first=True)

    @property
    def seconds(self) -> np.ndarray:
        """(T,) the frames' times from the first, from their indices at the frame rate (`time` is rounded to ms)."""
        return (self.frame_index - self.frame_index[0]) / self.frame_rate


def _local(tag: str) -> str:
    return tag.rsplit("}", 1)[-1]


def _child(element: ET.Element, name: str) -> ET.Element | None:
    return next((c for c in element if _local(c.tag) == name), None)


def _floats(path: Path, element: ET.Element, what: str, expected: int, frame: str) -> np.ndarray:
    try:
        values = np.array((element.text or "").split(), dtype=np.float64)
    except ValueError:
        raise ValueError(f"{path}: frame {frame}: <{what}> holds a value that is not a number") from None
    if len(values) != expected:
        raise ValueError(f"{path}: frame {frame}: <{what}> holds {len(values)} values; the file's segments need {expected}")
    if not np.isfinite(values).all():
        raise ValueError(f"{path}: frame {frame}: <{what}> holds NaN/inf")
    return values


def read_mvnx(path: Path) -> MvnxRecording:
    """Read an MVNX file's metadata and its normal frames' segment poses; one clear error naming the file for
    what it cannot read (module docstring). Frames are read as they stream in, so a long recording is not held
    twice."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    meta: dict = {}
    segments: list[str] = []
    frames: list[tuple[int, int, np.ndarray, np.ndarray]] = []
    open_elements: list[str] = []  # the path from the root to the element at hand
    try:
        for event, element in ET.iterparse(path, events=("start", "end")):
            name = _local(element.tag)
            if event == "start":
                open_elements.append(name)
                if name == "mvnx" and not meta:
                    meta["version"] = element.get("version", "")
                    if meta["version"] not in VERSIONS:
                        raise ValueError(f"{path}: MVNX version {meta['version'] or '(none)'}; this importer reads "
                                         f"version {', '.join(VERSIONS)} (MVN Analyze 2019 and later): export the "
                                         "recording again as MVNX from a current MVN Analyze")
                elif not meta:
                    raise ValueError(f"{path}: not an MVNX file (its root element is <{name}>, not <mvnx>)")
                continue
            open_elements.pop()
            parent = open_elements[-1] if open_elements else ""
            if name == "mvn":
                meta.update(mvn_version=element.get("version", ""), mvn_build=element.get("build", ""))
            elif name == "comment":
                meta["comment"] = element.text or ""
            elif name == "segment" and parent == "segments":  # not the finger-tracking segments
                segments.append(element.get("label", ""))
            elif name == "frame" and parent == "frames":
                if element.get("type", "normal") == "normal":
                    frames.append(_normal_frame(path, element, len(segments)))
                element.clear()
            elif name == "subject":
                meta.update(subject=element.get("label", ""), frame_rate=element.get("frameRate"),
                            recording_date=element.get("recDate", ""), configuration=element.get("configuration", ""),
                            user_scenario=element.get("userScenario", ""),
                            recording_date_ms=element.get("recDateMSecsSinceEpoch"))
    except ET.ParseError as exc:
        raise ValueError(f"{path}: not readable as MVNX (XML error: {exc})") from None
    if "version" not in meta:
        raise ValueError(f"{path}: empty file")
    if meta.get("frame_rate") is None:
        raise ValueError(f"{path}: no <subject frameRate=...>: not an MVN Analyze export")
    try:
        rate = float(meta["frame_rate"])
    except ValueError:
        raise ValueError(f"{path}: frameRate {meta['frame_rate']!r} is not a number") from None
    if not frames:
        raise ValueError(f"{path}: no normal frames (only {', '.join(CALIBRATION_FRAMES)} calibration frames, or "
                         "none): export the recording, not a calibration")
    index = np.array([f[0] for f in frames])
    time_ms = np.array([f[1] for f in frames])
    _check_frames(path, index, time_ms, rate)
    date_ms = meta.pop("recording_date_ms")
    return MvnxRecording(segments=tuple(segments), frame_index=index, time_ms=time_ms,
                         positions=np.stack([f[3] for f in frames]).reshape(len(frames), -1, 3),
                         orientations=np.stack([f[2] for f in frames]).reshape(len(frames), -1, 4),
                         frame_rate=rate, recording_date_ms=None if date_ms is None else int(date_ms),
                         **{k: v for k, v in meta.items() if k != "frame_rate"})


def _normal_frame(path: Path, element: ET.Element, n_segments: int) -> tuple[int, int, np.ndarray, np.ndarray]:
    label = element.get("index", "?")
    try:
        index, time_ms = int(element.get("index")), int(round(float(element.get("time"))))
    except (TypeError, ValueError):
        raise ValueError(f"{path}: a normal frame (index {label}) has no numeric index and time") from None
    found = {}
    for what in ("orientation", "position"):
        child = _child(element, what)
        if child is None:
            raise ValueError(f"{path}: frame {index} (time {time_ms} ms) has no <{what}>: export the segments' "
                             "orientation and position (MVN Analyze: File > Export > MVNX, segment data)")
        found[what] = _floats(path, child, what, n_segments * (4 if what == "orientation" else 3), str(index))
    return index, time_ms, found["orientation"], found["position"]


def _check_frames(path: Path, index: np.ndarray, time_ms: np.ndarray, rate: float) -> None:
    """Refuse repeated and dropped frames (their index, or their time at the frame rate), and a recording too
    short or at a rate no capture has."""
    from .importers import DURATION_RANGE_S, RATE_RANGE_HZ

    if not RATE_RANGE_HZ[0] <= rate <= RATE_RANGE_HZ[1]:
        raise ValueError(f"{path}: frameRate {rate:g} Hz; a capture runs at {RATE_RANGE_HZ[0]:.0f}-{RATE_RANGE_HZ[1]:.0f} Hz")
    period = 1000.0 / rate
    step, dt = np.diff(index), np.diff(time_ms)
    repeated = np.flatnonzero((step <= 0) | (dt <= 0))
    if len(repeated):
        k = repeated[0] + 1
        raise ValueError(f"{path}: frame {index[k]} (time {time_ms[k]} ms) repeats or goes back from frame {index[k - 1]} "
                         f"(time {time_ms[k - 1]} ms); export the recording again, without edits to the frames")
    dropped = np.flatnonzero((step > 1) | (dt > 1.5 * period + 1))
    if len(dropped):
        k = dropped[0]
        raise ValueError(f"{path}: frames dropped after frame {index[k]} (time {time_ms[k]} ms): the next is {index[k + 1]} "
                         f"(time {time_ms[k + 1]} ms) at {rate:g} Hz; fill the gap in MVN Analyze, or cut the recording "
                         "there")
    seconds = (index[-1] - index[0]) / rate
    if seconds < DURATION_RANGE_S[0]:
        raise ValueError(f"{path}: the recording lasts {seconds:.2f} s ({len(index)} frames at {rate:g} Hz); one "
                         f"stir-fry cycle needs at least {DURATION_RANGE_S[0]:.0f} s")


def default_grip(tool: str, hand: str) -> np.ndarray:
    """The tool frame's origin in the hand segment's frame (module docstring: along the thumb, the fist's centre
    toward the fingers, which point to +y for the left hand and to -y for the right)."""
    from stirfry_tasks.agents import tool_length

    return np.array([tool_length(tool), FIST_REACH if hand == "left" else -FIST_REACH, 0.0])


def fitted_heading(path: Path, recording: MvnxRecording) -> float:
    """The yaw [rad] that turns the pelvis' mean forward axis over the first FIT_SECONDS to the world's +x."""
    if "Pelvis" not in recording.segments:
        raise ValueError(f"{path}: no Pelvis segment to fit the world alignment from; pass --rotation ROLL PITCH YAW")
    first = recording.seconds <= FIT_SECONDS
    forward = recording.pose("Pelvis")[1][first].apply([1.0, 0.0, 0.0]).mean(0)
    return -float(np.arctan2(forward[1], forward[0]))


def tool_trajectories(path: Path, recording: MvnxRecording, wok_hand: str = "left",
                      grips: dict[str, np.ndarray] | None = None) -> dict[str, tuple[np.ndarray, Rotation]]:
    """{"left": the wok's (positions, rotations), "right": the spatula's}, in the recording's frame: keyed by
    the robot arm that holds each tool (the left holds the wok), whichever of the cook's hands held it."""
    if wok_hand not in HANDS:
        raise ValueError(f"--wok-hand {wok_hand!r}: give left or right")
    missing = [HANDS[h] for h in HANDS if HANDS[h] not in recording.segments]
    if missing:
        raise ValueError(f"{path}: no {' or '.join(missing)} segment (the file has {', '.join(recording.segments)}); "
                         "export a configuration with both hands (FullBody or UpperBody)")
    spatula_hand = "right" if wok_hand == "left" else "left"
    out = {}
    for arm, tool, hand in (("left", "wok", wok_hand), ("right", "spatula", spatula_hand)):
        position, rotation = recording.pose(HANDS[hand])
        grip = (grips or {}).get(tool)
        grip = default_grip(tool, hand) if grip is None else np.asarray(grip, dtype=np.float64)
        out[arm] = (position + rotation.apply(grip), rotation)
    return out


def mvnx_to_episode(path: Path, mapping, content: str, env_seed: int, task: str, wok_hand: str = "left",
                    grips: dict[str, np.ndarray] | None = None):
    """One MVNX recording -> an EpisodeSpec of `task`, mapped as `import hands` maps (HandMapping); the world
    alignment fitted from the first second when `mapping` gives no rotation (None)."""
    from dataclasses import replace

    from .importers import tools_to_episode

    recording = read_mvnx(path)
    tools = tool_trajectories(path, recording, wok_hand, grips)
    if mapping.rotation_rpy is None:
        mapping = replace(mapping, rotation_rpy=(0.0, 0.0, fitted_heading(path, recording)))
    recorded = dict(subject=recording.subject, recording_date=recording.recording_date,
                    frame_rate=recording.frame_rate, configuration=recording.configuration,
                    user_scenario=recording.user_scenario, mvn_version=recording.mvn_version, wok_hand=wok_hand,
                    world_rotation_rpy=[round(float(a), 6) for a in mapping.rotation_rpy])
    return tools_to_episode(path, recording.seconds, tools, mapping, content, env_seed, task,
                            source=f"mvnx:{Path(path).name}:{recording.subject}", extra=dict(mvnx=recorded))


def recording_of_tools(wok: np.ndarray, spatula: np.ndarray, dt: float, rate_hz: float = 60.0, heading: float = 0.7,
                       offset=(1.2, -0.4, 0.0), wok_hand: str = "left", grips: dict[str, np.ndarray] | None = None,
                       grip_turn: Rotation = Rotation.from_euler("xyz", (0.3, -0.2, 0.5))) -> MvnxRecording:
    """The MVN recording of a cook whose hands move two (T, 6) tool pose trajectories (world frame, xyz + rpy,
    `dt` apart): resampled to `rate_hz`, seen in a global frame turned by `heading` about z and moved by
    `offset`, each hand holding its tool with the grip offset `grips` gives (default_grip otherwise) and a grip
    rotation `grip_turn`; the pelvis faces the world's +x turned by `heading`; the other segments stand still.
    What `tool_trajectories` and the world alignment invert, so the importer's tests start from a demonstration."""
    from scipy.spatial.transform import Slerp

    t = np.arange(len(wok)) * dt
    index = np.arange(int(np.floor(t[-1] * rate_hz)) + 1)
    grid = index / rate_hz
    turn = Rotation.from_euler("z", heading)
    positions = np.tile(np.linspace(-0.5, 0.5, 3 * len(MVN_SEGMENTS)).reshape(1, -1, 3), (len(grid), 1, 1))
    orientations = np.tile(turn.as_quat(scalar_first=True), (len(grid), len(MVN_SEGMENTS), 1))
    positions[:, MVN_SEGMENTS.index("Pelvis")] = turn.apply([-0.4, 0.0, 0.95]) + offset
    spatula_hand = "right" if wok_hand == "left" else "left"
    for tool, poses, hand in (("wok", wok, wok_hand), ("spatula", spatula, spatula_hand)):
        rotation = turn * Slerp(t, Rotation.from_euler("xyz", poses[:, 3:6]))(grid) * grip_turn
        tool_position = turn.apply(np.stack([np.interp(grid, t, poses[:, k]) for k in range(3)], 1)) + offset
        grip = (grips or {}).get(tool)
        grip = default_grip(tool, hand) if grip is None else np.asarray(grip, dtype=np.float64)
        k = MVN_SEGMENTS.index(HANDS[hand])
        positions[:, k] = tool_position - rotation.apply(grip)
        orientations[:, k] = rotation.as_quat(scalar_first=True)
    return MvnxRecording(segments=MVN_SEGMENTS, frame_index=index + 120, time_ms=np.round(grid * 1000).astype(int),
                         positions=positions, orientations=orientations, frame_rate=rate_hz, subject="cook 1",
                         recording_date="Thu Mar 3 10:12:31.000 2022", recording_date_ms=1646302351000,
                         configuration="FullBody", user_scenario="noLevel", comment="stir-fry, rice",
                         mvn_version="2022.0.1", mvn_build="Version 2022.0.1. Build 8341. Date 2022-02-16.")


def write_mvnx(path: Path, recording: MvnxRecording) -> None:
    """Write `recording` as MVN Analyze writes an MVNX 4 export: the namespace, metadata, segments with body
    points, sensors, joints, the identity / tpose / tpose-isb calibration frames and, in the normal frames,
    velocity and joint angles beside orientation and position (`recording.extra` may give them; zeros
    otherwise). A template for converters, and what the importer's tests read."""
    from xml.sax.saxutils import quoteattr

    def numbers(values) -> str:
        return " ".join(f"{v:.17g}" for v in np.ravel(values))

    n = len(recording.segments)
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             '<mvnx version="{}" xmlns="http://www.xsens.com/mvn/mvnx">'.format(recording.version),
             f'<mvn version={quoteattr(recording.mvn_version)} build={quoteattr(recording.mvn_build)}/>',
             f'<comment>{recording.comment}</comment>']
    date_ms = "" if recording.recording_date_ms is None else f' recDateMSecsSinceEpoch="{recording.recording_date_ms}"'
    lines.append(f'<subject label={quoteattr(recording.subject)} torsoColor="#ea6852" frameRate="{recording.frame_rate:g}" '
                 f'segmentCount="{n}" recDate={quoteattr(recording.recording_date)}{date_ms} '
                 f'configuration={quoteattr(recording.configuration)} userScenario={quoteattr(recording.user_scenario)} '
                 'processingQuality="HD">')
    lines.append("<segments>")
    for k, label in enumerate(recording.segments):
        lines.append(f'<segment label="{label}" id="{k + 1}"><points>'
                     f'<point label="p{label}"><pos_b>0 0 0</pos_b></point>'
                     f'<point label="jTop{label}"><pos_b>0 0 0.1</pos_b></point></points></segment>')
    lines.append("</segments>")
    lines.append("<sensors>" + "".join(f'<sensor label="{s}"/>' for s in recording.segments[:3]) + "</sensors>")
    lines.append('<joints><joint label="jL5S1"><connector1>Pelvis/jL5S1</connector1><connector2>L5/jL5S1</connector2>'
                 "</joint></joints>")
    lines.append(f'<frames segmentCount="{n}" sensorCount="3" jointCount="1">')
    calibration = dict(orientation=np.tile([1.0, 0.0, 0.0, 0.0], n), position=np.linspace(-1.0, 1.0, 3 * n))
    for kind in CALIBRATION_FRAMES:
        lines.append(f'<frame time="0" tc="00:00:00:00" ms="0" type="{kind}"><orientation>{numbers(calibration["orientation"])}'
                     f'</orientation><position>{numbers(calibration["position"])}</position></frame>')
    velocity = recording.extra.get("velocity", np.zeros_like(recording.positions))
    for t in range(len(recording.frame_index)):
        lines.append(f'<frame time="{recording.time_ms[t]}" index="{recording.frame_index[t]}" tc="00:00:00:{t % 60:02d}" '
                     f'ms="{(recording.recording_date_ms or 0) + int(recording.time_ms[t])}" type="normal">'
                     f"<orientation>{numbers(recording.orientations[t])}</orientation>"
                     f"<position>{numbers(recording.positions[t])}</position>"
                     f"<velocity>{numbers(velocity[t])}</velocity>"
                     f"<jointAngle>{numbers(np.zeros(3))}</jointAngle></frame>")
    lines += ["</frames>", "</subject>", '<securityCode code="KLN8"/>', "</mvnx>"]
    from stirfry_tasks.files import atomic_write

    atomic_write(path, "\n".join(lines) + "\n")
