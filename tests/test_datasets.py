"""Demonstrations -> LeRobot datasets: the demonstrator, splits, writer, importers, bad input."""

import csv
import json
import re
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from stirfry_datasets import demonstrator, importers, mvnx
from stirfry_datasets.cli import PAPER_SPLITS, TEST_SCALES, TRAIN_SCALES, VAL_SCALES, main
from stirfry_datasets.record import (EpisodeSpec, execute, read_episodes, read_splits, remove_stale_staging,
                                     validate_actions, write_dataset)
from stirfry_tasks.agents import blade_resting_height
from stirfry_tasks.motions import PHASES

BIN = Path(sys.executable).parent


# ---------------------------------------------------------------- fast: no simulator
def test_paper_splits_are_disjoint_and_complete():
    assert TRAIN_SCALES == (0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2, 1.3, 1.4, 1.5)
    assert VAL_SCALES == (0.65, 0.75) and TEST_SCALES == (0.85,)
    by_split = {}
    for split, scale in PAPER_SPLITS:
        by_split.setdefault(split, set()).add(scale)
    assert not (by_split["train"] & by_split["val"]) and not (by_split["train"] & by_split["test"])
    assert not (by_split["val"] & by_split["test"])


def test_scale_is_amplitude_about_the_mean_with_time_kept():
    demo = demonstrator.sample_demo(0, n_cycles=2)
    scaled = demonstrator.scale_demo(demo, 1.3)
    assert scaled.left.shape == demo.left.shape and np.array_equal(scaled.phase, demo.phase)
    np.testing.assert_allclose(scaled.left.mean(0), demo.left.mean(0), atol=1e-12)
    np.testing.assert_allclose(scaled.right - scaled.right.mean(0), 1.3 * (demo.right - demo.right.mean(0)), atol=1e-12)


def test_scaled_copies_keep_the_blades_height_over_the_bowl_when_asked_and_scale_the_rest():
    """scale_demo(blade_height="kept"): the wok and the blade's place and turn in the wok's frame as the paper's
    scaling gives them, the blade's height above where it meets the bowl the demonstration's at every step."""
    from stirfry_tasks.agents import blade_height_above_bowl
    from stirfry_tasks.poses import pose_in_frame

    demo = demonstrator.sample_demo(0, n_cycles=2)
    height = np.array([blade_height_above_bowl(w, s) for w, s in zip(demo.left, demo.right)])
    for scale in (0.5, 1.5):
        paper, kept = demonstrator.scale_demo(demo, scale), demonstrator.scale_demo(demo, scale, "kept")
        assert np.array_equal(kept.left, paper.left)
        kept_height = np.array([blade_height_above_bowl(w, s) for w, s in zip(kept.left, kept.right)])
        paper_height = np.array([blade_height_above_bowl(w, s) for w, s in zip(paper.left, paper.right)])
        np.testing.assert_allclose(kept_height, height, atol=1e-6)
        assert np.abs(paper_height - height).max() > 3e-3  # the paper's copies move the press by millimetres
        paper_local, kept_local = pose_in_frame(paper.left, paper.right), pose_in_frame(kept.left, kept.right)
        np.testing.assert_allclose(kept_local[:, [0, 1, 3, 4, 5]], paper_local[:, [0, 1, 3, 4, 5]], atol=1e-9)
    assert np.array_equal(demonstrator.scale_demo(demo, 1.0, "kept").right, demonstrator.scale_demo(demo, 1.0).right)
    with pytest.raises(ValueError, match="blade_height='lifted'"):
        demonstrator.scale_demo(demo, 0.5, "lifted")
    # the dataset commands' copies (stirfry-data ... --blade-height kept) are made the same way
    from stirfry_datasets.cli import scaled_specs

    base = [EpisodeSpec(demo.actions, demo.phase, demo.cycle, env_seed=0)]
    for spec in scaled_specs(base, [("train", 0.5), ("test", 1.5)], ["rice"], "kept"):
        kept = demonstrator.scale_demo(demo, spec.scale, "kept")
        assert np.array_equal(spec.actions, kept.actions)


def test_demonstrator_is_seeded_and_varies_like_a_human():
    a, b, c = demonstrator.sample_demo(1), demonstrator.sample_demo(1), demonstrator.sample_demo(2)
    assert np.array_equal(a.actions, b.actions)
    assert len(a.left) != len(c.left) or not np.allclose(a.left, c.left)
    assert set(np.unique(a.phase)) == {0, 1, 2, 3} and a.cycle.max() == 4


def test_the_demonstrator_pushes_and_tilts_less_with_a_fuller_wok_and_keeps_the_rest_of_its_motion():
    """demonstrator.portion_push / portion_tilt: the usual strokes up to the usual portion, FULL_WOK_PUSH and
    FULL_WOK_TILT of them from 1.5 times that; `tilt_rule=False` keeps the usual tilt."""
    for rule, full_share in ((demonstrator.portion_push, demonstrator.FULL_WOK_PUSH),
                             (demonstrator.portion_tilt, demonstrator.FULL_WOK_TILT)):
        assert rule(0.5) == rule(1.0) == 1.0
        assert rule(1.5) == rule(2.0) == full_share < 1.0
        assert 1.0 > rule(1.25) > full_share
    usual, half, full = (demonstrator.sample_demo(4, n_cycles=2, fill=f) for f in (1.0, 0.5, 2.0))
    push_only = demonstrator.sample_demo(4, n_cycles=2, fill=2.0, tilt_rule=False)
    assert np.array_equal(usual.actions, half.actions) and np.array_equal(usual.phase, full.phase)
    push = lambda demo: np.ptp(demo.left[:, 0])  # noqa: E731  the wok's travel along the push
    tilt = lambda demo: np.ptp(demo.left[:, 4])  # noqa: E731  the wok's pitch range
    assert push(full) / push(usual) == pytest.approx(demonstrator.FULL_WOK_PUSH, rel=0.08)  # the tilt's lift and tremor too
    assert tilt(full) / tilt(usual) == pytest.approx(demonstrator.FULL_WOK_TILT, rel=0.05)  # tremor
    np.testing.assert_array_equal(push_only.left[:, 4], usual.left[:, 4])  # the usual tilt
    np.testing.assert_array_equal(push_only.left[:, 0], full.left[:, 0])  # the same push


def test_spatula_is_not_a_function_of_the_current_wok_pose():
    """Equal wok poses at different times must map to different spatula poses (lag + memory + contact modes)."""
    demo = demonstrator.sample_demo(3)
    left, right = demo.left, demo.right
    i, j = np.triu_indices(len(left), k=5)
    close = np.linalg.norm(left[i, :3] - left[j, :3], axis=1) < 0.002
    close &= np.abs(left[i, 4] - left[j, 4]) < 0.01
    spread = np.linalg.norm(right[i[close], :3] - right[j[close], :3], axis=1)
    assert close.sum() > 20 and np.percentile(spread, 90) > 0.01


def test_follower_floor_differs_only_by_the_demonstrators_own_randomness():
    wok_rng = np.random.default_rng(5)
    left, phase, _ = demonstrator.wok_motion(wok_rng, 3, 0.02)
    r1 = demonstrator.follower(left, phase, 0.02, np.random.default_rng(1))
    r2 = demonstrator.follower(left, phase, 0.02, np.random.default_rng(2))
    diff = np.abs(r1 - r2)[:, :3].max()
    assert 0.0005 < diff < 0.03


def test_noise_free_follower_is_the_nominal_response_the_samples_scatter_around():
    left, phase, _ = demonstrator.wok_motion(np.random.default_rng(5), 3, 0.02)
    reference = demonstrator.follower(left, phase, 0.02, None, noise=False)
    assert np.array_equal(reference, demonstrator.follower(left, phase, 0.02, np.random.default_rng(9), noise=False))
    samples = np.stack([demonstrator.follower(left, phase, 0.02, np.random.default_rng(k)) for k in range(8)])
    spread = np.abs(samples - reference)[..., :3].max()
    assert 0.0005 < spread < 0.03  # the samples differ from it by the demonstrator's randomness only
    assert np.abs(samples.mean(0) - reference)[:, :3].mean() < np.abs(samples[0] - reference)[:, :3].mean()
    with pytest.raises(ValueError, match="pass an rng"):
        demonstrator.follower(left, phase, 0.02, None)


def test_periodic_wok_motion_pushes_then_tilts_at_its_frequency():
    left, phase = demonstrator.periodic_wok_motion(0.9, 6.0, 0.02, static=0.5)
    assert left.shape == (325, 6) and (phase[:25] == 0).all() and set(phase[25:]) == {1, 2, 3}
    push = left[25:, 0] - left[0, 0]
    assert push.max() == pytest.approx(0.11, abs=1e-3) and push.min() == pytest.approx(0.0, abs=1e-9)
    spectrum = np.abs(np.fft.rfft(push - push.mean()))
    assert np.fft.rfftfreq(len(push), 0.02)[spectrum.argmax()] == pytest.approx(0.9, abs=1 / 6.0)
    tilting = phase == 2
    assert (np.gradient(left[:, 4])[tilting] < 0).all()  # c: the front edge rises (pitch goes negative)


def test_phases_read_from_the_wok_motion_agree_with_the_demonstrators_labels():
    from stirfry_tasks.motions import phases_of_wok_motion

    for seed in range(3):
        demo = demonstrator.sample_demo(seed)
        phase = phases_of_wok_motion(demo.left, 0.02)
        assert (phase == demo.phase).mean() > 0.9  # they differ at the boundaries, by a step or two
        for p in range(4):
            assert (phase[demo.phase == p] == p).mean() > 0.8


def _in_wok_frame(demo):
    """The spatula's blade position and roll in the wok's frame, per step."""
    from stirfry_tasks.poses import pose_in_frame

    local = pose_in_frame(demo.left, demo.right)
    return local[:, :3], local[:, 3]


def test_demonstrators_spatula_stirs_turns_over_and_gathers():
    """Each phase's job, read from the noise-free response: on the bowl while stirring (b) and gathering (d),
    lifted with its tip rolled up and carried forward while the wok tilts (c), and drawn back toward the centre
    through the pull-back, against the content's forward surge."""
    rng = np.random.default_rng(0)
    left, phase, cycle = demonstrator.wok_motion(rng, 4, 0.02)
    demo = demonstrator.Demo(left, demonstrator.follower(left, phase, 0.02, None, noise=False), phase, cycle)
    local, roll = _in_wok_frame(demo)
    on_bowl = local[:, 2] - np.array([blade_resting_height(x, y, _blade(demo, t))
                                      for t, (x, y) in enumerate(local[:, :2])])
    b, c, d = ((phase == PHASES.index(p)) & (cycle >= 2) for p in "bcd")
    assert np.median(on_bowl[b]) < 0.0 and np.median(on_bowl[d]) < 0.003  # pressed on the bowl (press 6 mm, arm lag)
    assert on_bowl[c].max() > 0.01 and roll[c].max() > 0.05               # lifted off, tip rolled up (flip 0.15, arm lag)
    assert abs(np.median(roll[b])) < 0.05
    for k in range(2, 5):
        tilt, pull = ((phase == PHASES.index(p)) & (cycle == k) for p in "cd")
        assert local[tilt, 0][-1] - local[tilt, 0][0] > 0.01              # carried forward over the pile
        assert local[pull, 0].max() - local[pull, 0][-1] > 0.005          # drawn back toward the centre,
        assert local[pull, 0].max() - local[pull, 0][0] < 0.01            # not pushed into the front wall


def _blade(demo, t):
    from scipy.spatial.transform import Rotation

    return Rotation.from_euler("xyz", demo.left[t, 3:]).inv() * Rotation.from_euler("xyz", demo.right[t, 3:])


def test_validate_actions_names_the_row():
    good = demonstrator.sample_demo(0, n_cycles=1).actions
    with pytest.raises(ValueError, match="row 7 contains NaN"):
        bad = good.copy()
        bad[7, 3] = np.nan
        validate_actions(bad, "x")
    with pytest.raises(ValueError, match=r"expected \(T, 12\)"):
        validate_actions(good[:, :11], "x")
    with pytest.raises(ValueError, match=r"row 4: right tool pose \(spatula\) .* unreachable"):
        far = good.copy()
        far[4, 6] = 1.5
        validate_actions(far, "x")


def test_hand_import_maps_resamples_and_labels(tmp_path):
    demo = demonstrator.sample_demo(4, n_cycles=3)
    importers.export_hands_csv(tmp_path / "hands.csv", demo.left, demo.right, quaternions=False)
    spec = importers.hands_to_episode(tmp_path / "hands.csv", importers.HandMapping(scale=1.0), "rice", 0)
    n = min(len(spec.actions), len(demo.left))
    centred = lambda x: x - x.mean(0)  # noqa: E731
    np.testing.assert_allclose(centred(spec.actions[:n, :3]), centred(demo.left[:n, :3]), atol=2e-3)
    assert spec.cycle.max() == 3 and set(np.unique(spec.phase)) == {0, 1, 2, 3}


@pytest.mark.parametrize("defect, message", [
    ("missing", "missing columns: left_z"),
    ("nan", "data row 5 contains NaN"),
    ("time", "timestamps not strictly increasing at data row 9"),
    ("fields", "line 4 has 14 comma-separated fields, the header has 15"),
])
def test_hand_import_bad_input_names_file_and_row(tmp_path, defect, message):
    demo = demonstrator.sample_demo(0, n_cycles=1)
    path = tmp_path / "hands.csv"
    importers.export_hands_csv(path, demo.left, demo.right)
    rows = list(csv.reader(open(path)))
    if defect == "missing":
        col = rows[0].index("LeftHand_z")
        rows = [r[:col] + r[col + 1:] for r in rows]
    elif defect == "nan":
        rows[6][2] = "nan"
    elif defect == "time":
        rows[10][0] = rows[9][0]
    else:
        rows[3] = rows[3][:-1]
    with open(path, "w", newline="") as f:
        csv.writer(f).writerows(rows)
    with pytest.raises(ValueError, match=message) as err:
        importers.hands_to_episode(path, importers.HandMapping(), "rice", 0)
    assert str(path) in str(err.value)


def exported_text(tmp_path, **kw) -> str:
    """A two-hand CSV as export_hands_csv writes it (100 Hz, quaternions), as text."""
    demo = demonstrator.sample_demo(0, n_cycles=1)
    importers.export_hands_csv(tmp_path / "export.csv", demo.left, demo.right, **kw)
    return (tmp_path / "export.csv").read_text()


@pytest.mark.parametrize("variant", ["bom", "blank_lines", "semicolon", "tab"])
def test_hand_import_reads_what_real_exports_write(tmp_path, variant):
    text = exported_text(tmp_path)
    reference = importers.read_hands(tmp_path / "export.csv")
    if variant == "bom":
        data = ("\ufeff" + text).encode("utf-8")
    elif variant == "blank_lines":
        data = (text + "\n\n  \n").encode()
    else:
        data = text.replace(",", ";" if variant == "semicolon" else "\t").encode()
    path = tmp_path / f"{variant}.csv"
    path.write_bytes(data)
    t, hands = importers.read_hands(path)
    np.testing.assert_array_equal(t, reference[0])
    np.testing.assert_array_equal(hands["left"][0], reference[1]["left"][0])


@pytest.mark.parametrize("variant, message", [
    ("mixed_header", "the header mixes delimiters \\(comma, semicolon\\)"),
    ("mixed_line", "line 3 has 1 comma-separated fields, the header has 15 \\(it contains a semicolon"),
    ("decimal_comma", r"line 2, column 't': .* is not a number \(a decimal comma"),
    ("milliseconds", "timestamps span .* s at 0.1 Hz: they look like milliseconds; pass --time-unit ms"),
    ("too_slow", "at 3.33 Hz; a recording lasts 1-600 s, sampled at 10-5000 Hz"),
])
def test_hand_import_refuses_misread_exports_with_the_reason_and_the_fix(tmp_path, variant, message):
    lines = exported_text(tmp_path).splitlines()
    if variant == "mixed_header":
        lines[0] = lines[0].replace(",", ";", 3)
    elif variant == "mixed_line":
        lines[2] = lines[2].replace(",", ";")
    elif variant == "decimal_comma":
        lines = [line.replace(",", ";") for line in lines]
        lines[1] = lines[1].replace(".", ",", 1)
    else:
        factor = 1000.0 if variant == "milliseconds" else 30.0  # too slow: a 100 Hz recording read as 3.3 Hz
        rows = [line.split(",") for line in lines]
        lines = [lines[0]] + [",".join([repr(float(r[0]) * factor)] + r[1:]) for r in rows[1:]]
    path = tmp_path / "bad.csv"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=message) as err:
        importers.read_hands(path)
    assert str(path) in str(err.value)


def test_hand_import_takes_milliseconds_when_told(tmp_path):
    lines = exported_text(tmp_path).splitlines()
    rows = [line.split(",") for line in lines]
    (tmp_path / "ms.csv").write_text("\n".join([lines[0]] + [",".join([repr(float(r[0]) * 1000)] + r[1:])
                                                              for r in rows[1:]]) + "\n")
    t, _ = importers.read_hands(tmp_path / "ms.csv", time_unit="ms")
    np.testing.assert_allclose(t, importers.read_hands(tmp_path / "export.csv")[0], atol=1e-12)


@pytest.fixture(scope="module")
def cook():
    """A demonstration, and the MVN recording of a cook performing it (stirfry_datasets.mvnx.recording_of_tools)."""
    demo = demonstrator.sample_demo(4, n_cycles=3)
    return demo, mvnx.recording_of_tools(demo.left, demo.right, 0.02)


MVNX_FIELDS = ("segments", "frame_rate", "subject", "recording_date", "recording_date_ms", "configuration",
               "user_scenario", "comment", "mvn_version", "mvn_build", "version")


def test_mvnx_round_trips_every_field_and_skips_calibration_frames_points_and_other_modalities(cook, tmp_path):
    _, recording = cook
    mvnx.write_mvnx(tmp_path / "take.mvnx", recording)
    text = (tmp_path / "take.mvnx").read_text()
    assert all(f'type="{kind}"' in text for kind in ("identity", "tpose", "tpose-isb")) and "<pos_b>" in text
    assert "<velocity>" in text and "<sensors>" in text and "<joints>" in text
    back = mvnx.read_mvnx(tmp_path / "take.mvnx")
    for name in MVNX_FIELDS:
        assert getattr(back, name) == getattr(recording, name), name
    for name in ("frame_index", "time_ms", "positions", "orientations"):  # bit for bit: not one calibration frame
        np.testing.assert_array_equal(getattr(back, name), getattr(recording, name), err_msg=name)


@pytest.mark.parametrize("wok_hand, grips", [("left", None), ("right", None), ("left", dict(wok=(0.25, 0.05, 0.03)))])
def test_mvnx_import_gives_the_demonstrations_tool_poses(tmp_path, wok_hand, grips):
    from scipy.spatial.transform import Rotation

    demo = demonstrator.sample_demo(4, n_cycles=3)
    recording = mvnx.recording_of_tools(demo.left, demo.right, 0.02, wok_hand=wok_hand, grips=grips)
    mvnx.write_mvnx(tmp_path / "take.mvnx", recording)
    spec = mvnx.mvnx_to_episode(tmp_path / "take.mvnx", importers.HandMapping(scale=1.0, rotation_rpy=None), "rice", 0,
                                "StirFry-v1", wok_hand=wok_hand, grips=grips)
    n = min(len(spec.actions), len(demo.left))
    centred = lambda x: x - x.mean(0)  # noqa: E731
    for k, poses in ((0, demo.left), (6, demo.right)):  # the world alignment fitted from the pelvis undoes the heading
        np.testing.assert_allclose(centred(spec.actions[:n, k:k + 3]), centred(poses[:n, :3]), atol=2e-3)
        imported, shown = (Rotation.from_euler("xyz", a[:n, 3:6]) for a in (spec.actions[:, k:k + 6], poses))
        turn = (imported * imported[0].inv()).inv() * (shown * shown[0].inv())
        assert turn.magnitude().max() < 0.01  # rad, relative to the first frame (resampled 60 -> 50 Hz)
    assert spec.cycle.max() == 3 and set(np.unique(spec.phase)) == {0, 1, 2, 3}
    assert spec.source == "mvnx:take.mvnx:cook 1"


def _mvnx_defect(recording, defect):
    """A copy of `recording` (or of its file's text, for defects of the text) with one defect."""
    import copy

    broken = copy.deepcopy(recording)
    if defect == "hand":
        broken.segments = tuple("LeftPalm" if s == "LeftHand" else s for s in broken.segments)
    elif defect == "dropped":
        keep = np.ones(len(broken.frame_index), bool)
        keep[40] = False
        for name in ("frame_index", "time_ms", "positions", "orientations"):
            setattr(broken, name, getattr(broken, name)[keep])
    elif defect == "repeated":
        for name in ("frame_index", "time_ms", "positions", "orientations"):
            values = getattr(broken, name)
            setattr(broken, name, np.concatenate([values[:31], values[30:]]))
    elif defect == "short":
        for name in ("frame_index", "time_ms", "positions", "orientations"):
            setattr(broken, name, getattr(broken, name)[:30])
    return broken


@pytest.mark.parametrize("defect, message", [
    ("hand", "no LeftHand segment (the file has Pelvis, L5"),
    ("position", "frame 120 (time 0 ms) has no <position>: export the segments' orientation and position"),
    ("orientation", "frame 120 (time 0 ms) has no <orientation>"),
    ("version", "MVNX version 3; this importer reads version 4"),
    ("dropped", "frames dropped after frame 159 (time 650 ms): the next is 161"),
    ("repeated", "frame 150 (time 500 ms) repeats or goes back from frame 150"),
    ("short", "the recording lasts 0.48 s (30 frames at 60 Hz)"),
    ("xml", "not readable as MVNX (XML error"),
])
def test_mvnx_import_bad_input_names_the_file_and_writes_nothing(cook, tmp_path, defect, message):
    _, recording = cook
    path = tmp_path / "take.mvnx"
    mvnx.write_mvnx(path, _mvnx_defect(recording, defect))
    text = path.read_text()
    first_normal = text.index('type="normal"')
    if defect in ("position", "orientation"):  # from the first normal frame, not from a calibration frame
        start = text.index(f"<{defect}>", first_normal)
        text = text[:start] + text[text.index(f"</{defect}>", start) + len(f"</{defect}>"):]
    elif defect == "version":
        text = text.replace('<mvnx version="4"', '<mvnx version="3"')
    elif defect == "xml":
        text = text[:len(text) // 2]
    path.write_text(text)
    with pytest.raises(ValueError) as error:
        mvnx.mvnx_to_episode(path, importers.HandMapping(), "rice", 0, "StirFry-v1")
    assert str(error.value).startswith(str(path)) and message in str(error.value), str(error.value)
    assert main(["import", "mvnx", str(path), "--root", str(tmp_path / "ds")]) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["take.mvnx"]


def test_npy_import_of_a_non_numeric_array_names_the_file(tmp_path):
    np.save(tmp_path / "objects.npy", np.array([[None] * 13] * 4, dtype=object), allow_pickle=True)
    with pytest.raises(ValueError, match="objects.npy: not a numeric .npy array"):
        importers.read_hands(tmp_path / "objects.npy")


def test_npy_import_rejects_wrong_shape(tmp_path):
    np.save(tmp_path / "h.npy", np.zeros((10, 7)))
    with pytest.raises(ValueError, match=r"expected shape \(T, 13\)"):
        importers.read_hands(tmp_path / "h.npy")


def test_readers_say_locally_that_a_folder_is_not_a_dataset(tmp_path, capsys):
    (tmp_path / "notes").mkdir()
    for folder, message in ((tmp_path / "notes", "not a LeRobot dataset (no meta/info.json)"),
                            (tmp_path / "typo", "no such folder")):
        assert main(["info", str(folder)]) == 2
        err = capsys.readouterr().err
        assert message in err and str(folder) in err and "Traceback" not in err
        with pytest.raises(FileNotFoundError, match=re.escape(message)):
            read_episodes(folder)


def test_stale_staging_folders_of_a_root_are_removed_and_live_ones_kept(tmp_path):
    import subprocess

    root = tmp_path / "stirfry"
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    folders = {}
    for name, owner in (("killed", dead.stdout.strip()), ("writing", str(os.getpid())), ("unowned", None)):
        folders[name] = tmp_path / f".stirfry.{name}"
        (folders[name] / "dataset").mkdir(parents=True)
        if owner is not None:
            (folders[name] / "owner.pid").write_text(owner)
    other = tmp_path / ".other.killed"  # another root's staging is not this root's to remove
    other.mkdir()
    (other / "owner.pid").write_text(dead.stdout.strip())
    os.utime(folders["unowned"], (0, 0))  # older than a minute
    removed = remove_stale_staging(root)
    assert sorted(p.name for p in removed) == [".stirfry.killed", ".stirfry.unowned"]
    assert folders["writing"].exists() and other.exists() and not folders["killed"].exists()


@pytest.mark.sim
@pytest.mark.parametrize("signame", ["SIGTERM", "SIGINT"])
def test_an_interrupted_write_leaves_no_staging_folder(tmp_path, signame):
    import signal
    import time

    # a shell's background job starts with SIGINT ignored; a user's Ctrl-C raises KeyboardInterrupt
    script = ("import signal; signal.signal(signal.SIGINT, signal.default_int_handler)\n"
              "from stirfry_datasets import demonstrator\n"
              "from stirfry_datasets.record import EpisodeSpec, write_dataset\n"
              "d = demonstrator.sample_demo(0, n_cycles=8)\n"
              f"write_dataset({str(tmp_path / 'ds')!r}, 'local/x', [EpisodeSpec(d.actions, d.phase, d.cycle)] * 3, "
              "image_size=32, num_particles=40)\n")
    proc = subprocess.Popen([sys.executable, "-c", script], stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while not list(tmp_path.glob(".ds.*/dataset")) and time.time() < deadline:
        time.sleep(0.2)
    assert list(tmp_path.glob(".ds.*")), "the write never started"
    time.sleep(1.0)
    proc.send_signal(getattr(signal, signame))
    code = proc.wait(timeout=60)
    assert code != 0 and (signame != "SIGTERM" or code == 128 + signal.SIGTERM), proc.stderr.read()
    assert not list(tmp_path.glob(".ds.*")) and not (tmp_path / "ds").exists()


@pytest.mark.sim
def test_import_mvnx_writes_the_dataset_import_hands_writes(tmp_path):
    demo = demonstrator.sample_demo(2, n_cycles=1)
    mvnx.write_mvnx(tmp_path / "take.mvnx", mvnx.recording_of_tools(demo.left, demo.right, 0.02, wok_hand="right"))
    importers.export_hands_csv(tmp_path / "hands.csv", demo.left, demo.right)
    small = ["--particles", "40", "--image-size", "32", "--scale", "1"]
    assert main(["import", "mvnx", str(tmp_path / "take.mvnx"), "--wok-hand", "right", "--root", str(tmp_path / "m"), *small]) == 0
    assert main(["import", "hands", str(tmp_path / "hands.csv"), "--root", str(tmp_path / "h"), *small]) == 0
    (m,), (h,) = (read_episodes(tmp_path / d, ("action", "phase", "cycle")).values() for d in ("m", "h"))
    n = min(len(m["action"]), len(h["action"]))
    positions = [0, 1, 2, 6, 7, 8]  # the hand CSV template turns orientations by its IMU heading, not positions
    np.testing.assert_allclose(m["action"][:n, positions], h["action"][:n, positions], atol=5e-3)  # from 60 / 100 Hz
    assert np.mean(m["phase"][:n] == h["phase"][:n]) > 0.95
    record = read_splits(tmp_path / "m")["episodes"][0]
    assert record["source"] == "mvnx:take.mvnx:cook 1"
    assert record["mvnx"]["subject"] == "cook 1" and record["mvnx"]["frame_rate"] == 60.0
    assert record["mvnx"]["configuration"] == "FullBody" and record["mvnx"]["wok_hand"] == "right"
    assert record["mvnx"]["world_rotation_rpy"][2] == pytest.approx(-0.7)  # the recording's heading, fitted


GENERATE = ["generate", "--demos", "2", "--cycles", "1", "--splits", "none", "--particles", "40", "--image-size", "32"]


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    """A small dataset written in one uninterrupted run of GENERATE."""
    root = tmp_path_factory.mktemp("whole") / "whole"
    assert main(GENERATE + ["--root", str(root)]) == 0
    return root


def assert_same_dataset(whole: Path, other: Path) -> None:
    """The same files with the same bytes; stats.json the same data (LeRobot orders its keys by a set's order)."""
    files = sorted(p.relative_to(whole) for p in whole.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(other) for p in other.rglob("*") if p.is_file())
    for name in files:
        same = (json.loads((whole / name).read_text()) == json.loads((other / name).read_text())
                if name.name == "stats.json" else (whole / name).read_bytes() == (other / name).read_bytes())
        assert same, name


@pytest.mark.sim
def test_two_shards_merged_are_the_unsharded_dataset_frame_for_frame(generated, tmp_path):
    import av

    for k in (1, 0):
        assert main(GENERATE + ["--root", str(tmp_path / f"shard{k}"), "--shard", f"{k}/2"]) == 0
    assert main(["merge", str(tmp_path / "shard1"), "--root", str(tmp_path / "merged")]) == 2  # shard 0 missing
    # a shard whose copies keep the press (made.blade_height) does not merge with one whose copies scale it
    assert main(GENERATE + ["--root", str(tmp_path / "kept0"), "--shard", "0/2", "--blade-height", "kept"]) == 0
    assert [read_splits(tmp_path / d)["made"]["blade_height"] for d in ("kept0", "shard0")] == ["kept", "scaled"]
    assert main(["merge", str(tmp_path / "shard1"), str(tmp_path / "kept0"), "--root", str(tmp_path / "merged")]) == 2
    assert not (tmp_path / "merged").exists()
    assert main(["merge", str(tmp_path / "shard1"), str(tmp_path / "shard0"), "--root", str(tmp_path / "merged")]) == 0
    merged = tmp_path / "merged"
    whole_columns, merged_columns = (read_episodes(d, ("action", "observation.state", "observation.environment_state",
                                                       "phase", "cycle", "timestamp", "index")) for d in (generated, merged))
    assert whole_columns.keys() == merged_columns.keys()
    for e in whole_columns:
        for column, values in whole_columns[e].items():
            np.testing.assert_array_equal(merged_columns[e][column], values, err_msg=f"episode {e}: {column}")

    def frames(root):
        out = []
        for video in sorted(root.glob("videos/*/*/*.mp4")):
            with av.open(str(video)) as container:
                out += [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]
        return np.stack(out)

    np.testing.assert_array_equal(frames(merged), frames(generated))
    whole_meta, merged_meta = (read_splits(d) for d in (generated, merged))
    assert merged_meta["episodes"] == whole_meta["episodes"] and merged_meta["splits"] == whole_meta["splits"]
    assert main(["check", str(merged)]) == 0


@pytest.mark.sim
def test_a_killed_generate_resumes_to_the_dataset_of_an_uninterrupted_write(generated, tmp_path):
    import signal
    import time

    generate = GENERATE
    command = [str(BIN / "stirfry-data"), *generate, "--root", str(tmp_path / "ds")]
    proc = subprocess.Popen(command, stderr=subprocess.PIPE, text=True, start_new_session=True)
    deadline = time.time() + 300
    while not list(tmp_path.glob("ds.partial/*.npz")) and proc.poll() is None and time.time() < deadline:
        time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGKILL)  # no cleanup at all: the first episode is kept, the second under way
    proc.wait(60)
    assert len(list(tmp_path.glob("ds.partial/*.npz"))) == 1 and not (tmp_path / "ds").exists()
    assert main(generate + ["--root", str(tmp_path / "ds")]) == 2  # refused without --resume: nothing dropped
    assert main(generate + ["--root", str(tmp_path / "ds"), "--resume"]) == 0
    assert not (tmp_path / "ds.partial").exists() and not list(tmp_path.glob(".ds.*"))
    assert_same_dataset(generated, tmp_path / "ds")


# ---------------------------------------------------------------- simulator + LeRobot
@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory):
    """One demonstrator demo (2 cycles) at scales 1.0 and 0.85, with the frames that were written: simulated in
    two worker processes, and compared below with the frames of this process."""
    root = tmp_path_factory.mktemp("ds") / "stirfry"
    demo = demonstrator.sample_demo(0, n_cycles=2)
    specs = [EpisodeSpec(demonstrator.scale_demo(demo, s).actions, demo.phase, demo.cycle, env_seed=i, scale=s,
                         split=split, content=content)
             for i, (s, split, content) in enumerate([(1.0, "train", "rice"), (0.85, "test", "sauce")])]
    written = [list(execute(s, 64, 10, 80)) for s in specs]
    write_dataset(root, "local/stirfry", specs, image_size=64, num_particles=80, workers=2)
    return root, specs, written


@pytest.mark.sim
def test_dataset_reads_back_with_stock_lerobot(small_dataset):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root, specs, written = small_dataset
    ds = LeRobotDataset("local/stirfry", root=root)
    assert ds.meta.total_episodes == 2 and len(ds) == sum(len(w) for w in written)
    assert ds.meta.robot_type == "bimanual_panda_wok_spatula" and ds.meta.fps == 50
    assert {"observation.state", "action", "observation.environment_state"} <= set(ds.meta.stats)
    offset = 0
    for ep, frames in enumerate(written):
        for t in (0, len(frames) // 2, len(frames) - 1):
            item = ds[offset + t]
            for key in ("observation.state", "action", "observation.environment_state", "joints.position"):
                np.testing.assert_array_equal(item[key].numpy(), frames[t][key])
            assert item["phase"].item() == frames[t]["phase"][0] and item["task"] == frames[t]["task"]
            image = item["observation.images.top"].permute(1, 2, 0).numpy() * 255
            assert np.abs(image - frames[t]["observation.images.top"]).mean() < 6  # video compression
        offset += len(frames)
    meta = read_splits(root)
    assert meta["splits"] == {"train": [0], "val": [], "test": [1]}
    assert meta["episodes"][1]["scale"] == 0.85 and meta["episodes"][1]["content"] == "sauce"
    assert "## How it was made" in (root / "README.md").read_text()
    assert PHASES == ("a", "b", "c", "d")


@pytest.mark.sim
def test_lerobot_dataset_viz_saves_a_recording(small_dataset, tmp_path):
    root, *_ = small_dataset
    out = subprocess.run([BIN / "lerobot-dataset-viz", "--repo-id", "local/stirfry", "--root", root,
                          "--episode-index", "0", "--save", "1", "--output-dir", tmp_path, "--num-workers", "0"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert (tmp_path / "local_stirfry_episode_0.rrd").stat().st_size > 10_000


DATA = "data/chunk-000/file-000.parquet"
VIDEO = "videos/observation.images.top/chunk-000/file-000.mp4"


@pytest.mark.sim
@pytest.mark.parametrize("defect, damaged_file, problem", [
    ("truncated parquet", DATA, "cannot be read (ArrowInvalid"),
    ("missing parquet", DATA, "missing"),
    ("truncated video", VIDEO, "cannot be decoded"),
    ("missing video", VIDEO, "missing"),
    ("mismatched episodes", "meta/stirfry_episodes.json", "does not match meta/info.json and the episode index: lacks episodes 1"),
])
def test_a_damaged_dataset_is_named_by_check_and_by_every_reader(small_dataset, tmp_path, capsys, defect, damaged_file,
                                                                 problem):
    import shutil

    from stirfry_policy.structured_transformer.leader_data import demonstration_targets

    root = tmp_path / "copy"
    shutil.copytree(small_dataset[0], root)
    assert main(["check", str(root)]) == 0 and "healthy: 2 episodes" in capsys.readouterr().out
    target = root / damaged_file
    if defect.startswith("truncated"):
        target.write_bytes(target.read_bytes()[: target.stat().st_size // 2])
    elif defect.startswith("missing"):
        target.unlink()
    else:
        splits = json.loads(target.read_text())
        target.write_text(json.dumps(dict(splits, episodes=splits["episodes"][:1])))
    assert main(["check", str(root)]) == 1
    report = capsys.readouterr().out
    held = " (episodes 1)" if defect == "mismatched episodes" else " (episodes 0-1)"
    assert f"{target}{held}: {problem}" in report, report
    fix = f"run `stirfry-data check {root}`"
    readers = {"parquet": lambda: read_episodes(root), "video": lambda: demonstration_targets(root, "local/stirfry"),
               "episodes": lambda: read_splits(root)}
    # a reader names the file it could not read; a missing data file, the episodes that are not there
    named = re.escape(str(root if defect == "missing parquet" else target))
    with pytest.raises(ValueError, match=named + ".*" + re.escape(fix)):
        readers[defect.split()[-1]]()
    if not defect.endswith("video"):  # augment reads the splits and the data before it simulates
        assert main(["augment", "--source", str(root), "--root", str(tmp_path / "aug")]) == 2
        assert fix in capsys.readouterr().err


@pytest.mark.sim
def test_existing_root_is_refused_and_a_failed_write_leaves_nothing(small_dataset, tmp_path):
    root, specs, _ = small_dataset
    before = sorted(p.name for p in root.parent.iterdir())
    assert main(["generate", "--root", str(root), "--cycles", "1", "--splits", "none"]) == 2
    bad = EpisodeSpec(specs[0].actions.copy(), specs[0].phase, specs[0].cycle)
    bad.actions[3, 0] = np.nan
    with pytest.raises(ValueError):
        write_dataset(root, "local/stirfry", [specs[0], bad], overwrite=True, image_size=64, num_particles=40)
    assert sorted(p.name for p in root.parent.iterdir()) == before  # no staging folder left, old one intact
    assert read_splits(root)["splits"]["test"] == [1]


@pytest.mark.sim
def test_maniskill_record_episode_import_reexecutes_exactly(tmp_path):
    import gymnasium as gym
    from mani_skill.utils.wrappers.record import RecordEpisode

    env = gym.make("StirFry-v1", obs_mode="state", render_backend="cpu", num_particles=40, content="vegetables")
    env = RecordEpisode(env, output_dir=str(tmp_path), save_video=False, trajectory_name="traj", save_on_reset=False)
    env.reset(seed=11)
    actions = demonstrator.sample_demo(2, n_cycles=1).actions[:40]
    for a in actions:
        env.step(a)
    env.flush_trajectory()
    env.close()
    specs, kwargs = importers.maniskill_episodes(tmp_path / "traj.h5")
    assert len(specs) == 1 and kwargs["num_particles"] == 40
    np.testing.assert_allclose(specs[0].actions, actions, atol=1e-6)
    assert specs[0].env_seed == 11 and specs[0].content == "vegetables"
    meta = json.loads((tmp_path / "traj.json").read_text())
    meta["env_info"]["env_id"] = "PickCube-v1"
    (tmp_path / "traj.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="env_id is 'PickCube-v1', not the --task StirFry-v1"):
        importers.maniskill_episodes(tmp_path / "traj.h5")
    meta["env_info"]["env_id"] = "stirfry_tasks:StirFry-v1"
    (tmp_path / "traj.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="not the --task WokServe-v1: pass --task StirFry-v1"):
        importers.maniskill_episodes(tmp_path / "traj.h5", task="WokServe-v1")


@pytest.mark.sim
def test_augment_reexecutes_scaled_copies_of_the_scale_one_episodes(small_dataset, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root, specs, _ = small_dataset
    out = tmp_path / "aug"
    assert main(["augment", "--source", str(root), "--root", str(out), "--scales", "train:1.2,val:0.65",
                 "--image-size", "64", "--particles", "40"]) == 0
    meta = read_splits(out)
    assert meta["splits"] == {"train": [0], "val": [1], "test": []}
    assert [e["scale"] for e in meta["episodes"]] == [1.2, 0.65]
    ds = LeRobotDataset("local/stirfry", root=out)
    first = np.stack([ds[i]["action"].numpy() for i in range(meta["episodes"][0]["frames"])])
    base = specs[0].actions
    np.testing.assert_allclose(first - first.mean(0), 1.2 * (base - base.mean(0)), atol=1e-5)
    with pytest.raises(SystemExit):  # argparse: "unknown split(s) ['dev']"
        main(["augment", "--source", str(root), "--root", str(tmp_path / "x"), "--scales", "dev:1"])


def test_push_builds_the_hub_card_offline_and_says_what_to_do_without_a_token(small_dataset, tmp_path):
    from stirfry_datasets.share import CITATION, LICENSE, TAGS, hub_card, load_for_push

    root, specs, _ = small_dataset
    card = hub_card(load_for_push(root, "someone/stirfry-test"))  # LeRobot's own load checks the folder
    assert card.data.license == LICENSE and set(TAGS) | {"LeRobot"} <= set(card.data.tags)
    assert "robotics" in card.data.task_categories
    assert "| 1 | test | 0.85 | sauce |" in card.text and CITATION.splitlines()[1] in card.text
    with pytest.raises(ValueError, match="use USER/NAME"):
        load_for_push(root, "no-owner")
    env = {k: v for k, v in os.environ.items() if not k.startswith("HF_")}
    env.update(HF_ENDPOINT="http://127.0.0.1:9", HF_HOME=str(tmp_path / "hf"))  # a closed port, no token
    out = subprocess.run([str(Path(sys.executable).parent / "stirfry-data"), "push", str(root), "--repo-id",
                          "someone/stirfry-test"], capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 2, out.stdout + out.stderr
    assert "could not push" in out.stderr and "hf auth login" in out.stderr and "Traceback" not in out.stderr


@pytest.mark.sim
def test_generate_draws_a_portion_per_demonstration_and_refuses_one_the_wok_cannot_hold(tmp_path, capsys):
    from stirfry_tasks.portions import portion_particles, wok_capacity_grains

    root = tmp_path / "portions"
    assert main(["generate", "--demos", "2", "--cycles", "1", "--splits", "none", "--image-size", "32",
                 "--content", "rice,vegetables", "--portion", "40", "80", "--root", str(root)]) == 0
    episodes = read_splits(root)["episodes"]
    assert [e["content"] for e in episodes] == ["rice", "vegetables"]
    for e in episodes:
        assert 40 <= e["portion_grains"] <= 80 and e["particles"] == portion_particles(e["content"], e["portion_grains"])
    assert episodes[0]["portion_grains"] != episodes[1]["portion_grains"]
    counts = sorted(e["particles"] for e in episodes)
    assert f"{counts[0]}-{counts[-1]} (each episode's count" in (root / "README.md").read_text()  # the card says so
    capsys.readouterr()
    full = wok_capacity_grains()
    assert main(["generate", "--portion", "100", str(full + 1), "--root", str(tmp_path / "too_full")]) == 2
    assert f"within 1..{full} rice grains' volume" in capsys.readouterr().err and not (tmp_path / "too_full").exists()


def test_an_episode_runs_with_its_own_portion(monkeypatch):
    from stirfry_datasets import record

    made = []

    class Made(Exception):
        pass

    class Rollout:  # records the portion it is made with, and stops there
        def __init__(self, **kwargs):
            made.append(kwargs["num_particles"])
            raise Made

    monkeypatch.setattr(record, "TaskRollout", Rollout)
    actions = np.zeros((3, 12))
    for spec, expected in ((record.EpisodeSpec(actions, np.zeros(3, int), np.zeros(3, int)), 200),
                           (record.EpisodeSpec(actions, np.zeros(3, int), np.zeros(3, int), particles=77), 77)):
        with pytest.raises(Made):
            next(record.execute(spec, 32, 10, 200))
    assert made == [200, 77]
