"""KITTI raw: a fixture in the real file formats with a Velodyne scan whose projections are known,
and the real sample in ../shared/data/kitti_raw_sample (skipped when absent)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import shared_data
from PIL import Image

from dipe.cli import main
from dipe.data.ground_truth import (
    load_ground_truth,
    project_velodyne,
    read_raw_calib,
    read_velodyne,
)
from dipe.data.kitti import KittiRawDataset
from dipe.data.splits import SplitEntry, write_split

DATE, DRIVE = "2011_01_01", "2011_01_01_drive_0001_sync"
W, H, F, CX, CY = 64, 24, 50.0, 31.5, 11.5  # integer-centre principal point: the image centre


def _cam_to_velo(x, y, z):
    """KITTI's axes: camera x right, y down, z forward = Velodyne -y, -z, x (velo_to_cam below)."""
    return (z, -x, -y)


def _pixel_to_velo(u: float, v: float, depth: float):
    return _cam_to_velo((u - CX) * depth / F, (v - CY) * depth / F, depth)


def _write_fixture(root, frames=(0, 1, 2, 3), ext="png"):
    date = root / DATE
    drive = date / DRIVE
    (drive / "image_02" / "data").mkdir(parents=True)
    (drive / "image_03" / "data").mkdir(parents=True)
    (drive / "velodyne_points" / "data").mkdir(parents=True)
    P2 = f"{F} 0 {CX} 0 0 {F} {CY} 0 0 0 1 0"
    P3 = f"{F} 0 {CX} -27 0 {F} {CY} 0 0 0 1 0"  # right camera 0.54 m to the right
    (date / "calib_cam_to_cam.txt").write_text(
        "calib_time: 09-Jan-2012 13:57:47\n"
        f"S_rect_00: {W} {H}\nR_rect_00: 1 0 0 0 1 0 0 0 1\nP_rect_00: {P2}\n"
        f"S_rect_02: {W} {H}\nP_rect_02: {P2}\nS_rect_03: {W} {H}\nP_rect_03: {P3}\n"
    )
    (date / "calib_velo_to_cam.txt").write_text(
        "calib_time: 15-Mar-2012 11:37:16\nR: 0 -1 0 0 0 -1 1 0 0\nT: 0 0 0\n"
    )
    rng = np.random.default_rng(0)
    for f in frames:
        for cam in ("image_02", "image_03"):
            Image.fromarray(rng.integers(0, 255, (H, W, 3), dtype=np.uint8)).save(
                drive / cam / "data" / f"{f:010d}.{ext}"
            )
    points = np.array(
        [
            [*_pixel_to_velo(10, 5, 7.0), 0.5],  # pixel (row 5, col 10), 7 m
            [*_pixel_to_velo(10, 5, 9.0), 0.5],  # same pixel, farther: the nearer return wins
            [*_pixel_to_velo(40.4, 20.0, 12.0), 0.5],  # rounds to column 40
            [*_pixel_to_velo(50.6, 2.0, 30.0), 0.5],  # rounds to column 51
            [*_pixel_to_velo(200.0, 5.0, 10.0), 0.5],  # outside the image
            [-5.0, 0.0, 0.0, 0.5],  # behind the scanner
        ],
        dtype=np.float32,
    )
    points.tofile(drive / "velodyne_points" / "data" / "0000000001.bin")
    split = root / "split.txt"
    write_split(split, [SplitEntry(f"{DATE}/{DRIVE}", 1, "l"), SplitEntry(f"{DATE}/{DRIVE}", 2, "r")])
    return split


def test_projection_puts_known_points_at_known_pixels(tmp_path):
    _write_fixture(tmp_path)
    calib = read_raw_calib(tmp_path / DATE)
    scan = read_velodyne(tmp_path / DATE / DRIVE / "velodyne_points" / "data" / "0000000001.bin")
    depth = project_velodyne(scan, calib.velo_to_image(2), W, H)
    assert depth.shape == (H, W)
    assert depth[5, 10] == pytest.approx(7.0)
    assert depth[20, 40] == pytest.approx(12.0)
    assert depth[2, 51] == pytest.approx(30.0)
    assert (depth > 0).sum() == 3
    legacy = project_velodyne(scan, calib.velo_to_image(2), W, H, legacy_minus_one=True)
    assert legacy[4, 9] == pytest.approx(7.0) and legacy[5, 10] == 0


def test_dataset_loads_fixture_with_intrinsics_and_ground_truth(tmp_path):
    split = _write_fixture(tmp_path)
    ds = KittiRawDataset(tmp_path, split, offsets=(0, -1, 1), depth=None)
    assert len(ds) == 2
    s = ds[0]
    assert s.frames.shape == (3, 3, H, W) and s.offsets == (0, -1, 1)
    # K_norm: fx/W, (cx + 0.5)/W, fy/H, (cy + 0.5)/H -> the principal point is exactly the centre.
    assert torch.allclose(s.K_norm, torch.tensor([[F / W, 0, 0.5], [0, F / H, 0.5], [0, 0, 1]]))
    # Resizing keeps K_norm, and the target is the frame of the split line.
    small = KittiRawDataset(tmp_path, split, offsets=(0,), height=12, width=32)[0]
    assert small.frames.shape == (1, 3, 12, 32) and torch.equal(small.K_norm, s.K_norm)
    expected = np.array(Image.open(tmp_path / DATE / DRIVE / "image_02" / "data" / "0000000001.png"))
    assert torch.allclose(s.target, torch.from_numpy(expected).permute(2, 0, 1).float() / 255)
    # The second line is the right camera, frame 2.
    r = ds[1]
    expected = np.array(Image.open(tmp_path / DATE / DRIVE / "image_03" / "data" / "0000000002.png"))
    assert torch.allclose(r.target, torch.from_numpy(expected).permute(2, 0, 1).float() / 255)
    write_split(tmp_path / "one.txt", [SplitEntry(f"{DATE}/{DRIVE}", 1, "l")])
    gt = KittiRawDataset(tmp_path, tmp_path / "one.txt", depth="velodyne")[0]
    assert gt.depth.shape == (1, H, W) and gt.depth[0, 5, 10] == pytest.approx(7.0)


def test_export_gt_cli_writes_known_depths(tmp_path):
    _write_fixture(tmp_path)
    write_split(tmp_path / "one.txt", [SplitEntry(f"{DATE}/{DRIVE}", 1, "l")])
    out = tmp_path / "gt" / "gt.npz"
    assert (
        main(
            [
                "kitti",
                "export-gt",
                "--data",
                str(tmp_path),
                "--split",
                str(tmp_path / "one.txt"),
                "--out",
                str(out),
            ]
        )
        == 0
    )
    (item,) = load_ground_truth(out)
    assert item.name == f"{DATE}/{DRIVE} 0000000001"
    assert item.depth[5, 10] == pytest.approx(7.0) and item.depth[20, 40] == pytest.approx(12.0)
    assert (item.depth > 0).sum() == 3


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda z: {**z, "rows": np.where(np.arange(len(z["rows"])) == 0, 60000, z["rows"]).astype(np.uint16)},
         "map 0 .* has a point outside its 64x24 image"),
        (lambda z: {**z, "shapes": np.full_like(z["shapes"], 10)}, "map 0 .* outside its 10x10 image"),
        (lambda z: {**z, "depths": z["depths"][:-1]}, "3 rows, 3 columns and 2 depths"),
        (lambda z: {**z, "offsets": z["offsets"] + np.array([0, 10**7])}, "offsets must rise from 0 to the 3"),
        (lambda z: {**z, "depths": np.array([7.0, np.nan, 12.0], np.float32)}, "NaN, inf or not positive"),
        (lambda z: {**z, "depths": np.array([7.0, np.inf, 12.0], np.float32)}, "NaN, inf or not positive"),
        (lambda z: {**z, "shapes": z["shapes"][:, :1]}, r"shapes \(1, 1\)"),
    ],
)
def test_an_edited_ground_truth_file_is_one_error_naming_it(tmp_path, edit, message):
    """Each edit was an IndexError, a broadcast error or a NaN scored as ground truth."""
    _write_fixture(tmp_path)
    write_split(tmp_path / "one.txt", [SplitEntry(f"{DATE}/{DRIVE}", 1, "l")])
    good = tmp_path / "gt.npz"
    assert main(["kitti", "export-gt", "--data", str(tmp_path), "--split", str(tmp_path / "one.txt"),
                 "--out", str(good)]) == 0
    with np.load(good) as z:
        arrays = dict(z)
    bad = tmp_path / "bad.npz"
    np.savez(bad, **edit(arrays))
    with pytest.raises(ValueError, match="bad.npz: .*" + message):
        load_ground_truth(bad)
    cut = tmp_path / "cut.npz"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(ValueError, match="cut.npz is not a dipe ground-truth file"):
        load_ground_truth(cut)


def test_missing_files_are_named(tmp_path, capsys):
    split = _write_fixture(tmp_path)
    # Frame 2 has no Velodyne scan.
    with pytest.raises(FileNotFoundError, match="0000000002.bin"):
        KittiRawDataset(tmp_path, split, depth="velodyne")
    # Frame 3 + offset 1 = 4 does not exist.
    write_split(tmp_path / "far.txt", [SplitEntry(f"{DATE}/{DRIVE}", 3, "l")])
    with pytest.raises(FileNotFoundError, match=r"0000000004\.png.*far\.txt:1"):
        KittiRawDataset(tmp_path, tmp_path / "far.txt")
    out = tmp_path / "x.npz"
    assert (
        main(["kitti", "export-gt", "--data", str(tmp_path), "--split", str(split), "--out", str(out)]) == 2
    )
    assert "0000000002.bin" in capsys.readouterr().err and not out.exists()
    (tmp_path / DATE / "calib_velo_to_cam.txt").unlink()
    with pytest.raises(FileNotFoundError, match="calib_velo_to_cam.txt"):
        KittiRawDataset(tmp_path, tmp_path / "far.txt", offsets=(0,), depth="velodyne")
    (tmp_path / DATE / "calib_cam_to_cam.txt").unlink()
    with pytest.raises(FileNotFoundError, match="calib_cam_to_cam.txt"):
        KittiRawDataset(tmp_path, split)


def test_bad_calibration_and_corrupt_scan(tmp_path):
    split = _write_fixture(tmp_path)
    cam = tmp_path / DATE / "calib_cam_to_cam.txt"
    cam.write_text(cam.read_text().replace(f"S_rect_02: {W} {H}", f"S_rect_02: {W + 2} {H}"))
    with pytest.raises(ValueError, match="S_rect_02"):
        KittiRawDataset(tmp_path, split)
    scan = tmp_path / DATE / DRIVE / "velodyne_points" / "data" / "0000000001.bin"
    whole = scan.read_bytes()
    # 13 bytes short leaves a float count that is a multiple of 4: only the file's size tells.
    for cut in (3, 13):
        scan.write_bytes(whole[:-cut])
        with pytest.raises(ValueError, match="0000000001.bin.*16-byte"):
            read_velodyne(scan)
    # The dataset checks every scan when it is built, naming the split line, not when it reaches one.
    cam.write_text(cam.read_text().replace(f"S_rect_02: {W + 2} {H}", f"S_rect_02: {W} {H}"))
    split = tmp_path / "one.txt"
    write_split(split, [SplitEntry(f"{DATE}/{DRIVE}", 1, "l")])
    with pytest.raises(ValueError, match=r"0000000001\.bin.*16-byte.*:1\)"):
        KittiRawDataset(tmp_path, split, offsets=(0,), depth="velodyne")
    scan.write_bytes(b"")
    with pytest.raises(ValueError, match=r"0000000001\.bin: size 0 bytes"):
        KittiRawDataset(tmp_path, split, offsets=(0,), depth="velodyne")
    scan.write_bytes(whole)
    assert len(KittiRawDataset(tmp_path, split, offsets=(0,), depth="velodyne")) > 0


def test_jpg_frames_are_detected(tmp_path):
    _write_fixture(tmp_path, ext="jpg")
    write_split(tmp_path / "one.txt", [SplitEntry(f"{DATE}/{DRIVE}", 1, "l")])
    ds = KittiRawDataset(tmp_path, tmp_path / "one.txt")
    assert ds.image_ext == "jpg" and ds[0].frames.shape == (3, 3, H, W)


# --------------------------------------------------------------------------------------------------
# Real files
# --------------------------------------------------------------------------------------------------

SAMPLE_DRIVE = "2011_09_26/2011_09_26_drive_sample_sync"


def test_real_kitti_raw_calibration_and_frames(tmp_path):
    root = shared_data("kitti_raw_sample")
    write_split(tmp_path / "s.txt", [SplitEntry(SAMPLE_DRIVE, f, "l") for f in (3, 18, 36)])
    ds = KittiRawDataset(root, tmp_path / "s.txt", height=192, width=640, depth="velodyne")
    s = ds[0]
    assert s.frames.shape == (3, 3, 192, 640) and 0.05 < s.frames.mean() < 0.95
    # P_rect_02 of 2011-09-26: fx 721.5377, cx 609.5593, fy 721.5377, cy 172.854 (integer centres), 1242x375.
    expected = torch.tensor(
        [[721.5377 / 1242, 0, 610.0593 / 1242], [0, 721.5377 / 375, 173.354 / 375], [0, 0, 1]]
    )
    assert torch.allclose(s.K_norm, expected, atol=1e-6)
    assert s.depth.shape == (1, 375, 1242)


def test_real_velodyne_ground_truth_lands_on_the_cars(tmp_path):
    root = shared_data("kitti_raw_sample")
    date = root / "2011_09_26"
    calib = read_raw_calib(date)
    M = calib.velo_to_image(2)
    W_, H_ = calib.image_size[2]
    assert (W_, H_) == (1242, 375)
    scan = read_velodyne(root / SAMPLE_DRIVE / "velodyne_points" / "data" / "0000000000.bin")
    front = scan[scan[:, 0] > 0]
    h = np.c_[front[:, :3], np.ones(len(front))] @ M.T
    u, v = h[:, 0] / h[:, 2], h[:, 1] / h[:, 2]
    in_columns = (h[:, 2] > 0) & (u >= -0.5) & (u < W_ - 0.5)
    inside = in_columns & (v >= -0.5) & (v < H_ - 0.5)
    # Of the returns within the camera's horizontal field of view, most land inside the image
    # (the rest are the scanner's lowest beams, below the image, and the rest of the 360 deg sweep).
    assert inside.sum() / in_columns.sum() > 0.6
    depth = project_velodyne(scan, M, W_, H_)
    valid = depth[depth > 0]
    assert valid.size > 10_000 and valid.min() > 1.0 and valid.max() < 80.0
    # The car straight ahead (rows 200-320, columns 575-690 of frame 0) is a compact surface about
    # 8 m away; the car on the left (rows 200-360, columns 100-380) is nearer, about 5.4 m.
    ahead = depth[200:320, 575:690]
    ahead = ahead[ahead > 0]
    assert ahead.size > 500 and 6.0 < np.median(ahead) < 10.0 and np.percentile(ahead, 75) < 10.0
    left = depth[200:360, 100:380]
    assert 4.0 < np.median(left[left > 0]) < 7.0
    # Sky above the road (rows 0-100, columns 300-750) has no returns.
    assert (depth[0:100, 300:750] > 0).sum() == 0
    _save_overlay(
        root / SAMPLE_DRIVE / "image_02" / "data" / "0000000000.png", depth, tmp_path / "overlay.png"
    )
    assert (tmp_path / "overlay.png").stat().st_size > 10_000


def _save_overlay(image_path, depth, out):
    """The frame with every ground-truth pixel drawn, coloured by depth (near red, far blue)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    rows, cols = np.nonzero(depth)
    fig = plt.figure(figsize=(depth.shape[1] / 100, depth.shape[0] / 100), dpi=100)
    ax = fig.add_axes([0, 0, 1, 1])
    ax.imshow(np.asarray(Image.open(image_path)))
    ax.scatter(cols, rows, c=depth[rows, cols], s=1, cmap="jet_r", vmin=0, vmax=40)
    ax.axis("off")
    fig.savefig(out)
    plt.close(fig)


def test_improved_ground_truth_png(tmp_path):
    _write_fixture(tmp_path)
    write_split(tmp_path / "one.txt", [SplitEntry(f"{DATE}/{DRIVE}", 1, "l")])
    with pytest.raises(FileNotFoundError, match="improved ground truth not found.*0000000001.png"):
        KittiRawDataset(tmp_path, tmp_path / "one.txt", depth="improved")
    gt_dir = tmp_path / "depth_benchmark" / "train" / DRIVE / "proj_depth" / "groundtruth" / "image_02"
    gt_dir.mkdir(parents=True)
    png = np.zeros((H, W), np.uint16)
    png[3, 4] = 256 * 12 + 128  # 12.5 m
    Image.fromarray(png).save(gt_dir / "0000000001.png")
    s = KittiRawDataset(
        tmp_path, tmp_path / "one.txt", depth="improved", improved_root=tmp_path / "depth_benchmark"
    )[0]
    assert s.depth[0, 3, 4] == pytest.approx(12.5) and (s.depth > 0).sum() == 1
    Image.fromarray(np.zeros((H + 2, W), np.uint16)).save(gt_dir / "0000000001.png")  # another camera's size
    wrong = rf"0000000001.png: ground truth is {W}x{H + 2}, the calibration's image {W}x{H}"
    with pytest.raises(ValueError, match=wrong):
        KittiRawDataset(tmp_path, tmp_path / "one.txt", depth="improved", improved_root=tmp_path / "depth_benchmark")[0]
