"""The data check (dipe.data.check, `dipe check`, and the check `dipe train` runs first): findings on videos
made here whose answers are known, and on the real KITTI odometry frames."""

from __future__ import annotations

import json

import numpy as np
import pytest
from test_video_fixtures import brighter, moving_frames, static_frames, write_video

from dipe.cli import main
from dipe.data.check import check_data, horizontal_fov
from dipe.data.measure import STATIC_MOTION, measure_frames


def test_measures_by_hand():
    a = np.full((8, 8), 100, np.uint8)
    b = a.copy()
    b[:, :4] = 120  # half the image changes by 20 grey levels: mean +10, and 10 after removing the means
    m = measure_frames([a, a, b, brighter(b, 30)])
    np.testing.assert_allclose(m.brightness, [100, 100, 110, 140])
    np.testing.assert_allclose(m.motion, [0, 10, 0])  # an exposure change alone is no motion
    np.testing.assert_allclose(m.exposure, [0, 10, 30])
    np.testing.assert_allclose(m.difference, [0, 10, 30])


def test_static_video_says_the_camera_does_not_move(tmp_path, capsys):
    clip = write_video(tmp_path / "still.mp4", static_frames(20))
    report = check_data(clip, options={"fov": 70})
    s = report.sequences[0]
    assert s.static_share == 1.0 and s.usable_samples == 0 and s.motion_median < STATIC_MOTION
    assert report.verdict == "unusable" and not report.ok
    assert any("the camera does not move" in f.message and f.level == "error" for f in s.findings)
    assert main(["check", str(clip), "--out", str(tmp_path / "r")]) == 1
    out = capsys.readouterr().out
    assert "the camera does not move" in out and "Unusable" in out
    for name in ("check.md", "check.json", "motion.png"):
        assert (tmp_path / "r" / name).stat().st_size > 0
    assert json.loads((tmp_path / "r" / "check.json").read_text())["verdict"] == "unusable"


def test_moving_video_is_ok(tmp_path, capsys):
    clip = write_video(tmp_path / "pan.mp4", moving_frames(20, shift=3))
    report = check_data(clip, options={"fov": 70})
    s = report.sequences[0]
    assert s.static_share == 0.0 and s.duplicates == 0 and s.exposure_jumps == 0
    assert s.motion_median > 5 * STATIC_MOTION
    assert s.fov_deg == pytest.approx(70.0) and s.intrinsics_source == "assumed from fov"
    assert s.frames == 20 and s.fps == pytest.approx(10.0) and (s.width, s.height) == (96, 64)
    assert s.samples == 15  # 20 frames: the last 2 validate, 1 gap, train frames 0..16 -> targets 1..15
    assert report.ok
    assert main(["check", str(clip), "--data.options.fov", "70", "--out", str(tmp_path / "r")]) == 0


def test_unknown_intrinsics_is_a_warning_naming_fov(tmp_path):
    clip = write_video(tmp_path / "pan.mp4", moving_frames(12, shift=3))
    s = check_data(clip).sequences[0]
    assert s.intrinsics is None and any("data.options.fov" in f.message for f in s.findings)


def test_implausible_intrinsics(tmp_path):
    clip = write_video(tmp_path / "pan.mp4", moving_frames(12, shift=3))
    s = check_data(clip, options={"intrinsics": [5000.0, 5000.0, 47.5, 31.5]}).sequences[0]
    assert s.fov_deg == pytest.approx(horizontal_fov(5000.0, 96)) and s.fov_deg < 2
    assert any("field of view of 1.1 degrees" in f.message for f in s.findings)


def test_duplicated_frames(tmp_path):
    frames = [f for f in moving_frames(10, shift=3) for _ in range(2)]  # every frame twice
    s = check_data(write_video(tmp_path / "dup.mp4", frames), options={"fov": 70}).sequences[0]
    assert s.duplicates == 10 and s.static_share == pytest.approx(10 / 19)
    assert any("10 duplicated frames" in f.message for f in s.findings)


def test_exposure_jump(tmp_path):
    frames = moving_frames(16, shift=2)
    frames = frames[:8] + [brighter(f, 40) for f in frames[8:]]  # the exposure steps up once, by 40
    s = check_data(write_video(tmp_path / "exp.mp4", frames), options={"fov": 70}).sequences[0]
    assert s.exposure_jumps == 1 and 30 < s.max_exposure_change <= 41
    assert s.static_share == 0.0  # not mistaken for motion either way
    assert any("1 brightness jumps" in f.message for f in s.findings)


def test_min_motion_and_stride_in_the_report(tmp_path):
    frames = static_frames(10) + moving_frames(10, shift=3)
    clip = write_video(tmp_path / "half.mp4", frames)
    report = check_data(clip, options={"fov": 70, "min_motion": 2.5, "val_fraction": 0.0})
    s = report.sequences[0]
    assert s.samples == 18 and s.usable_samples == 9 and s.threshold == 2.5
    assert check_data(clip, options={"fov": 70, "stride": 2}).sequences[0].frames == 10


def test_train_refuses_a_static_video(tmp_path):
    from test_train_fixtures import tiny_overrides

    from dipe.config import load_config
    from dipe.training import train

    clip = write_video(tmp_path / "still.mp4", static_frames(40))
    config = load_config(None, tiny_overrides(clip, tmp_path / "run", **{"data.options": {"fov": 70}}))
    with pytest.raises(ValueError, match=r"still.mp4: no usable training samples: the camera does not move"):
        train(config)
    assert not (tmp_path / "run" / "checkpoints").exists()


def test_frame_folder_and_kitti_odometry_sample(shared, capsys, tmp_path):
    seq = shared("kitti_odom_sample", "sequences", "07")
    report = check_data(seq)  # image_0/ and the sequence's calib.txt
    s = report.sequences[0]
    assert s.frames == 160 and (s.width, s.height) == (1226, 370)
    assert s.static_share < 0.1 and s.motion_median > 5
    assert s.fov_deg == pytest.approx(horizontal_fov(707.0912, 1226), abs=0.01)
    assert report.ok
    assert main(["check", str(seq), "--out", str(tmp_path / "r")]) == 0


def test_any_dataset_is_checked_from_its_samples(tmp_path):
    """check_samples works on any dataset's samples (KITTI, Cityscapes, synth); here a folder of frames
    sliding by 2 pixels, measured between each target and its neighbours as the video path does."""
    from test_train_fixtures import make_tiny_dataset

    from dipe.data.check import check_dataset, check_samples
    from dipe.data.folder import FolderDataset

    root = make_tiny_dataset(tmp_path / "d", {"train": 12})
    ds = FolderDataset(root, "train")
    by_samples, by_frames = check_samples(ds), check_dataset(ds)
    a, b = by_samples.sequences[0], by_frames.sequences[0]
    assert a.usable_samples == b.usable_samples == 10 and a.static_share == b.static_share == 0.0
    # min over the two neighbours per target against the per-pair median: the same footage, close numbers.
    assert a.motion_median == pytest.approx(b.motion_median, rel=0.2)
    assert a.fov_deg == pytest.approx(b.fov_deg) == pytest.approx(horizontal_fov(0.8 * 64, 64))


def test_a_frame_folder_mixing_sizes_names_the_odd_frame(tmp_path, capsys):
    """The check compares neighbours pixel by pixel; a frame of another size was a numpy broadcast error."""
    from PIL import Image

    frames = tmp_path / "frames"
    frames.mkdir()
    rng = np.random.default_rng(0)
    for i, (h, w) in enumerate([(64, 96), (64, 96), (48, 96), (64, 96)]):
        Image.fromarray(rng.integers(0, 255, (h, w, 3), dtype=np.uint8)).save(frames / f"{i:06d}.png")
    assert main(["check", str(frames), "--out", str(tmp_path / "r"), "--data.options.fov", "70"]) == 2
    err = capsys.readouterr().err
    assert f"{frames / '000002.png'}: 96x48, but {frames / '000000.png'} is 96x64" in err


def test_a_file_that_is_no_video_is_not_called_missing(tmp_path, capsys):
    notes = tmp_path / "notes.txt"
    notes.write_text("not a video\n")
    assert main(["check", str(notes), "--out", str(tmp_path / "r")]) == 2
    assert f"{notes}: neither a frame folder nor a video file" in capsys.readouterr().err
    assert main(["check", str(tmp_path / "absent"), "--out", str(tmp_path / "r")]) == 2
    assert f"frame folder or video not found: {tmp_path / 'absent'}" in capsys.readouterr().err
