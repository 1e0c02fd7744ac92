"""Classical two-view geometry: known motions on made images, marked failures, the reference's ATE on the
real KITTI 07 clip, and the one line when OpenCV is missing."""

from __future__ import annotations

import builtins

import numpy as np
import pytest
from conftest import shared_data

pytest.importorskip("cv2")

from dipe.evaluation.pose import evaluate_pose, reference_snippet_ates  # noqa: E402
from dipe.evaluation.two_view_reference import (  # noqa: E402
    TWO_VIEW,
    K_pixels_from_norm,
    two_view_pairs,
    two_view_snippet_ates,
)
from dipe.two_view import PairGeometry, TwoViewConfig, TwoViewUnavailable, pair_geometry, require_cv2  # noqa: E402

H, W = 240, 320
K = np.array([[200.0, 0, W / 2 - 0.5], [0, 200.0, H / 2 - 0.5], [0, 0, 1]])


def _texture(seed: int = 0, h: int = H, w: int = W) -> np.ndarray:
    """Smooth random blobs: corners everywhere, and Lucas-Kanade's gradients."""
    import cv2

    rng = np.random.default_rng(seed)
    noise = rng.uniform(0, 255, (h // 4, w // 4)).astype(np.float32)
    return cv2.resize(noise, (w, h), interpolation=cv2.INTER_CUBIC).clip(0, 255).astype(np.uint8)


def _render(points_world: np.ndarray, values: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Splat coloured 3D points (camera-a frame) into camera b, ``x_b = R x_a + t``, nearest first."""
    import cv2

    x = points_world @ R.T + t
    z = x[:, 2]
    u = K[0, 0] * x[:, 0] / z + K[0, 2]
    v = K[1, 1] * x[:, 1] / z + K[1, 2]
    img = np.zeros((H, W), np.float32)
    order = np.argsort(-z)
    ui, vi = np.round(u[order]).astype(int), np.round(v[order]).astype(int)
    ok = (ui >= 0) & (ui < W) & (vi >= 0) & (vi < H)
    img[vi[ok], ui[ok]] = values[order][ok]
    return cv2.GaussianBlur(img, (5, 5), 1.2).clip(0, 255).astype(np.uint8)


def _scene(seed: int = 0):
    """A dense cloud on three planes at 4, 7 and 12 m, coloured by a smooth texture (depth varies, so
    the essential matrix is well posed)."""
    tex = _texture(seed, 4 * H, 4 * W)
    vs, us = np.mgrid[0 : 4 * H, 0 : 4 * W]
    u, v = us.reshape(-1) / 4.0, vs.reshape(-1) / 4.0
    Z = np.where(u < W / 3, 4.0, np.where(u < 2 * W / 3, 7.0, 12.0))
    X = (u - K[0, 2]) / K[0, 0] * Z
    Y = (v - K[1, 2]) / K[1, 1] * Z
    return np.c_[X, Y, Z], tex.reshape(-1).astype(np.float32)


def _rot_y(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


def test_a_known_motion_is_recovered_with_a_unit_translation():
    points, values = _scene()
    a = _render(points, values, np.eye(3), np.zeros(3))
    # The camera moves 0.3 m forward and 0.1 m right and turns 2 degrees: points of camera a in
    # camera b are x_b = R x_a + t with t = -R c (c the centre of b in a's frame).
    R = _rot_y(2.0)
    c = np.array([0.1, 0.0, 0.3])
    t = -R @ c
    b = _render(points, values, R, t)
    pair = pair_geometry(a, b, K)
    assert pair.ok, pair.reason
    assert pair.rotation_deg == pytest.approx(2.0, abs=0.3)
    assert np.linalg.norm(pair.T[:3, 3]) == pytest.approx(1.0)
    direction = t / np.linalg.norm(t)
    assert float(pair.T[:3, 3] @ direction) > 0.98
    assert pair.inlier_share > 0.5 and pair.parallax_px > 1.0


@pytest.mark.parametrize("estimator", ["magsac", "ransac"])
def test_both_estimators_recover_a_known_motion_and_a_strided_K_reads_as_the_same_K(estimator):
    points, values = _scene(3)
    R, c = _rot_y(-1.5), np.array([-0.05, 0.0, 0.4])
    a, b = _render(points, values, np.eye(3), np.zeros(3)), _render(points, values, R, -R @ c)
    config = TwoViewConfig(estimator=estimator)
    pair = pair_geometry(a, b, K, config)
    assert pair.ok, pair.reason
    assert pair.rotation_deg == pytest.approx(1.5, abs=0.3)
    assert float(pair.T[:3, 3] @ (-R @ c) / np.linalg.norm(c)) > 0.98
    # K as the left 3x3 of a 3x4 projection (a strided view): MAGSAC++ once found no matrix at all on it.
    P = np.concatenate([K, np.zeros((3, 1))], axis=1)
    strided = pair_geometry(a, b, P[:, :3], config)
    assert strided.ok and np.allclose(strided.T, pair.T, atol=1e-6)


def test_identical_frames_are_marked_no_parallax_not_zero_motion():
    a = _texture(1)
    pair = pair_geometry(a, a.copy(), K)
    assert not pair.ok and pair.reason.startswith("no parallax")
    assert np.array_equal(pair.T, np.eye(4))


def test_a_camera_that_only_rotates_is_marked_pure_rotation():
    import cv2

    a = _texture(2)
    Hinf = K @ _rot_y(3.0) @ np.linalg.inv(K)
    b = cv2.warpPerspective(a, Hinf, (W, H), flags=cv2.INTER_LINEAR)
    pair = pair_geometry(a, b, K)
    assert not pair.ok and pair.reason.startswith("pure rotation"), pair.reason


def test_a_blank_frame_is_marked_too_few_tracks():
    blank = np.full((H, W), 128, np.uint8)
    pair = pair_geometry(blank, blank, K)
    assert not pair.ok and pair.reason.startswith("too few tracks") and pair.tracks == 0


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="intrinsics"):
        pair_geometry(_texture(), _texture(), np.eye(2))
    with pytest.raises(ValueError, match="different sizes"):
        pair_geometry(_texture(), _texture(h=H // 2), K)
    with pytest.raises(ValueError, match="max_corners"):
        TwoViewConfig(max_corners=0)
    with pytest.raises(ValueError, match="estimator.*'lmeds'"):
        TwoViewConfig(estimator="lmeds")


def test_opencv_missing_is_one_line_saying_what_is_skipped(monkeypatch, capsys):
    frames = [_texture(), _texture()]
    real_import = builtins.__import__

    def no_cv2(name, *args, **kwargs):
        if name == "cv2":
            raise ImportError("no cv2")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_cv2)
    with pytest.raises(TwoViewUnavailable, match="opencv-python-headless"):
        require_cv2()
    assert two_view_pairs(frames, K) is None
    line = capsys.readouterr().out.strip()
    assert "\n" not in line and "two-view reference is skipped" in line and "pip install" in line


def _pair(ok: bool, forward: float = 1.0, reason: str = "") -> PairGeometry:
    T = np.eye(4)
    if ok:
        T[2, 3] = -forward  # driving forward: points come closer
    return PairGeometry(ok, reason, T, 100, 90 if ok else 0, 0.9, 0.0, 2.0, 2.0)


def test_snippets_with_an_undecided_pair_are_skipped_and_counted():
    N = 9
    gt = np.tile(np.eye(4), (N, 1, 1))
    gt[:, 2, 3] = np.arange(N) * 0.8  # straight ahead at 0.8 m per frame
    pairs = [_pair(True) for _ in range(N - 1)]
    pairs[5] = _pair(False, reason="no parallax (median parallax 0.10 px)")
    score = two_view_snippet_ates(gt, pairs, 5)
    # Snippets k = 0..4 (frames k..k+4); pair 5 is in snippets 2, 3, 4.
    assert score.total == 5 and score.snippets == 2 and list(score.kept) == [True, True, False, False, False]
    assert score.mean == pytest.approx(0.0, abs=1e-12)  # unit steps, one scale per snippet: exact
    assert score.failed_pairs == [(5, "no parallax (median parallax 0.10 px)")]
    assert score.failure_counts() == {"no parallax": 1}
    assert "2 of 5 snippets" in score.note() and "1 no parallax" in score.note()
    with pytest.raises(ValueError, match="need 8"):
        two_view_snippet_ates(gt, pairs[:-1] + pairs, 5)


def test_the_pose_report_carries_the_reference_and_the_network_on_its_snippets():
    N = 9
    gt = np.tile(np.eye(4), (N, 1, 1))
    gt[:, 2, 3] = np.arange(N) * 0.8
    pairs = [_pair(True) for _ in range(N - 1)]
    pairs[0] = _pair(False, reason="too few tracks (3 < 30)")
    import torch

    def still(frames, offsets):  # a network that predicts no motion at all
        return torch.eye(4, dtype=torch.float64).repeat(frames.shape[0], len(offsets) - 1, 1, 1)

    frames = [torch.zeros(3, 4, 4) for _ in range(N)]
    report = evaluate_pose(still, frames, gt, plot=False, two_view=pairs)
    assert report.references[TWO_VIEW][0] == pytest.approx(0.0, abs=1e-12)
    assert report.references["zero motion"] == pytest.approx(reference_snippet_ates(gt)["zero motion"])
    assert report.two_view["snippets"] == 4 and report.two_view["total"] == 5
    assert report.ate_on_two_view_snippets == pytest.approx(report.references["zero motion"][0])
    text = report.markdown()
    assert "two-view geometry" in text and "4 of 5 snippets" in text and "1 too few tracks" in text


def test_pixel_intrinsics_from_normalised_move_the_centre_by_half_a_pixel():
    K_norm = np.array([[0.5, 0, 0.5], [0, 1.0, 0.5], [0, 0, 1]])
    K = K_pixels_from_norm(K_norm, 200, 100)
    assert np.allclose(K, [[100, 0, 99.5], [0, 100, 49.5], [0, 0, 1]])


@pytest.mark.slow
def test_two_view_geometry_beats_constant_velocity_on_the_real_kitti_07_clip():
    root = shared_data("kitti_odom_sample")
    from dipe.data.calib import read_poses

    images = sorted((root / "sequences" / "07" / "image_0").glob("*.png"))[:40]
    P0 = np.array([float(x) for x in (root / "sequences" / "07" / "calib.txt").read_text().split("\n")[0].split()[1:]])
    gt = read_poses(root / "poses" / "07.txt")[: len(images)]
    pairs = two_view_pairs(images, P0.reshape(3, 4)[:, :3])
    score = two_view_snippet_ates(gt, pairs, 5)
    cv = reference_snippet_ates(gt, 5)["constant velocity"][0]
    assert score.snippets == score.total == 36
    assert score.mean < 0.02 and score.mean < cv / 2
