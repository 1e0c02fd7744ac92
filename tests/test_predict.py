"""dipe predict and the Python API: same numbers both ways, outputs at the input size, one output per
video frame, bad inputs skipped by name, metric scale end to end, nothing half-written."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image
from test_predict_fixtures import make_checkpoint, one_thread  # noqa: F401 - autouse fixture

from dipe.apps.predict import collect_inputs, default_K_norm, predict_inputs, read_ply
from dipe.atomic import atomic_write
from dipe.cli import main
from dipe.evaluation.pose import chain_relative_poses
from dipe.inference import predict_images, sequence_poses, to_image_batch
from dipe.visual import colorize_disparity


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    return make_checkpoint(tmp_path_factory.mktemp("ckpt") / "tiny.ckpt")


@pytest.fixture(scope="module")
def estimator(checkpoint):
    from dipe.inference import DepthEstimator

    return DepthEstimator.from_checkpoint(checkpoint, device="cpu")


def _image(path: Path, width: int, height: int, seed: int = 0) -> Path:
    rng = np.random.default_rng(seed)
    Image.fromarray(rng.integers(0, 256, (height, width, 3), dtype=np.uint8)).save(path)
    return path


def _video(path: Path, n: int, width: int = 96, height: int = 54) -> Path:
    av = pytest.importorskip("av", reason="video tests need PyAV: pip install 'dipe[video]'")

    with av.open(str(path), "w") as container:
        stream = container.add_stream("mpeg4", rate=10)
        stream.width, stream.height, stream.pix_fmt = width, height, "yuv420p"
        rng = np.random.default_rng(1)
        for _ in range(n):
            rgb = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
            for packet in stream.encode(av.VideoFrame.from_ndarray(rgb, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    return path


def _no_leftovers(folder: Path) -> None:
    hidden = [p.name for p in folder.iterdir() if p.name.startswith(".")]
    assert not hidden, f"temporary files left behind: {hidden}"


# -- API ------------------------------------------------------------------------------------------


def test_api_and_cli_agree_on_the_same_image(tmp_path, checkpoint, estimator, capsys):
    png = _image(tmp_path / "street.png", 123, 77)
    api = estimator.predict(Image.open(png))
    assert api.depth.shape == (77, 123) and api.depth.dtype == np.float32
    np.testing.assert_allclose(api.disparity * api.depth, 1.0, rtol=1e-6)

    rc = main(["predict", str(png), "--checkpoint", str(checkpoint), "--out", str(tmp_path / "out"), "--no-progress"])
    assert rc == 0, capsys.readouterr().err
    cli = np.load(tmp_path / "out" / "street_depth.npy")
    assert cli.dtype == np.float32 and cli.shape == (77, 123)
    np.testing.assert_allclose(cli, api.depth, rtol=1e-5)
    colour = np.asarray(Image.open(tmp_path / "out" / "street_depth.png"))
    assert colour.shape == (77, 123, 3)
    np.testing.assert_array_equal(colour, colorize_disparity(api.disparity))
    _no_leftovers(tmp_path / "out")


def test_lazy_package_attributes(checkpoint):
    import dipe
    from dipe.inference import DepthEstimator, PoseEstimator

    assert dipe.DepthEstimator is DepthEstimator and dipe.PoseEstimator is PoseEstimator
    with pytest.raises(AttributeError):
        dipe.NoSuchThing  # noqa: B018


def test_pose_estimator_sequence(checkpoint):
    """N frames of any size -> N-1 rigid relative poses; chaining gives N camera poses from the origin."""
    import dipe

    poses = dipe.PoseEstimator.from_checkpoint(checkpoint, device="cpu")
    frames = [np.random.default_rng(i).integers(0, 256, (45, 70, 3), dtype=np.uint8) for i in range(4)]
    T = poses.predict_sequence(frames, batch_size=2)
    assert T.shape == (3, 4, 4)
    R = T[:, :3, :3]
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-5)
    assert chain_relative_poses(T).shape == (4, 4, 4)
    with pytest.raises(ValueError, match="at least 2"):
        poses.predict_sequence(frames[:1])


def test_estimator_predict_matches_predict_batch(estimator):
    """The in-memory path resizes exactly like ``DepthEstimator.predict_batch`` (disparity upsampled)."""
    x = torch.rand(2, 3, 50, 70)
    ours = predict_images(estimator, x)
    theirs = estimator.predict_batch(x)[:, 0].numpy()
    assert ours.depth.shape == (2, 50, 70)
    np.testing.assert_allclose(ours.depth, theirs, rtol=1e-5)


@pytest.mark.parametrize("size", [(123, 77), (33, 65), (200, 31), (96, 64)])
def test_output_size_equals_input_size(estimator, size):
    W, H = size
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    for image in (rgb, rgb.astype(np.float32) / 255, torch.from_numpy(rgb).permute(2, 0, 1), Image.fromarray(rgb)):
        assert predict_images(estimator, image).depth.shape == (H, W)
    grey = rgb[..., 0]
    assert predict_images(estimator, grey).depth.shape == (H, W)


def test_list_of_mixed_sizes_is_batched_and_kept_apart(estimator):
    images = [np.zeros((40, 50, 3), np.uint8), np.full((77, 123, 3), 200, np.uint8), np.zeros((40, 50, 3), np.uint8)]
    preds = predict_images(estimator, images, batch_size=2)
    assert [p.depth.shape for p in preds] == [(40, 50), (77, 123), (40, 50)]
    np.testing.assert_allclose(preds[0].depth, preds[2].depth, rtol=1e-5)  # same image, other batch


@pytest.mark.parametrize(
    ("image", "match"),
    [
        (np.full((10, 10, 3), 255.0, np.float32), r"\[0, 1\]"),
        (np.full((10, 10, 3), np.nan, np.float32), "NaN"),
        (np.zeros((10, 10, 5), np.uint8), "channels last"),
        (torch.zeros(2, 5, 10, 10), "channels first"),
        ("street.png", "cannot read"),
    ],
)
def test_bad_in_memory_images_are_named(image, match):
    with pytest.raises(ValueError, match=match):
        to_image_batch(image)


def test_colour_map_is_robust_and_scale_free():
    disp = np.linspace(0.01, 1.0, 200).reshape(10, 20)
    a = colorize_disparity(disp)
    assert a.shape == (10, 20, 3) and a.dtype == np.uint8
    np.testing.assert_array_equal(a, colorize_disparity(disp * 7.5))  # unknown scale does not matter
    spiked = disp.copy()
    spiked[0, 0] = 1e6  # one wild pixel does not wash out the rest (percentile normalisation)
    change = np.abs(colorize_disparity(spiked)[1:].astype(int) - a[1:]).max()
    assert change <= 8, change  # min-max normalisation would have turned all of it black
    brightness = a.astype(float).sum(-1).reshape(-1)
    assert brightness[-1] > brightness[len(brightness) // 2] > brightness[0]  # near (high disp) is bright


def test_chained_poses_follow_a_forward_motion():
    """The camera moves 1 along +z per frame: points appear 1 closer, T_{t->t+1} translates by -1."""
    T = np.tile(np.eye(4), (3, 1, 1))
    T[:, 2, 3] = -1.0
    poses = chain_relative_poses(T)
    np.testing.assert_allclose(poses[:, 2, 3], [0, 1, 2, 3])
    yaw = np.eye(4)
    c, s = math.cos(0.1), math.sin(0.1)
    yaw[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    poses = chain_relative_poses(np.stack([yaw, yaw]))
    np.testing.assert_allclose(poses[2], np.linalg.inv(yaw @ yaw), atol=1e-12)


class _ForwardPose:
    """A stand-in pose network for a camera driving 1 unit forward per frame: ``T_{t->s}`` moves points
    by ``-s`` along z. Checks which frames go into each snippet and how the results are chained."""

    height, width = 32, 48

    def __init__(self, mode: str, offsets: tuple[int, ...]) -> None:
        self.pose_mode, self.offsets, self.calls = mode, offsets, []

    def predict(self, frames: torch.Tensor, offsets) -> torch.Tensor:
        self.calls.append((tuple(frames.shape), tuple(offsets)))
        sources = [o for o in offsets if o != 0]
        T = torch.eye(4, dtype=torch.float64).repeat(frames.shape[0], len(sources), 1, 1)
        for j, s in enumerate(sources):
            T[:, j, 2, 3] = -float(s)
        return T


@pytest.mark.parametrize(("mode", "offsets"), [("pairs", (0, -1, 1)), ("all", (0, -1, 1)), ("all", (0, -2, -1, 1, 2))])
def test_sequence_poses_chain_to_a_straight_drive(mode, offsets):
    model = _ForwardPose(mode, offsets)
    frames = [np.zeros((20, 30, 3), np.uint8)] * 6
    T = sequence_poses(model, frames, batch_size=4)
    np.testing.assert_allclose(chain_relative_poses(T)[:, 2, 3], [0, 1, 2, 3, 4, 5], atol=1e-12)
    F = 2 if mode == "pairs" else len(offsets)
    assert all(shape[1:] == (F, 3, 32, 48) for shape, _ in model.calls)  # resized to the pose network


def test_sequence_too_short_for_the_window():
    with pytest.raises(ValueError, match="too short"):
        sequence_poses(_ForwardPose("all", (0, -2, -1, 1, 2)), [np.zeros((20, 30, 3), np.uint8)] * 3)


# -- files ----------------------------------------------------------------------------------------


def test_video_of_n_frames_gives_n_outputs(tmp_path, checkpoint, capsys):
    av = pytest.importorskip("av", reason="video tests need PyAV: pip install 'dipe[video]'")

    video = _video(tmp_path / "drive.mp4", 7)
    out = tmp_path / "out"
    args = ["predict", str(video), "--checkpoint", str(checkpoint), "--out", str(out), "--trajectory",
            "--batch-size", "3", "--no-progress"]
    assert main(args) == 0, capsys.readouterr().err
    npys = sorted(out.glob("drive_*_depth.npy"))
    assert [p.name for p in npys] == [f"drive_{i:06d}_depth.npy" for i in range(7)]
    assert len(list(out.glob("drive_*_depth.png"))) == 7
    assert all(np.load(p).shape == (54, 96) for p in npys)
    with av.open(str(out / "drive_side_by_side.mp4")) as container:
        frames = [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]
    assert len(frames) == 7 and frames[0].shape == (54, 2 * 96, 3)
    from dipe.data.calib import read_poses

    poses = read_poses(out / "drive_poses.txt")
    assert poses.shape == (7, 4, 4)
    np.testing.assert_allclose(poses[0], np.eye(4), atol=1e-9)
    assert (out / "drive_trajectory.png").stat().st_size > 0
    from dipe.evaluation.trajectory_io import read_tum_poses

    stamps, tum = read_tum_poses(out / "drive_poses_tum.txt")  # the same unaligned path, for evo
    np.testing.assert_allclose(tum, poses, atol=1e-6)
    np.testing.assert_allclose(stamps, np.arange(7) / 10.0, atol=1e-6)  # the video's 10 frames per second
    _no_leftovers(out)


def test_unreadable_files_are_skipped_by_name(tmp_path, checkpoint, capsys):
    inputs = tmp_path / "in"
    inputs.mkdir()
    _image(inputs / "good.png", 64, 40)
    (inputs / "notes.png").write_text("this is not an image")
    good = (inputs / "good.png").read_bytes()
    (inputs / "truncated.png").write_bytes(good[: len(good) // 3])
    (inputs / "broken.mp4").write_bytes(b"\x00" * 1000)
    (inputs / "readme.txt").write_text("ignored: not an image extension inside a folder")
    out = tmp_path / "out"
    rc = main(["predict", str(inputs), "--checkpoint", str(checkpoint), "--out", str(out), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 1
    for name in ("notes.png", "truncated.png", "broken.mp4"):
        assert name in err
    assert "readme.txt" not in err
    assert sorted(p.name for p in out.iterdir()) == ["good_depth.npy", "good_depth.png"]
    (inputs / "good.png").unlink()  # every input fails: exit 1 as before, and no empty folder left
    out2 = tmp_path / "out2"
    assert main(["predict", str(inputs), "--checkpoint", str(checkpoint), "--out", str(out2), "--no-progress"]) == 1
    assert "notes.png" in capsys.readouterr().err and not out2.exists()


def test_not_a_checkpoint_is_a_clear_error(tmp_path, capsys):
    png = _image(tmp_path / "a.png", 64, 40)
    junk = tmp_path / "junk.ckpt"
    junk.write_bytes(b"definitely not a checkpoint")
    other = tmp_path / "other.ckpt"
    torch.save({"state_dict": {}, "hyper_parameters": {}}, other)
    for ckpt in (junk, other):
        rc = main(["predict", str(png), "--checkpoint", str(ckpt), "--out", str(tmp_path / "o"), "--no-progress"])
        err = capsys.readouterr().err
        assert rc == 2 and str(ckpt) in err and "checkpoint" in err
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def test_checkpoint_of_another_architecture_is_a_clear_error(tmp_path, checkpoint, capsys):
    ckpt = torch.load(checkpoint, weights_only=False)
    ckpt["dipe_config"]["model"]["num_layers"] = 50  # ResNet-18 weights, ResNet-50 config
    wrong = tmp_path / "wrong.ckpt"
    torch.save(ckpt, wrong)
    png = _image(tmp_path / "a.png", 64, 40)
    rc = main(["predict", str(png), "--checkpoint", str(wrong), "--out", str(tmp_path / "o"), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and "wrong.ckpt" in err and "depth_net" in err


def test_missing_input_fails_before_loading(tmp_path, capsys):
    rc = main(["predict", str(tmp_path / "nope.png"), "--checkpoint", str(tmp_path / "none.ckpt"),
               "--out", str(tmp_path / "o")])
    assert rc == 2 and "nope.png" in capsys.readouterr().err
    with pytest.raises(FileNotFoundError, match="match"):
        collect_inputs([str(tmp_path / "*.png")])


@pytest.mark.parametrize(
    ("option", "message"),
    [(["--camera-height", "nan"], "camera height"), (["--camera-height", "-1"], "camera height"),
     (["--batch-size", "0"], "batch size"), (["--out", "FILE"], "not a folder"),
     (["--out", ""], "output folder is empty"), (["--device", "bogus"], "'bogus' is not a device"),
     (["--device", "cuda:99"], "--device cuda:99")],
)
def test_bad_options_fail_before_loading(tmp_path, capsys, option, message):
    """The checkpoint named does not exist: an error about the option, not about it, shows the order."""
    _image(tmp_path / "a.png", 40, 30)
    (tmp_path / "FILE").write_text("x")
    option = [str(tmp_path / "FILE") if o == "FILE" else o for o in option]
    rc = main(["predict", str(tmp_path / "a.png"), "--checkpoint", str(tmp_path / "none.ckpt"),
               "--out", str(tmp_path / "o"), *option])
    err = capsys.readouterr().err
    assert rc == 2 and message in err and "none.ckpt" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["FILE", "a.png"]


def test_outputs_that_would_collide_are_refused(tmp_path):
    for sub in ("a", "b"):
        (tmp_path / sub).mkdir()
        _image(tmp_path / sub / "000001.png", 40, 30)
    with pytest.raises(ValueError, match="same outputs"):
        collect_inputs([str(tmp_path / "a"), str(tmp_path / "b")])
    (tmp_path / "a" / "clip.mp4").write_bytes(b"")
    _image(tmp_path / "a" / "clip_000003.png", 40, 30)
    with pytest.raises(ValueError, match="frame 000003 of video clip"):
        collect_inputs([str(tmp_path / "a" / "clip.mp4"), str(tmp_path / "a" / "clip_000003.png")])


def test_atomic_write_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "x_depth.npy"

    def half(tmp: Path) -> None:
        tmp.write_bytes(b"half a frame")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        atomic_write(target, half)
    assert list(tmp_path.iterdir()) == []


# -- metric scale end to end ----------------------------------------------------------------------


class _RoadModel:
    """A stand-in network that 'predicts' a flat road 1.2 units below the camera (any scale would do)."""

    height, width = 64, 96

    def predict_batch(self, images: torch.Tensor) -> torch.Tensor:
        K = default_K_norm() * np.array([[self.width], [self.height], [1]])
        v = np.arange(self.height) + 0.5
        below = (v - K[1, 2]) / K[1, 1]
        depth = np.where(below > 0, 1.2 / np.maximum(below, 1e-9), 80.0)
        depth = np.minimum(depth, 80.0)[:, None].repeat(self.width, 1)
        return torch.from_numpy(depth).float()[None, None].repeat(images.shape[0], 1, 1, 1)


def test_camera_height_makes_depth_metric(tmp_path):
    """At another resolution than the network's, the fitted scale makes the road 1.65 m below."""
    png = _image(tmp_path / "road.png", 250, 140)
    report = predict_inputs(_RoadModel(), [png], tmp_path / "out", camera_height=1.65, progress=False)
    assert report.ok and len(report.frames) == 1
    assert report.frames[0].scale == pytest.approx(1.65 / 1.2, rel=0.01)
    depth = np.load(tmp_path / "out" / "road_depth.npy")
    row = 130  # well below the horizon: road depth = height * fy / (v - cy)
    K = default_K_norm() * np.array([[250], [140], [1]])
    assert float(np.median(depth[row])) == pytest.approx(1.65 * K[1, 1] / (row + 0.5 - K[1, 2]), rel=0.01)


def test_camera_height_median_over_a_video(tmp_path):
    video = _video(tmp_path / "road.mp4", 4)
    report = predict_inputs(_RoadModel(), [video], tmp_path / "out", camera_height=1.65, progress=False)
    assert report.ok and len(report.frames) == 4
    assert report.videos[0].scale == pytest.approx(1.65 / 1.2, rel=0.01)
    assert all(f.scale == report.videos[0].scale for f in report.frames)
    _no_leftovers(tmp_path / "out")


def test_camera_height_on_synthetic_frames_with_their_calibration(tmp_path):
    """dipe.synth frames, a stand-in model that returns the ground truth divided by 7, and the sequence's
    own calib.txt (integer-centre KITTI format, read back through --calib's path): metric again."""
    synth = pytest.importorskip("dipe.synth")
    from dipe.apps.predict import K_norm_from_calib
    from dipe.data.calib import write_calib
    from dipe.geometry import intrinsics_to_integer_centres

    config = synth.SynthConfig.preset("tiny")
    K = synth.intrinsics(config)
    write_calib(tmp_path / "calib.txt", intrinsics_to_integer_centres(torch.from_numpy(K)).numpy())
    K_norm = K_norm_from_calib(tmp_path / "calib.txt", config.width, config.height)
    np.testing.assert_allclose(K_norm, K / np.array([[config.width], [config.height], [1]]), atol=1e-12)

    frame = next(synth.render_sequence(config, "test", 0, frames=range(1)))
    depth = frame.depth[None]  # [1, H, W] metres, 0 = sky

    class GroundTruthModel:
        height, width = config.height, config.width

        def predict_batch(self, images: torch.Tensor) -> torch.Tensor:
            sky = depth == 0  # no return: give it a far depth, as a network would
            return torch.from_numpy(np.where(sky, 80.0, depth) / 7.0).float()[:, None].repeat(len(images), 1, 1, 1)

    Image.fromarray(frame.image).save(tmp_path / "000000.png")
    report = predict_inputs(GroundTruthModel(), [tmp_path / "000000.png"], tmp_path / "out",
                            camera_height=config.camera_height, K_norm=K_norm, progress=False)
    assert report.ok
    assert report.frames[0].scale == pytest.approx(7.0, rel=0.01)
    metric = np.load(tmp_path / "out" / "000000_depth.npy")
    road = (depth[0] > 0) & (depth[0] < 30)
    assert float(np.median(np.abs(metric[road] / depth[0][road] - 1))) < 0.01


# -- point clouds, intrinsics in pixels, overrides ------------------------------------------------


class _PlaneModel:
    """A stand-in network seeing a fronto-parallel wall at depth 4 (any scale would do)."""

    height, width = 64, 96

    def predict_batch(self, images: torch.Tensor) -> torch.Tensor:
        return torch.full((images.shape[0], 1, self.height, self.width), 4.0)


def test_pointcloud_of_a_plane_lands_at_its_depth(tmp_path):
    """Pixel (u, v) of a wall at depth Z is the point ((u + 0.5 - cx) Z / fx, (v + 0.5 - cy) Z / fy, Z), in
    continuous pixels of the input frame; colours are the frame's pixels, row-major."""
    png = _image(tmp_path / "wall.png", 40, 30)
    fx, fy, cx, cy = 50.0, 60.0, 19.5, 14.5  # pixels, integer centres (OpenCV): the centre of a 40x30 frame
    from dipe.apps.predict import K_norm_from_intrinsics

    K_norm = K_norm_from_intrinsics([fx, fy, cx, cy], 40, 30)
    report = predict_inputs(_PlaneModel(), [png], tmp_path / "out", K_norm=K_norm, pointcloud=True, progress=False)
    assert report.ok and report.frames[0].pointcloud == tmp_path / "out" / "wall_points.ply"
    points, colours = read_ply(report.frames[0].pointcloud)
    assert points.shape == (40 * 30, 3) and points.dtype == np.float32
    v, u = np.divmod(np.arange(40 * 30), 40)
    np.testing.assert_allclose(points[:, 2], 4.0, rtol=1e-6)
    np.testing.assert_allclose(points[:, 0], (u - cx) * 4.0 / fx, atol=1e-5)
    np.testing.assert_allclose(points[:, 1], (v - cy) * 4.0 / fy, atol=1e-5)
    np.testing.assert_array_equal(colours, np.asarray(Image.open(png)).reshape(-1, 3))
    header = report.frames[0].pointcloud.read_bytes()[:300].split(b"end_header")[0].decode()
    assert "binary_little_endian" in header and "property uchar red" in header and "property float x" in header


def test_pointcloud_of_a_video_takes_its_metric_scale(tmp_path):
    video = _video(tmp_path / "road.mp4", 3)
    report = predict_inputs(_RoadModel(), [video], tmp_path / "out", camera_height=1.65, pointcloud=True,
                            progress=False)
    assert report.ok and len(report.frames) == 3
    for frame in report.frames:
        points, _ = read_ply(frame.pointcloud)
        np.testing.assert_allclose(points[:, 2], np.load(frame.depth_npy).reshape(-1), rtol=1e-5)
    _no_leftovers(tmp_path / "out")


def test_intrinsics_on_the_command_line_are_pixels(tmp_path, checkpoint, capsys):
    """--intrinsics in pixels and the same camera as a calib file give the same point cloud; the old
    normalised form (all four <= 2) still reads as before."""
    from dipe.apps.predict import K_norm_from_calib, K_norm_from_intrinsics
    from dipe.data.calib import write_calib

    png = _image(tmp_path / "a.png", 80, 50)
    write_calib(tmp_path / "calib.txt", np.array([[70.0, 0, 39.5], [0, 72.0, 24.5], [0, 0, 1]]))
    np.testing.assert_allclose(
        K_norm_from_intrinsics([70, 72, 39.5, 24.5], 80, 50), K_norm_from_calib(tmp_path / "calib.txt", 80, 50),
        atol=1e-6,
    )
    np.testing.assert_allclose(K_norm_from_intrinsics([0.58, 1.92, 0.5, 0.5], 80, 50), default_K_norm())
    outs = []
    for flags in (["--intrinsics", "70", "72", "39.5", "24.5"], ["--calib", str(tmp_path / "calib.txt")]):
        out = tmp_path / f"out{len(outs)}"
        rc = main(["predict", str(png), "--checkpoint", str(checkpoint), "--out", str(out), "--pointcloud",
                   "--no-progress", *flags])
        assert rc == 0, capsys.readouterr().err
        outs.append(read_ply(out / "a_points.ply")[0])
    np.testing.assert_allclose(outs[0], outs[1], rtol=1e-5)
    _image(tmp_path / "b.png", 81, 50)
    rc = main(["predict", str(png), str(tmp_path / "b.png"), "--checkpoint", str(checkpoint), "--out",
               str(tmp_path / "o"), "--intrinsics", "70", "72", "39.5", "24.5"])
    assert rc == 2 and "one frame size" in capsys.readouterr().err


def test_predict_takes_the_input_size_as_an_override(tmp_path, checkpoint, capsys):
    """The one override syntax: --data.height/--data.width run the network at another size (the override
    may come before the inputs); keys the weights fix are refused by name, typos get a suggestion."""
    from dipe.inference import DepthEstimator

    png = _image(tmp_path / "a.png", 123, 77)
    rc = main(["predict", "--data.height", "128", str(png), "--data.width=160", "--checkpoint", str(checkpoint),
               "--out", str(tmp_path / "out"), "--no-progress"])
    assert rc == 0, capsys.readouterr().err
    big = DepthEstimator.from_checkpoint(checkpoint, device="cpu", overrides={"data.height": 128, "data.width": 160})
    assert (big.height, big.width) == (128, 160)
    np.testing.assert_allclose(np.load(tmp_path / "out" / "a_depth.npy"), big.predict(Image.open(png)).depth, rtol=1e-5)
    refused = (("--model.num_layers", "cannot be overridden"), ("--data.heigth", "did you mean --data.height"))
    for flag, match in refused:
        rc = main(["predict", str(png), "--checkpoint", str(checkpoint), "--out", str(tmp_path / "o"), flag, "50"])
        err = capsys.readouterr().err
        assert rc == 2 and match in err and flag[2:] in err
    assert not (tmp_path / "o").exists()


def test_predict_help_names_exactly_the_overrides_a_trained_model_takes(capsys):
    from dipe.inference import INFERENCE_OVERRIDES

    with pytest.raises(SystemExit):
        main(["predict", "--help"])
    text = capsys.readouterr().out.replace("\n", " ")
    named = {w.strip(".,()") for w in text.split() if w.startswith("--") and "." in w}
    assert {n for n in named if n.split(".")[0] in ("--data", "--objective", "--model")} == {
        f"--{k}" for k in INFERENCE_OVERRIDES
    }
