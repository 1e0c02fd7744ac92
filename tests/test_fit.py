"""`dipe fit`: a clip from a parked camera stops before training with the check's reason; a real clip (the
first 30 frames of the shared KITTI 07 sample, made small) runs check -> fit -> evaluation beside the three
references -> predictions -> report."""

from __future__ import annotations

import json

import numpy as np
import pytest
from test_check_geometry import parked_camera_with_traffic
from test_video_fixtures import write_video

pytest.importorskip("cv2")
pytest.importorskip("av")

from dipe.cli import main  # noqa: E402


def test_a_parked_camera_stops_before_training_with_the_reason(tmp_path, capsys):
    clip = write_video(tmp_path / "parked.mp4", parked_camera_with_traffic())
    out = tmp_path / "fit"
    assert main(["fit", str(clip), "--out", str(out), "--data.options.fov", "70"]) == 1
    text = capsys.readouterr().out
    assert "stopped before training" in text and "the camera stands still" in text
    assert (out / "check" / "check.md").is_file() and not (out / "train").exists()


def test_a_negative_or_nan_sparse_depth_weight_is_refused_before_anything_runs(tmp_path, capsys):
    clip = tmp_path / "clip.mp4"
    clip.write_bytes(b"never read: the options are refused first")
    for bad in ("-1", "nan"):
        assert main(["fit", str(clip), "--out", str(tmp_path / "fit"), "--sparse-depth", bad]) == 2
        assert "--sparse-depth must be a weight >= 0" in capsys.readouterr().err
    for bad in ("0", "nan", "inf"):
        assert main(["fit", str(clip), "--out", str(tmp_path / "fit"), "--minutes", bad]) == 2
        assert "--minutes must be a positive number of minutes" in capsys.readouterr().err
    assert main(["fit", str(clip), "--out", str(tmp_path / "fit"), "--teacher", "nan"]) == 2
    assert "'objective.pose_teacher_weight' must be a finite number, got nan" in capsys.readouterr().err
    assert main(["fit", str(tmp_path / "none.mp4"), "--out", str(tmp_path / "fit")]) == 2
    assert f"video not found: {tmp_path / 'none.mp4'}" in capsys.readouterr().err
    assert not (tmp_path / "fit").exists()


def test_a_clip_that_is_no_video_is_named_as_such(tmp_path, capsys):
    """Not the synthetic dataset's "dataset.json not found", which a plain fit config would say."""
    (tmp_path / "frames").mkdir()
    notes = tmp_path / "notes.txt"
    notes.write_text("not a video\n")
    assert main(["fit", str(tmp_path / "frames"), "--out", str(tmp_path / "a")]) == 2
    assert f"no video (.mp4, .mov, .mkv, .avi, .webm, .m4v) at {tmp_path / 'frames'}" in capsys.readouterr().err
    assert main(["fit", str(notes), "--out", str(tmp_path / "b")]) == 2
    assert f"{notes}: not a video file" in capsys.readouterr().err
    assert not (tmp_path / "a" / "train").exists() and not (tmp_path / "b" / "train").exists()


def test_a_bad_start_is_refused_before_the_clip_is_read(tmp_path, capsys):
    junk = tmp_path / "junk.ckpt"
    junk.write_bytes(b"not a checkpoint")
    out = tmp_path / "fit"
    clip = tmp_path / "clip.mp4"
    clip.write_bytes(b"never read: the start is refused first")
    assert main(["fit", str(clip), "--out", str(out), "--init", str(junk)]) == 2
    err = capsys.readouterr().err
    assert f"model.init_from: {junk}: not a readable checkpoint" in err and "not a video" not in err
    assert not out.exists()


def _small_kitti_clip(root, folder, n: int = 30):
    from PIL import Image

    seq = root / "sequences" / "07"
    images = sorted((seq / "image_0").glob("*.png"))[:n]
    W, H = 320, 96
    frames = []
    for p in images:
        with Image.open(p) as im:
            sx, sy = W / im.width, H / im.height
            grey = np.asarray(im.convert("L").resize((W, H), Image.BILINEAR))
        frames.append(np.repeat(grey[..., None], 3, axis=2))
    folder.mkdir(parents=True)
    clip = write_video(folder / "k07.mp4", frames)
    P0 = np.array([float(v) for v in (seq / "calib.txt").read_text().splitlines()[0].split()[1:]]).reshape(3, 4)
    fx, fy = P0[0, 0] * sx, P0[1, 1] * sy
    cx, cy = (P0[0, 2] + 0.5) * sx - 0.5, (P0[1, 2] + 0.5) * sy - 0.5
    (folder / "calib.txt").write_text(f"P0: {fx} 0 {cx} 0 0 {fy} {cy} 0 0 0 1 0\n")
    poses = (root / "poses" / "07.txt").read_text().splitlines()[:n]
    (folder / "k07_poses.txt").write_text("\n".join(poses) + "\n")
    return clip, folder / "k07_poses.txt"


def test_a_bad_pose_file_is_refused_before_training(shared, tmp_path, capsys):
    """A pose file is read before the clip is decoded, and its length checked against the decoded clip before
    the first step, so a wrong file costs seconds, not a fit."""
    clip, poses = _small_kitti_clip(shared("kitti_odom_sample"), tmp_path / "clip", n=12)
    lines = poses.read_text().splitlines()
    nan = tmp_path / "nan.txt"
    nan.write_text("\n".join(["nan" + lines[0][lines[0].index(" "):]] + lines[1:]) + "\n")
    short = tmp_path / "short.txt"
    short.write_text("\n".join(lines[:5]) + "\n")
    common = ["--steps", "1", "--height", "64", "--width", "192", "--model.pretrained", "scratch",
              "--data.options.cache", str(tmp_path / "cache"), "--data.options.val_fraction", "0.25"]
    assert main(["fit", str(clip), "--poses", str(nan), "--out", str(tmp_path / "a")] + common) == 2
    assert f"{nan}: poses contain NaN or inf" in capsys.readouterr().err
    assert not (tmp_path / "a").exists()  # not even the check ran
    assert main(["fit", str(clip), "--poses", str(short), "--out", str(tmp_path / "b")] + common) == 2
    assert f"{short}: 5 poses for the 12 frames of the clip" in capsys.readouterr().err
    assert (tmp_path / "b" / "check").is_dir() and not (tmp_path / "b" / "train").exists()
    # a folder holding the clip counts the frames of its (first) video, as its evaluation does
    assert main(["fit", str(clip.parent), "--poses", str(short), "--out", str(tmp_path / "c")] + common) == 2
    assert f"{short}: 5 poses for the 12 frames of the clip" in capsys.readouterr().err


@pytest.mark.slow
def test_fit_on_a_real_clip_writes_the_pose_table_with_references_and_the_report(shared, tmp_path, capsys):
    clip, poses = _small_kitti_clip(shared("kitti_odom_sample"), tmp_path / "clip")
    out = tmp_path / "fit"
    argv = ["fit", str(clip), "--poses", str(poses), "--out", str(out), "--steps", "2", "--height", "64",
            "--width", "192", "--batch-size", "2", "--model.pretrained", "scratch",
            "--data.options.cache", str(tmp_path / "cache"), "--data.options.val_fraction", "0.2"]
    assert main(argv) == 0
    summary = json.loads((out / "fit.json").read_text())
    assert summary["steps"] == 2 and summary["teacher"] == 1.0 and summary["prior"] is True
    assert summary["sparse_depth"] == 0.5  # the default
    config = (out / "train" / "config.yaml").read_text()
    assert "pose_prior: two_view" in config and "sparse_depth_weight: 0.5" in config
    assert "pose_length: depth" in config  # the prior's steps take their length from the depth
    rows = {r["frames"].split(" (")[0]: r for r in summary["pose"]}
    assert set(rows) == {"all frames", "training frames", "held-out tail"}
    for r in rows.values():
        assert {"network", "zero motion", "constant velocity", "two-view geometry"} <= set(r)
    # Two-view geometry on the real frames is far better than standing still.
    assert rows["all frames"]["two-view geometry"][0] < 0.2 * rows["all frames"]["zero motion"][0]
    # The held-out tail's depth, at points triangulated with the ground-truth poses, beside its references.
    depth = summary["depth_held_out"]
    assert depth["frames"] == [24] and depth["points"] > 0  # tail 24-29: only 24 has 5 frames after it
    assert set(depth["results"]) == {"fitted depth network", "row prior (training frames' points)",
                                     "one depth for every pixel"}
    assert all(0 <= r["abs_rel"] < 1 and 0 <= r["a1"] <= 1 for r in depth["results"].values())
    html = (out / "report.html").read_text()
    assert "two-view geometry" in html and "constant velocity" in html and "Depth on the held-out frames" in html
    assert (out / "predict" / "k07_trajectory.png").is_file() and (out / "predict" / "k07_poses_two_view.txt").is_file()
    assert list((out / "predict" / "pointcloud").glob("*.ply"))
    assert "pose teacher: two-view geometry decided" in capsys.readouterr().out
    # The fitted model evaluates on the video by itself: two-view geometry from the calib.txt beside it.
    ckpt = str(out / "train" / "checkpoints" / "last.ckpt")
    ev = ["evaluate", "pose", "--checkpoint", ckpt, "--data", str(clip), "--poses", str(poses),
          "--cache", str(tmp_path / "cache")]
    assert main([*ev, "--out", str(tmp_path / "ev")]) == 0
    metrics = json.loads((tmp_path / "ev" / "metrics.json").read_text())
    assert metrics["snippets"] == 26 and "two-view geometry" in metrics["references"]
    (clip.parent / "calib.txt").unlink()
    assert main([*ev, "--out", str(tmp_path / "ev2")]) == 2
    assert f"put the clip's calib.txt beside {clip}" in capsys.readouterr().err


def test_the_prior_brings_the_step_length_recipe_and_overrides_still_win(tmp_path):
    from dipe.apps.fit import FitOptions, fit_config

    def keys(**kw):
        c = fit_config(FitOptions(clip=tmp_path / "clip.mp4", out=tmp_path / "fit", **kw))
        return c.objective.pose_length_weight, c.model.pose_translation_scale, c.model.pose_length

    assert keys() == (1.0, 0.1, "depth")
    assert keys(prior=False) == (0.0, 0.01, "network")  # the paper's translation factor, no step-length term
    assert keys(overrides={"objective.pose_length_weight": 0.0, "model.pose_translation_scale": 0.01}) == (
        0.0, 0.01, "depth")
