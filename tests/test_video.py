"""Video files as data (dipe.data.video): decoding at a stride, the frame cache, the time split with its
gap, the fov intrinsics, bad input, and the commands that take a video (train, predict, evaluate pose)."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
from test_video_fixtures import av, moving_frames, static_frames, write_video

from dipe.cli import main
from dipe.data.registry import dataset_for_root
from dipe.data.video import VideoDataset, decode_video, split_ranges


@pytest.fixture
def clip(tmp_path) -> Path:
    return write_video(tmp_path / "clip.mp4", moving_frames(40))


def _dataset(root, split="train", tmp=None, **kw):
    kw.setdefault("fov", 90)
    return VideoDataset(root, split, cache=tmp, **kw)


# -- time split -------------------------------------------------------------------------------------


def test_split_ranges_by_hand():
    # 100 frames, the last 10 validate, a gap of the largest offset (2) before them.
    r = split_ranges(100, 0.1, 2)
    assert (r["train"], r["val"]) == (range(0, 88), range(90, 100))
    assert split_ranges(100, 0.0, 2)["train"] == range(0, 100) and len(split_ranges(100, 0.0, 2)["val"]) == 0


def test_time_split_with_its_gap(clip, tmp_path):
    cache = tmp_path / "cache"
    train = _dataset(clip, "train", cache, val_fraction=0.25)  # 40 frames: val 30-39, gap 1, train 0-28
    val = _dataset(clip, "val", cache, val_fraction=0.25)
    assert len(train) == 27 and len(val) == 8  # targets 1..27 and 31..38 (offsets -1, +1)
    train_frames = {t + o for _, t in train.index for o in train.offsets}
    val_frames = {30 + t + o for _, t in val.index for o in val.offsets}
    assert max(train_frames) == 28 and min(val_frames) == 30  # frame 29 is the gap: no frame is shared
    record = train.split_record()["videos"][0]
    assert record["train_frames"] == [0, 28] and record["val_frames"] == [30, 39] and record["gap_frames"] == 1
    assert train[0].name == "clip/000000" or train[0].name.startswith("clip/")
    # The gap grows with the largest frame offset.
    wide = _dataset(clip, "train", cache, val_fraction=0.25, offsets=(0, -2, 2))
    assert wide.split_record()["videos"][0]["train_frames"] == [0, 27]


def test_split_json_written_to_the_run_and_video_chosen_from_the_file(tmp_path, capsys):
    """`dipe train --config synth_demo --data.root clip.mp4 --data.options.fov 80 --trainer.max_steps 2`."""
    clip = write_video(tmp_path / "clip.mp4", moving_frames(24))
    out = tmp_path / "run"
    args = ["train", "--config", "synth_demo", "--data.root", str(clip), "--data.options.fov", "80",
            "--trainer.max_steps", "2", "--out", str(out), "--data.height", "64", "--data.width", "96",
            "--data.batch_size", "2", "--data.val_batch_size", "2", "--data.num_workers", "0",
            "--model.pretrained", "scratch", "--trainer.progress_bar", "false", "--log.images_every_n_steps", "0",
            "--data.options.val_fraction", "0.25"]
    assert main(args) == 0, capsys.readouterr().err
    text = capsys.readouterr().out
    assert "data.dataset: video (chosen from data.root" in text
    assert "fx=57.2, fy=57.2, cx=47.5, cy=31.5" in text  # 48 / tan(40 deg) = 57.20
    assert "wrong intrinsics bias depth and pose" in text
    assert "data check: warnings; 1 sequence(s), 17 frames, 0% static, 15 usable samples; only 15" in text
    split = json.loads((out / "split.json").read_text())
    assert split["videos"][0]["train_frames"] == [0, 16] and split["videos"][0]["val_frames"] == [18, 23]
    assert "video_cache" in split["videos"][0]["cache"]  # beside the run folder by default
    assert Path(split["videos"][0]["cache"]).parent == tmp_path / "video_cache"
    assert (out / "checkpoints" / "last.ckpt").is_file()


def test_dataset_chosen_from_the_root(tmp_path, clip):
    assert dataset_for_root("synth", str(clip)) == "video"
    assert dataset_for_root("folder", str(tmp_path)) == "video"  # a folder holding clip.mp4
    frames = tmp_path / "frames"
    frames.mkdir()
    from PIL import Image

    Image.fromarray(moving_frames(1)[0]).save(frames / "000000.png")
    assert dataset_for_root("folder", str(frames)) == "folder"
    assert dataset_for_root("kitti", "") == "kitti"


# -- stride and cache -------------------------------------------------------------------------------


def test_stride_keeps_every_nth_frame(tmp_path):
    frames = moving_frames(30, shift=1)
    clip = write_video(tmp_path / "s.mp4", frames)
    decoded = decode_video(clip, tmp_path / "cache", stride=3)
    assert decoded.indices == list(range(0, 30, 3)) and len(decoded.frames) == 10
    ds = _dataset(clip, "all", tmp_path / "cache", stride=3)
    assert len(ds) == 8 and ds[0].name == "s/000003"  # decoded frame 3 is the first target
    plus_one = ds.offsets.index(1)
    got = (ds[0].frames[plus_one] * 255).round().byte().permute(1, 2, 0).numpy().astype(int)  # frame 6
    assert np.abs(got - frames[6]).mean() < 2.0 and np.abs(got - frames[4]).mean() > 5.0


def test_cache_reused_and_invalidated(clip, tmp_path):
    cache = tmp_path / "cache"
    first = decode_video(clip, cache)
    assert not first.reused and len(first.frames) == 40
    stamp = first.frames[0].stat().st_mtime_ns
    again = decode_video(clip, cache)
    assert again.reused and again.folder == first.folder and again.frames[0].stat().st_mtime_ns == stamp
    # A changed video (other content, same name) is decoded again.
    write_video(clip, static_frames(12))
    changed = decode_video(clip, cache)
    assert not changed.reused and len(changed.frames) == 12 and changed.folder == first.folder
    assert sorted(p.name for p in cache.iterdir() if p.suffix != ".lock") == [first.folder.name]


def test_a_crash_mid_decode_leaves_no_cache_to_trust(clip, tmp_path, monkeypatch):
    import dipe.data.video as video

    real = video.iter_video_frames

    def breaks(path):
        for i, frame in enumerate(real(path)):
            if i == 5:
                raise ValueError(f"{path}: decoding failed at frame 5 (simulated)")
            yield frame

    cache = tmp_path / "cache"
    monkeypatch.setattr(video, "iter_video_frames", breaks)
    with pytest.raises(ValueError, match="frame 5"):
        decode_video(clip, cache)
    assert [p for p in cache.iterdir() if p.suffix != ".lock"] == []  # neither the frames nor the temporary folder
    monkeypatch.setattr(video, "iter_video_frames", real)
    assert not decode_video(clip, cache).reused  # the next run decodes it whole


def test_two_decodes_of_one_video_at_once_take_turns(clip, tmp_path, monkeypatch):
    """A second process asking for a video that the first is decoding waits, then reuses the frames: it used
    to remove the first's unfinished folder as stale, and the first failed on its next frame."""
    import threading

    import dipe.data.video as video

    real = video.iter_video_frames
    first_midway, second_decoding = threading.Event(), threading.Event()

    def frames(path):
        for i, frame in enumerate(real(path)):
            if threading.current_thread().name == "second":
                second_decoding.set()
            elif i == 5:
                first_midway.set()
                second_decoding.wait(timeout=3)  # the second would start here, were it not kept waiting
            yield frame

    monkeypatch.setattr(video, "iter_video_frames", frames)
    cache, results, errors = tmp_path / "cache", {}, []

    def decode(name):
        try:
            results[name] = decode_video(clip, cache)
        except Exception as exc:  # noqa: BLE001 - reported by the assertion below
            errors.append(exc)

    first = threading.Thread(target=decode, args=("first",), name="first")
    first.start()
    assert first_midway.wait(timeout=30)
    second = threading.Thread(target=decode, args=("second",), name="second")
    second.start()
    first.join(timeout=60)
    second.join(timeout=60)
    assert errors == []
    assert not results["first"].reused and results["second"].reused
    assert results["second"].folder == results["first"].folder and len(results["second"].frames) == 40
    assert all(f.is_file() for f in results["second"].frames)


# -- intrinsics -------------------------------------------------------------------------------------


def test_fov_intrinsics_against_a_hand_computed_fx(tmp_path):
    clip = write_video(tmp_path / "w.mp4", moving_frames(6, width=320, height=96))
    ds = _dataset(clip, "all", tmp_path / "c", fov=60)
    fx = 160 / math.tan(math.radians(30))  # 277.128 pixels for 320 pixels at 60 degrees
    K = ds.sequences[0].K_norm
    assert K[0, 0].item() * 320 == pytest.approx(fx, rel=1e-6) == pytest.approx(277.1281, rel=1e-6)
    assert K[1, 1].item() * 96 == pytest.approx(fx, rel=1e-6)  # square pixels
    assert K[0, 2].item() == pytest.approx(0.5) and K[1, 2].item() == pytest.approx(0.5)
    assert "fx=277.1" in ds.notes[0] and "cx=159.5" in ds.notes[0]


def test_no_intrinsics_is_an_error_that_names_the_fix(clip, tmp_path):
    with pytest.raises(FileNotFoundError, match=r"no intrinsics for .*clip.mp4.*data.options.fov"):
        VideoDataset(clip, "train", cache=tmp_path / "c")


def test_calib_beside_the_video(clip, tmp_path):
    from dipe.data.calib import write_calib

    write_calib(clip.parent / "calib.txt", np.array([[80.0, 0, 47.5], [0, 80.0, 31.5], [0, 0, 1]]))
    ds = VideoDataset(clip, "train", cache=tmp_path / "c")
    assert ds.sequences[0].K_norm[0, 0].item() == pytest.approx(80 / 96) and not ds.notes


# -- bad input: one line naming the file and the value ----------------------------------------------


@pytest.mark.parametrize(
    "options, message",
    [
        ({"fov": 0}, r"fov .*\(0, 180\), got 0"),
        ({"fov": 180}, r"fov .*\(0, 180\), got 180"),
        ({"stride": 0}, r"stride must be an integer >= 1, got 0"),
        ({"stride": 1.5}, r"stride must be an integer >= 1, got 1.5"),
        ({"val_fraction": 1.0}, r"val_fraction must be in \[0, 1\), got 1.0"),
        ({"val_fraction": -0.1}, r"val_fraction must be in \[0, 1\), got -0.1"),
    ],
)
def test_bad_options(clip, tmp_path, options, message):
    with pytest.raises(ValueError, match=r"clip.mp4: data.options." + message):
        _dataset(clip, "train", tmp_path / "c", **options)


def test_min_motion_must_be_a_number(clip, tmp_path):
    with pytest.raises(ValueError, match=r"min_motion must be a number >= 0 \(grey levels\), got -1"):
        _dataset(clip, "train", tmp_path / "c", min_motion=-1)


def test_bad_option_on_the_command_line_is_one_line(clip, tmp_path, capsys):
    args = ["train", "--config", "synth_demo", "--data.root", str(clip), "--data.options.fov", "200",
            "--out", str(tmp_path / "run")]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "clip.mp4: data.options.fov" in err and "got 200" in err
    assert not (tmp_path / "run").exists()


def test_corrupt_and_truncated_videos_name_the_file(tmp_path, clip):
    corrupt = tmp_path / "corrupt.mp4"
    corrupt.write_bytes(os.urandom(5000))
    with pytest.raises(ValueError, match=r"corrupt.mp4: not a readable video"):
        _dataset(corrupt, "train", tmp_path / "c")
    truncated = tmp_path / "truncated.mp4"
    truncated.write_bytes(clip.read_bytes()[: clip.stat().st_size // 2])
    with pytest.raises(ValueError, match=r"truncated.mp4: "):
        _dataset(truncated, "train", tmp_path / "c")
    assert not any(p.name.endswith(".tmp") for p in (tmp_path / "c").glob("*")) if (tmp_path / "c").exists() else True


def test_audio_only_file_is_not_a_video(tmp_path):
    path = tmp_path / "sound.mp4"
    try:
        with av.open(str(path), mode="w", format="mp4") as container:
            stream = container.add_stream("aac", rate=8000)
            frame = av.AudioFrame.from_ndarray(np.zeros((1, 1024), np.float32), format="fltp", layout="mono")
            frame.sample_rate = 8000
            for packet in stream.encode(frame):
                container.mux(packet)
            for packet in stream.encode():
                container.mux(packet)
    except Exception as exc:  # noqa: BLE001 - no AAC encoder in this build
        pytest.skip(f"cannot write an audio-only file here: {exc}")
    with pytest.raises(ValueError, match=r"sound.mp4: has no video stream"):
        _dataset(path, "train", tmp_path / "c")


def test_too_few_frames_for_the_offsets(tmp_path):
    short = write_video(tmp_path / "short.mp4", moving_frames(3))
    with pytest.raises(ValueError, match=r"short.mp4: 1 frames in its train part .* fewer than the frame offsets"):
        _dataset(short, "train", tmp_path / "c", val_fraction=0.3)  # 1 val frame, 1 gap frame, 1 left


def test_a_folder_mixing_sizes(tmp_path):
    folder = tmp_path / "videos"
    write_video(folder / "a.mp4", moving_frames(8))
    write_video(folder / "b.mp4", moving_frames(8, width=128))
    with pytest.raises(ValueError, match=r"different sizes .*a.mp4 96x64, b.mp4 128x64"):
        _dataset(folder, "train", tmp_path / "c")


def test_a_folder_of_videos_is_one_sequence_each(tmp_path):
    folder = tmp_path / "videos"
    write_video(folder / "a.mp4", moving_frames(10))
    write_video(folder / "b.mp4", moving_frames(12, seed=1))
    ds = _dataset(folder, "train", tmp_path / "c", val_fraction=0.2)  # a: train 0-6, b: 0-8 (val 2 / 2, gap 1)
    assert [s.name for s in ds.sequences] == ["a", "b"] and len(ds) == 5 + 7


def test_min_motion_drops_static_samples(tmp_path):
    frames = static_frames(10) + moving_frames(10, shift=3)
    clip = write_video(tmp_path / "half.mp4", frames)
    every = _dataset(clip, "all", tmp_path / "c")
    moving = _dataset(clip, "all", tmp_path / "c", min_motion=2.5)
    # Targets 1..18; the first 9 frames are identical, so targets 1..8 see no motion to a neighbour and
    # target 9 sees none backwards; targets 10..18 move on both sides (frame 10 is the first window).
    assert len(every) == 18 and len(moving) == 9 and moving.static_samples == 9
    assert [t for _, t in moving.index] == list(range(10, 19))
    with pytest.raises(ValueError, match=r"all 18 samples move less than data.options.min_motion 1000"):
        _dataset(clip, "all", tmp_path / "c", min_motion=1000)


# -- the other commands on the same file ------------------------------------------------------------


@pytest.fixture
def checkpoint(tmp_path):
    from test_predict_fixtures import make_checkpoint

    return make_checkpoint(tmp_path / "model.ckpt", height=64, width=96)


def test_predict_and_evaluate_pose_on_the_same_video(tmp_path, clip, checkpoint, capsys):
    out = tmp_path / "pred"
    assert main(["predict", str(clip), "--checkpoint", str(checkpoint), "--out", str(out), "--trajectory",
                 "--no-progress"]) == 0, capsys.readouterr().err
    assert (out / "clip_side_by_side.mp4").is_file() and (out / "clip_trajectory.png").is_file()
    assert len(list(out.glob("clip_*_depth.npy"))) == 40

    from dipe.data.calib import write_poses

    poses = np.tile(np.eye(4), (40, 1, 1))
    poses[:, 0, 3] = 0.1 * np.arange(40)  # sideways, as the texture slides
    write_poses(tmp_path / "poses.txt", poses)
    evaluation = tmp_path / "eval"
    args = ["evaluate", "pose", "--checkpoint", str(checkpoint), "--data", str(clip), "--poses",
            str(tmp_path / "poses.txt"), "--out", str(evaluation), "--cache", str(tmp_path / "c")]
    assert main(args) == 0, capsys.readouterr().err
    metrics = json.loads((evaluation / "metrics.json").read_text())
    assert metrics["snippets"] == 36
    # Zero motion, by hand: a snippet at 0.1 m/frame has positions 0, .1, .2, .3, .4 -> sqrt(0.3) / 5.
    assert metrics["references"]["zero motion"][0] == pytest.approx(math.sqrt(0.3) / 5, rel=1e-6)
    # Constant velocity straight ahead (z) is orthogonal to sideways motion: the fitted scale is 0.
    assert metrics["references"]["constant velocity"][0] == pytest.approx(math.sqrt(0.3) / 5, rel=1e-6)
    assert "reference: zero motion" in (evaluation / "metrics.md").read_text()


def test_evaluate_pose_video_needs_poses(tmp_path, clip, checkpoint, capsys):
    assert main(["evaluate", "pose", "--checkpoint", str(checkpoint), "--data", str(clip),
                 "--out", str(tmp_path / "e")]) == 2
    assert "--poses FILE" in capsys.readouterr().err


def test_evaluate_pose_video_refuses_bad_poses_before_decoding(tmp_path, clip, monkeypatch, capsys):
    """A NaN pose file, or a folder of several videos, is refused before the checkpoint and the decoding."""
    import dipe.data.video
    import dipe.inference

    def not_reached(*args, **kwargs):
        raise AssertionError("loaded or decoded before the pose file was checked")

    monkeypatch.setattr(dipe.data.video, "VideoDataset", not_reached)
    monkeypatch.setattr(dipe.inference.PoseEstimator, "from_checkpoint", classmethod(not_reached))
    poses = tmp_path / "poses.txt"
    poses.write_text("1 0 0 0 0 1 0 0 0 0 1 0\nnan 0 0 0 0 1 0 0 0 0 1 0\n")
    args = ["evaluate", "pose", "--checkpoint", "c.ckpt", "--poses", str(poses), "--out", str(tmp_path / "e"),
            "--cache", str(tmp_path / "c")]
    assert main([*args, "--data", str(clip)]) == 2
    assert f"{poses}: poses contain NaN or inf" in capsys.readouterr().err
    poses.write_text("1 0 0 0 0 1 0 0 0 0 1 0\n")
    write_video(tmp_path / "videos" / "a.mp4", moving_frames(4))
    write_video(tmp_path / "videos" / "b.mp4", moving_frames(4))
    assert main([*args, "--dataset", "video", "--data", str(tmp_path / "videos")]) == 2
    assert "holds 2: give one file" in capsys.readouterr().err
    assert not (tmp_path / "e").exists() and not (tmp_path / "c").exists()


def test_reference_constant_velocity_is_exact_on_straight_driving():
    from dipe.evaluation.pose import reference_snippet_ates

    poses = np.tile(np.eye(4), (10, 1, 1))
    poses[:, 2, 3] = 0.8 * np.arange(10)
    refs = reference_snippet_ates(poses, 5)
    assert refs["constant velocity"][0] == pytest.approx(0.0, abs=1e-12)
    assert refs["zero motion"][0] == pytest.approx(0.8 * math.sqrt(30) / 5)

