"""The two-view part of the data check: a parked camera watching traffic is told from a moving camera, which
grey-level change alone cannot do."""

from __future__ import annotations

import json

import numpy as np
import pytest
from test_video_fixtures import write_video

pytest.importorskip("cv2")

from dipe.cli import main  # noqa: E402
from dipe.data.check import check_data  # noqa: E402
from dipe.data.check_geometry import geometry_check, reduce_frame  # noqa: E402

H, W = 192, 320


def _texture(seed: int, h: int, w: int) -> np.ndarray:
    from PIL import Image

    rng = np.random.default_rng(seed)
    small = rng.uniform(0, 255, (h // 4, w // 4)).astype(np.uint8)
    return np.asarray(Image.fromarray(small).resize((w, h), Image.BICUBIC))


def parked_camera_with_traffic(n: int = 24) -> list[np.ndarray]:
    """A still street (the background never moves) and two cars crossing it, 8 and 5 pixels a frame:
    the image changes every frame, the camera never moves."""
    street = _texture(0, H, W)
    car_a, car_b = _texture(1, 50, 90), _texture(2, 40, 70)
    frames = []
    for i in range(n):
        f = street.copy()
        xa = (8 * i) % (W - 90)
        f[110:160, xa : xa + 90] = car_a
        xb = W - 70 - (5 * i) % (W - 70)
        f[60:100, xb : xb + 70] = car_b
        frames.append(np.repeat(f[..., None], 3, axis=2))
    return frames


def test_a_parked_camera_watching_traffic_is_unusable_with_the_reason(tmp_path, capsys):
    clip = write_video(tmp_path / "parked.mp4", parked_camera_with_traffic())
    report = check_data(clip, options={"fov": 70})
    s = report.sequences[0]
    assert s.static_share < 0.9  # grey levels alone see a moving image ...
    assert s.geometry is not None and s.geometry.still_share > 0.9  # ... geometry sees a still camera
    assert not report.ok
    errors = [f.message for f in s.findings if f.level == "error"]
    assert any("the camera stands still and only the scene moves" in m for m in errors)
    assert main(["check", str(clip), "--data.options.fov", "70", "--out", str(tmp_path / "r")]) == 1
    out = capsys.readouterr().out
    assert "the camera stands still" in out and "Two-view geometry" in out
    saved = json.loads((tmp_path / "r" / "check.json").read_text())["sequences"][0]["geometry"]
    assert saved["pairs"] == 23 and saved["still"] >= 21
    assert (tmp_path / "r" / "trajectory.png").stat().st_size > 0


def test_without_geometry_the_same_clip_passes_the_grey_level_check(tmp_path):
    clip = write_video(tmp_path / "parked.mp4", parked_camera_with_traffic())
    report = check_data(clip, options={"fov": 70}, geometry=False)
    assert report.ok and report.sequences[0].geometry is None


def test_the_real_kitti_clip_moves_and_turns(shared):
    from dipe.two_view import read_grey

    images = sorted(shared("kitti_odom_sample", "sequences", "07", "image_0").glob("*.png"))[:30]
    K = np.array([[707.0912, 0, 601.8873], [0, 707.0912, 183.1104], [0, 0, 1]])
    g = geometry_check((read_grey(p) for p in images), K)
    assert g.pairs == 29 and g.still == 0 and g.decided == 29
    assert g.inlier_share > 0.7 and g.parallax_px > 1.0
    assert len(g.trajectory) == 30
    # Driving forward: the unit steps point along +z of the first camera.
    assert g.trajectory[-1, 2, 3] > 0.7 * 29  # forward along +z, turning (KITTI 07 bends here)


def test_reduce_frame_keeps_small_frames_and_scales_big_ones():
    small, f = reduce_frame(np.zeros((100, 200), np.uint8))
    assert small.shape == (100, 200) and f == 1.0
    big, f = reduce_frame(np.zeros((370, 1226, 3), np.uint8))
    assert big.shape == (193, 640) and f == pytest.approx(640 / 1226)


def test_the_benchmark_renders_a_parked_camera_that_the_check_refuses(tmp_path, capsys):
    """``synth.ego_motion: parked``: the camera never moves while the traffic passes, and ``dipe check`` on
    the rendered frames exits 1 with the reason, although the picture changes every frame."""
    from dipe.synth import SynthConfig, generate

    config = SynthConfig.preset(
        "tiny", width=320, height=96, train_sequences=1, val_sequences=0, test_sequences=0,
        train_frames=24, ego_motion="parked", traffic=4.0,
    )  # fmt: skip
    out = generate(tmp_path / "parked", config, progress=False)
    seq = out / "train" / "000"
    poses = np.loadtxt(seq / "poses.txt").reshape(-1, 3, 4)
    assert np.array_equal(poses, np.broadcast_to(poses[0], poses.shape))  # one pose for every frame
    stats = json.loads((out / "dataset.json").read_text())["motion_statistics"]["train"]["000"]
    assert stats["speed_mean"] == 0.0 and stats["stopped_share"] == 1.0
    from PIL import Image

    movers = np.stack([np.asarray(Image.open(f)) > 0 for f in sorted((seq / "motion").glob("*.png"))])
    assert movers.any(axis=(1, 2)).mean() > 0.5  # traffic in most frames ...
    assert (movers[1:] != movers[:-1]).any(axis=(1, 2)).mean() > 0.5  # ... and it moves
    assert main(["check", str(out), "--out", str(tmp_path / "r")]) == 1
    printed = capsys.readouterr().out
    assert "the camera stands still and only the scene moves" in printed
    saved = json.loads((tmp_path / "r" / "check.json").read_text())["sequences"][0]
    assert saved["geometry"]["pairs"] == 23 and saved["geometry"]["still"] == 23
    assert saved["static_share"] < 0.9  # grey levels alone see the traffic move: without the geometry it passes
    assert check_data(out, geometry=False).ok
