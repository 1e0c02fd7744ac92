"""Augmentation: one jitter for all frames of a sample, to the networks only; exact flips."""

from __future__ import annotations

import torch

from dipe.data.augment import (
    AugmentedDataset,
    DrawKey,
    JitterParams,
    apply_jitter,
    augment_sample,
    flip_sample,
)
from dipe.data.sample import Sample, collate
from dipe.geometry import axis_angle_to_matrix


def _sample(seed: int = 0) -> Sample:
    g = torch.Generator().manual_seed(seed)
    K = torch.tensor([[0.6, 0.0, 0.45], [0.0, 1.9, 0.52], [0.0, 0.0, 1.0]])
    poses = torch.eye(4).repeat(3, 1, 1)
    poses[:, :3, :3] = axis_angle_to_matrix(torch.randn(3, 3, generator=g) * 0.1)
    poses[:, :3, 3] = torch.randn(3, 3, generator=g)
    return Sample(
        frames=torch.rand(3, 3, 8, 12, generator=g),
        offsets=(0, -1, 1),
        K_norm=K,
        depth=torch.rand(1, 8, 12, generator=g) + 1,
        poses=poses,
        name="s",
    )


def test_jitter_is_shared_by_all_frames_and_leaves_frames_alone():
    s = _sample()
    p = JitterParams(brightness=1.15, contrast=0.85, saturation=1.2, hue=0.05, order=(3, 1, 0, 2))
    joint = apply_jitter(s.frames, p)
    one_by_one = torch.stack([apply_jitter(f[None], p)[0] for f in s.frames])
    assert torch.allclose(joint, one_by_one, atol=1e-6)
    assert (joint - s.frames).abs().mean() > 0.01 and joint.min() >= 0 and joint.max() <= 1
    out = augment_sample(s, torch.Generator().manual_seed(3), jitter_prob=1.0, flip_prob=0.0)
    assert torch.equal(out.frames, s.frames) and not torch.equal(out.frames_aug, s.frames)
    # every frame got the same brightness: the ratio of two frames' means moves together
    none = augment_sample(s, torch.Generator().manual_seed(3), jitter_prob=0.0, flip_prob=0.0)
    assert torch.equal(none.frames_aug, s.frames) and torch.equal(none.K_norm, s.K_norm)


def test_flip_is_exact_and_an_involution():
    s = _sample()
    f = flip_sample(s.with_(frames_aug=s.frames * 0.5))
    assert torch.equal(f.frames[..., 0], s.frames[..., -1]) and torch.equal(f.depth[..., 0], s.depth[..., -1])
    assert torch.equal(f.frames_aug, f.frames * 0.5)
    assert torch.isclose(f.K_norm[0, 2], torch.tensor(1 - 0.45)) and f.K_norm[1, 2] == s.K_norm[1, 2]
    R = f.poses[:, :3, :3]
    assert torch.allclose(torch.linalg.det(R), torch.ones(3), atol=1e-5)  # still rotations
    assert torch.allclose(R @ R.transpose(-1, -2), torch.eye(3).expand(3, 3, 3), atol=1e-5)
    assert torch.allclose(f.poses[:, 0, 3], -s.poses[:, 0, 3])  # x translation mirrored
    back = flip_sample(f)
    for a, b in (
        (back.frames, s.frames),
        (back.K_norm, s.K_norm),
        (back.poses, s.poses),
        (back.depth, s.depth),
    ):
        assert torch.allclose(a, b, atol=1e-6)


def test_flip_mirrors_the_teacher_poses_as_it_mirrors_the_cameras():
    # The teacher's T_{target->source} are relative poses of the sample's cameras: after a flip they must
    # be the relative poses of the flipped cameras, or a flipped sample's prior turns the wrong way.
    s = _sample(1)
    P = s.poses.double()

    def relative(P):
        T = torch.stack([torch.linalg.inv(P[i]) @ P[0] for i in (1, 2)])
        T[:, :3, 3] /= T[:, :3, 3].norm(dim=-1, keepdim=True)
        return T

    s = s.with_(teacher_T=relative(P).float(), teacher_valid=torch.tensor([True, False]))
    f = flip_sample(s)
    assert torch.allclose(f.teacher_T.double(), relative(f.poses.double()), atol=1e-5)
    # A yaw of +a becomes -a and a step to the right one to the left; the validity does not change.
    assert torch.allclose(f.teacher_T[:, 0, 2], -s.teacher_T[:, 0, 2], atol=1e-6)
    assert torch.allclose(f.teacher_T[:, 0, 3], -s.teacher_T[:, 0, 3], atol=1e-6)
    assert torch.equal(f.teacher_valid, s.teacher_valid)
    assert torch.allclose(flip_sample(f).teacher_T, s.teacher_T, atol=1e-6)


class _Fixed(torch.utils.data.Dataset):
    def __len__(self):
        return 4

    def __getitem__(self, i):
        return _sample(i)


def test_augmented_dataset_is_a_function_of_seed_epoch_index():
    ds = AugmentedDataset(_Fixed(), seed=7)
    a, b = ds[DrawKey(2, 5)], ds[DrawKey(2, 5)]
    assert torch.equal(a.frames_aug, b.frames_aug) and torch.equal(a.K_norm, b.K_norm)
    outcomes = {
        (
            bool(torch.equal(ds[DrawKey(1, e)].frames_aug, ds[DrawKey(1, e)].frames)),
            float(ds[DrawKey(1, e)].K_norm[0, 2]),
        )
        for e in range(16)
    }
    assert len(outcomes) == 4  # jitter x flip: all four combinations occur over epochs
    batch = collate([ds[DrawKey(i, 0)] for i in range(4)])
    assert batch.frames_aug is not None and batch.frames_aug.shape == batch.frames.shape


def _ramp_sample(H: int = 24, W: int = 40) -> Sample:
    """Frames whose channels are the pixel centres' normalised u, v and u * v: known values at any point."""
    v, u = torch.meshgrid((torch.arange(H) + 0.5) / H, (torch.arange(W) + 0.5) / W, indexing="ij")
    frame = torch.stack([u, v, u * v])
    K = torch.tensor([[0.6, 0.0, 0.45], [0.0, 1.9, 0.52], [0.0, 0.0, 1.0]])
    uv = torch.tensor([[0.1, 0.1], [0.5, 0.5], [0.95, 0.4]])
    return Sample(
        frames=frame.expand(3, 3, H, W).clone(),
        offsets=(0, -1, 1),
        K_norm=K,
        depth=torch.arange(2 * H * 2 * W, dtype=torch.float32).reshape(1, 2 * H, 2 * W) + 1,
        poses=torch.eye(4).repeat(3, 1, 1),
        motion=(torch.arange(H * W) % 4).to(torch.uint8).reshape(1, H, W),
        sparse_uv=uv,
        sparse_depth=torch.ones(3),
        sparse_valid=torch.tensor([True, True, False]),
    )


def test_crop_intrinsics_agree_with_the_pixels_they_describe():
    from dipe.data.augment import CropBox, crop_sample

    s = _ramp_sample()
    box = CropBox(top=4, left=8, h=16, w=24, height=24, width=40)
    c = crop_sample(s, box)
    assert c.frames.shape == s.frames.shape and c.depth.shape == s.depth.shape
    # a 3-D point seen through both intrinsics: its cropped-image position holds the colour the original had
    X = torch.tensor([0.7, -0.3, 5.0])
    p, q = s.K_norm @ X, c.K_norm @ X
    u, v = float(p[0] / p[2]), float(p[1] / p[2])
    u2, v2 = float(q[0] / q[2]), float(q[1] / q[2])
    assert abs(u2 - (u - 8 / 40) / (24 / 40)) < 1e-6 and abs(v2 - (v - 4 / 24) / (16 / 24)) < 1e-6
    # the ramp is linear, so bilinear upsampling is exact away from the border: pixel (i, j) of the crop
    # holds the original u, v of the point it maps from
    i, j = 10, 20
    uc, vc = (j + 0.5) / 40, (i + 0.5) / 24
    assert abs(float(c.frames[0, 0, i, j]) - (8 / 40 + uc * 24 / 40)) < 1e-4
    assert abs(float(c.frames[0, 1, i, j]) - (4 / 24 + vc * 16 / 24)) < 1e-4
    # poses are the camera's and do not change; nearest-neighbour depth keeps only values it had
    assert torch.equal(c.poses, s.poses)
    assert set(c.depth.unique().tolist()) <= set(s.depth.unique().tolist())
    assert c.motion.dtype == torch.uint8 and c.motion.shape == s.motion.shape
    assert torch.equal(c.motion[0, 0, 0], s.motion[0, 4, 8])  # the window's first label, not a blend
    # sparse points follow the crop; one outside it is dropped, one invalid stays invalid
    assert torch.allclose(c.sparse_uv[1], torch.tensor([(0.5 - 0.2) / 0.6, (0.5 - 4 / 24) / (16 / 24)]))
    assert c.sparse_valid.tolist() == [False, True, False]
    # the whole image is no crop at all
    assert crop_sample(s, CropBox(0, 0, 24, 40, 24, 40)) is s


def test_crop_is_checked_and_drawn_inside_the_image():
    import pytest

    from dipe.data.augment import CropBox, crop_sample, draw_crop

    with pytest.raises(ValueError, match="inside"):
        CropBox(top=10, left=0, h=20, w=40, height=24, width=40)
    with pytest.raises(ValueError, match="24x40"):
        crop_sample(_ramp_sample(), CropBox(0, 0, 8, 8, 12, 12))
    g = torch.Generator().manual_seed(0)
    boxes = [draw_crop(g, 96, 320, 1.25) for _ in range(200)]
    assert all(77 <= b.h <= 96 and 256 <= b.w <= 320 for b in boxes)  # 1/s of each side, s in [1, 1.25]
    assert len({(b.top, b.left) for b in boxes}) > 100  # placed at random
    assert max(b.h for b in boxes) - min(b.h for b in boxes) > 10


def test_zoom_off_draws_as_before_and_on_changes_the_intrinsics():
    s = _ramp_sample()
    g_old, g_new = torch.Generator().manual_seed(4), torch.Generator().manual_seed(4)
    old = augment_sample(s, g_old, jitter_prob=0.5, flip_prob=0.5)
    new = augment_sample(s, g_new, jitter_prob=0.5, flip_prob=0.5, crop_prob=0.0, crop_scale=2.0)
    assert torch.equal(old.frames_aug, new.frames_aug) and torch.equal(g_old.get_state(), g_new.get_state())
    zoomed = augment_sample(s, torch.Generator().manual_seed(4), jitter_prob=0.0, flip_prob=0.0,
                            crop_prob=1.0, crop_scale=2.0)
    assert zoomed.K_norm[0, 0] > s.K_norm[0, 0] and zoomed.K_norm[1, 1] > s.K_norm[1, 1]
    # the same factor on both axes (up to whole pixels): a zoom, not a stretch
    fx, fy = float(zoomed.K_norm[0, 0] / s.K_norm[0, 0]), float(zoomed.K_norm[1, 1] / s.K_norm[1, 1])
    assert abs(fx - fy) < 0.1
