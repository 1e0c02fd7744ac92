"""Metric scale from the camera height: exact on a ray-cast road, robust to boxes and noise, scale-free."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import shared_data

from dipe.scale import camera_height_scale, fit_ground_plane

H, W = 96, 320
K = np.array([[0.58 * W, 0, 0.5 * W], [0, 1.92 * H, 0.5 * H], [0, 0, 1.0]])


def _rot_x(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def render_road(height: float = 1.65, pitch_deg: float = 0.0, boxes=(), far: float = 80.0) -> np.ndarray:
    """Depth ``[H, W]`` of a flat road ``height`` below a camera pitched by ``pitch_deg``, plus
    axis-aligned boxes ``(xmin, xmax, ymin, ymax, zmin, zmax)`` in road coordinates (y down, road at 0).

    Rays that hit nothing get depth ``far`` (the sky is a far wall: an honest outlier for the fit)."""
    v, u = np.meshgrid(np.arange(H) + 0.5, np.arange(W) + 0.5, indexing="ij")
    rays_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)  # z = 1
    R = _rot_x(math.radians(pitch_deg))  # camera -> road-aligned frame
    rays = rays_cam @ R.T
    origin = np.array([0.0, -height, 0.0])  # camera above the road (road plane y = 0, y down)
    t = np.full((H, W), np.inf)
    down = rays[..., 1] > 1e-9
    t[down] = -origin[1] / rays[..., 1][down]
    for xmin, xmax, ymin, ymax, zmin, zmax in boxes:
        lo = (np.array([xmin, ymin, zmin]) - origin) / np.where(rays == 0, 1e-12, rays)
        hi = (np.array([xmax, ymax, zmax]) - origin) / np.where(rays == 0, 1e-12, rays)
        t_near = np.minimum(lo, hi).max(-1)
        t_far = np.maximum(lo, hi).min(-1)
        hit = (t_near <= t_far) & (t_near > 0)
        t = np.where(hit & (t_near < t), t_near, t)
    return np.minimum(t, far)  # rays_cam have z = 1, so t is the depth


CARS = [
    (-1.0, 1.0, -1.5, 0.0, 8.0, 12.0),
    (2.0, 4.0, -1.5, 0.0, 6.0, 10.0),
    (-6.0, -3.0, -3.0, 0.0, 4.0, 30.0),
]


def test_flat_road_gives_exact_height():
    depth = render_road(1.65)
    scale, plane = camera_height_scale(depth, K, 1.65)
    assert scale == pytest.approx(1.0, rel=1e-6)
    assert plane.height == pytest.approx(1.65, rel=1e-6)
    assert plane.tilt_deg == pytest.approx(0.0, abs=1e-3)
    np.testing.assert_allclose(plane.normal, [0, 1, 0], atol=1e-6)


def test_pitched_camera_with_cars_and_noise_recovers_random_factors():
    """The brief's check: ground-truth depth divided by a random factor per frame; the fit recovers it."""
    rng = np.random.default_rng(3)
    errors = []
    for i in range(8):
        pitch = rng.uniform(-4, 4)
        depth = render_road(1.65, pitch, CARS[: i % 4])
        depth = depth * np.exp(rng.normal(0, 0.02, size=depth.shape))  # 2% multiplicative noise
        factor = float(np.exp(rng.uniform(math.log(0.05), math.log(20))))
        scale, plane = camera_height_scale(depth / factor, K, 1.65, seed=i)
        errors.append(abs(scale / factor - 1))
        assert plane.tilt_deg == pytest.approx(abs(pitch), abs=1.0)
    assert float(np.median(errors)) < 0.01, errors
    assert max(errors) < 0.02, errors


def test_scale_is_equivariant():
    """Doubling the depth halves the scale: the fit itself carries no units."""
    depth = render_road(1.2, 2.0, CARS[:2])
    s1, _ = camera_height_scale(depth, K, 1.65)
    s2, _ = camera_height_scale(depth * 2, K, 1.65)
    assert s2 == pytest.approx(s1 / 2, rel=1e-6)
    assert s1 == pytest.approx(1.65 / 1.2, rel=1e-3)


def test_wall_is_not_a_road():
    """A fronto-parallel wall filling the lower image has a horizontal normal: rejected, not fitted."""
    wall = np.full((H, W), 5.0)
    with pytest.raises(ValueError, match="road"):
        camera_height_scale(wall, K, 1.65)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(camera_height=0.0), "camera height"),
        (dict(camera_height=float("nan")), "camera height"),
        (dict(K=np.zeros((3, 3))), "focal"),
        (dict(depth=np.zeros((2, H, W))), "shape"),
        (dict(rows=0.0), "rows"),
    ],
)
def test_bad_input_is_named(kwargs, match):
    args = dict(depth=render_road(), K=K, camera_height=1.65) | kwargs
    with pytest.raises(ValueError, match=match):
        camera_height_scale(**args)


def test_nan_depth_is_an_error():
    depth = render_road()
    depth[-1, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        camera_height_scale(depth, K, 1.65)


def test_too_few_points():
    with pytest.raises(ValueError, match="too few"):
        fit_ground_plane(np.ones((5, 3)))


def test_synthetic_benchmark_ground_truth_divided_by_random_factors():
    """On ``dipe.synth`` test frames (camera 1.65 m, kerbs, pavements, parked and moving cars) the fit
    recovers a random per-frame factor from the ground-truth depth: median error under 5% (the brief),
    in practice under 1% (the rest is the generator's +-1 cm camera-height wobble)."""
    synth = pytest.importorskip("dipe.synth")
    config = synth.SynthConfig.preset("tiny")
    K_synth = synth.intrinsics(config)
    rng = np.random.default_rng(0)
    errors = []
    for frame in synth.render_sequence(config, "test", 0):
        factor = float(np.exp(rng.uniform(math.log(0.1), math.log(10))))
        # sky has depth 0: dropped by the fit
        scale, _ = camera_height_scale(frame.depth / factor, K_synth, config.camera_height)
        errors.append(abs(scale / factor - 1))
    assert len(errors) == config.test_frames
    assert float(np.median(errors)) < 0.01, errors


def test_real_kitti_velodyne_gives_the_known_camera_height():
    """Real data: Velodyne ground truth projected into KITTI camera 2 (sparse; empty pixels dropped) puts
    the road 1.65 m (KITTI's published camera height) below the camera, within 3%."""
    import torch

    from dipe.data.ground_truth import project_velodyne, read_raw_calib, read_velodyne, velodyne_path
    from dipe.geometry import intrinsics_from_integer_centres

    day = shared_data("kitti_raw_sample", "2011_09_26")
    calib = read_raw_calib(day)
    width, height = calib.image_size[2]
    K_cam2 = intrinsics_from_integer_centres(torch.from_numpy(calib.P_rect[2][:, :3].copy())).numpy()
    heights = []
    for frame in (0, 18, 39):
        scan = read_velodyne(velodyne_path(day, "2011_09_26_drive_sample_sync", frame))
        depth = project_velodyne(scan, calib.velo_to_image(2), width, height)
        scale, plane = camera_height_scale(depth, K_cam2, 1.65)
        assert scale == pytest.approx(1.65 / plane.height)
        heights.append(plane.height)
    assert all(h == pytest.approx(1.65, rel=0.03) for h in heights), heights
