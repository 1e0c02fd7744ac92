"""Ground-truth depth for KITTI: Velodyne scans projected into a rectified camera, and the improved
ground truth of the KITTI depth benchmark (``proj_depth/groundtruth/image_02/*.png``).

Projection chain (KITTI raw): ``u ~ P_rect_0c @ R_rect_00 @ [R|T]_velo_to_cam @ x_velo``; only points in
front of the scanner (``x_velo > 0``) are kept; where several returns land in one pixel the nearest wins;
the image size is ``S_rect_0c`` of the calibration. The depth stored is the third row of that product,
the point's z in the rectified camera ``c``.

Pixel convention: ``P_rect`` uses integer pixel centres (OpenCV), so a projection ``u`` belongs to pixel
column ``floor(u + 0.5)`` (``round(u)``), which is also the pixel whose continuous centre ``j + 0.5`` is
nearest to ``u + 0.5`` in :mod:`dipe.geometry`. The KITTI devkit and Monodepth2 subtract one more
(``round(u) - 1``, a leftover of MATLAB's 1-based indices), shifting their ground truth one pixel up and
left; ``legacy_minus_one=True`` reproduces it for comparing with published numbers.

Exported sets are stored sparse (row, column, depth per valid pixel) in one ``.npz`` without pickles.
"""

from __future__ import annotations

import io
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dipe.atomic import atomic_write_bytes
from dipe.data.calib import projection_matrix, read_kitti_calib
from dipe.data.images import read_image_array

__all__ = [
    "GroundTruthDepth",
    "KittiRawCalib",
    "export_ground_truth",
    "load_ground_truth",
    "project_velodyne",
    "read_depth_png",
    "read_raw_calib",
    "check_velodyne_size",
    "read_velodyne",
    "save_ground_truth",
    "velodyne_path",
]


@dataclass
class KittiRawCalib:
    """The calibration of one KITTI raw recording day.

    Attributes:
        P_rect: camera index (0-3) -> rectified 3x4 projection (pixels, integer centres).
        image_size: camera index -> ``(width, height)`` of its rectified images (``S_rect_0c``).
        R_rect_00: 4x4 rectifying rotation of the reference camera.
        velo_to_cam: 4x4 Velodyne -> unrectified camera 0, or None when not read.
        path: the ``calib_cam_to_cam.txt`` it came from (for error messages).
    """

    P_rect: dict[int, np.ndarray]
    image_size: dict[int, tuple[int, int]]
    R_rect_00: np.ndarray
    velo_to_cam: np.ndarray | None
    path: Path

    def velo_to_image(self, camera: int) -> np.ndarray:
        """The 3x4 matrix ``P_rect_0c @ R_rect_00 @ velo_to_cam``."""
        if self.velo_to_cam is None:
            raise ValueError(f"{self.path.parent / 'calib_velo_to_cam.txt'} was not read")
        return self.P_rect[camera] @ self.R_rect_00 @ self.velo_to_cam


def read_raw_calib(date_dir: str | Path, velodyne: bool = True) -> KittiRawCalib:
    """Read ``calib_cam_to_cam.txt`` (and ``calib_velo_to_cam.txt`` when ``velodyne``) of a date folder."""
    date_dir = Path(date_dir)
    cam_path = date_dir / "calib_cam_to_cam.txt"
    cam = read_kitti_calib(cam_path)
    P_rect: dict[int, np.ndarray] = {}
    sizes: dict[int, tuple[int, int]] = {}
    for c in (0, 1, 2, 3):
        if f"P_rect_0{c}" not in cam:
            continue
        P_rect[c] = projection_matrix(cam, f"P_rect_0{c}", cam_path)
        S = cam.get(f"S_rect_0{c}")
        if (
            S is None
            or S.size != 2
            or not np.all(np.isfinite(S))
            or np.any(S <= 0)
            or np.any(S != np.round(S))
        ):
            raise ValueError(f"{cam_path}: S_rect_0{c} must be two positive integers (width height), got {S}")
        sizes[c] = (int(S[0]), int(S[1]))
    if 2 not in P_rect:
        raise ValueError(f"{cam_path}: no P_rect_02 in calibration (has {sorted(cam)})")
    R = cam.get("R_rect_00")
    if R is None or R.size != 9 or not np.all(np.isfinite(R)):
        raise ValueError(f"{cam_path}: R_rect_00 must have 9 finite numbers, got {R}")
    R_rect = np.eye(4)
    R_rect[:3, :3] = R.reshape(3, 3)
    velo_to_cam = None
    if velodyne:
        velo_path = date_dir / "calib_velo_to_cam.txt"
        velo = read_kitti_calib(velo_path)
        Rv, Tv = velo.get("R"), velo.get("T")
        if Rv is None or Rv.size != 9 or Tv is None or Tv.size != 3:
            raise ValueError(f"{velo_path}: need R (9 numbers) and T (3 numbers), has {sorted(velo)}")
        if not (np.all(np.isfinite(Rv)) and np.all(np.isfinite(Tv))):
            raise ValueError(f"{velo_path}: R or T contains NaN or inf")
        velo_to_cam = np.eye(4)
        velo_to_cam[:3, :3] = Rv.reshape(3, 3)
        velo_to_cam[:3, 3] = Tv
    return KittiRawCalib(P_rect, sizes, R_rect, velo_to_cam, cam_path)


def velodyne_path(root: str | Path, folder: str, frame: int) -> Path:
    """``ROOT/<date>/<drive>_sync/velodyne_points/data/<frame:010d>.bin``."""
    return Path(root) / folder / "velodyne_points" / "data" / f"{frame:010d}.bin"


def check_velodyne_size(path: str | Path) -> Path:
    """Fail on a missing, empty or truncated scan from its size alone, so a dataset can check every scan
    when it is built, before an evaluation reaches the bad one."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"Velodyne scan not found: {path}")
    size = path.stat().st_size
    if size == 0 or size % 16:
        raise ValueError(f"{path}: size {size} bytes is not a whole number of 16-byte points (corrupt?)")
    return path


def read_velodyne(path: str | Path) -> np.ndarray:
    """A KITTI Velodyne scan (float32 x, y, z, reflectance per point) -> ``[N, 4]`` float32."""
    path = check_velodyne_size(path)
    points = np.fromfile(path, dtype=np.float32).reshape(-1, 4)
    if not np.all(np.isfinite(points[:, :3])):
        raise ValueError(f"{path}: scan contains NaN or inf coordinates")
    return points


def project_velodyne(
    points: np.ndarray,
    velo_to_image: np.ndarray,
    width: int,
    height: int,
    legacy_minus_one: bool = False,
) -> np.ndarray:
    """Project Velodyne points ``[N, 3+]`` with a 3x4 ``velo_to_image`` -> depth ``[height, width]`` float32.

    Points behind the scanner (``x <= 0``) or outside the image are dropped; the nearest depth wins per
    pixel; 0 marks pixels without a return. See the module docstring for the pixel convention.
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] < 3:
        raise ValueError(f"points must be [N, 3] or [N, 4], got {points.shape}")
    front = points[points[:, 0] > 0, :3]
    homo = np.concatenate([front, np.ones((len(front), 1))], axis=1)
    cam = homo @ np.asarray(velo_to_image, dtype=np.float64).T  # [N, 3]
    z = cam[:, 2]
    ok = z > 0
    cam, z = cam[ok], z[ok]
    u = np.floor(cam[:, 0] / z + 0.5).astype(np.int64)
    v = np.floor(cam[:, 1] / z + 0.5).astype(np.int64)
    if legacy_minus_one:
        u -= 1
        v -= 1
    inside = (u >= 0) & (u < width) & (v >= 0) & (v < height)
    u, v, z = u[inside], v[inside], z[inside]
    depth = np.full(height * width, np.inf)
    np.minimum.at(depth, v * width + u, z)
    depth[~np.isfinite(depth)] = 0.0
    return depth.reshape(height, width).astype(np.float32)


def read_depth_png(path: str | Path) -> np.ndarray:
    """A 16-bit depth PNG (KITTI improved ground truth, synthetic benchmark): metres = value/256, 0 = none."""
    data = read_image_array(path, "depth image")
    if data.ndim != 2 or data.dtype not in (np.uint16, np.int32, np.uint32):
        raise ValueError(f"{path}: depth PNG must be single-channel 16-bit, got {data.dtype} {data.shape}")
    return (data.astype(np.float32) / 256.0).astype(np.float32)


# --------------------------------------------------------------------------------------------------
# Exported ground-truth sets
# --------------------------------------------------------------------------------------------------


@dataclass
class GroundTruthDepth:
    """One image's ground truth: ``depth [H, W]`` float32 metres (0 = none) and where it came from."""

    name: str
    depth: np.ndarray


def save_ground_truth(path: str | Path, items: Sequence[GroundTruthDepth]) -> None:
    """Write a set to one ``.npz`` (sparse, no pickles), atomically: temp file in the same folder, rename."""
    path = Path(path)
    rows, cols, values, offsets, shapes = [], [], [], [0], []
    for item in items:
        r, c = np.nonzero(item.depth)
        rows.append(r.astype(np.uint16))
        cols.append(c.astype(np.uint16))
        values.append(item.depth[r, c].astype(np.float32))
        offsets.append(offsets[-1] + len(r))
        shapes.append(item.depth.shape)
    buf = io.BytesIO()
    np.savez_compressed(
        buf,
        names=np.array([i.name for i in items], dtype=str),
        shapes=np.array(shapes, dtype=np.int64).reshape(-1, 2),
        offsets=np.array(offsets, dtype=np.int64),
        rows=np.concatenate(rows) if rows else np.zeros(0, np.uint16),
        cols=np.concatenate(cols) if cols else np.zeros(0, np.uint16),
        depths=np.concatenate(values) if values else np.zeros(0, np.float32),
    )
    atomic_write_bytes(path, buf.getvalue())


def load_ground_truth(path: str | Path) -> list[GroundTruthDepth]:
    """Read a set written by :func:`save_ground_truth` back into dense depth maps."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"ground-truth file not found: {path}")
    try:
        with np.load(path, allow_pickle=False) as z:
            names, shapes, offsets = z["names"], z["shapes"], z["offsets"]
            rows, cols, depths = z["rows"], z["cols"], z["depths"]
    except (KeyError, ValueError, OSError, EOFError, zipfile.BadZipFile) as exc:
        raise ValueError(
            f"{path} is not a dipe ground-truth file ({exc}); make one with `dipe kitti export-gt`"
        ) from None
    _check_ground_truth_arrays(path, names, shapes, offsets, rows, cols, depths)
    out = []
    for i, name in enumerate(names):
        H, W = (int(s) for s in shapes[i])
        a, b = offsets[i], offsets[i + 1]
        r, c = rows[a:b].astype(np.int64), cols[a:b].astype(np.int64)
        if len(r) and (r.max() >= H or c.max() >= W):
            raise ValueError(f"{path}: map {i} ({name}) has a point outside its {W}x{H} image (corrupt?)")
        depth = np.zeros((H, W), np.float32)
        depth[r, c] = depths[a:b]
        out.append(GroundTruthDepth(str(name), depth))
    return out


def _check_ground_truth_arrays(path: Path, names, shapes, offsets, rows, cols, depths) -> None:
    """The arrays of a ground-truth file agree with each other and hold only positive finite depths: a file
    edited or cut by hand is one error naming it, never an index error or a NaN scored as ground truth."""
    n = len(names)
    bad = None
    if names.ndim != 1 or shapes.shape != (n, 2) or offsets.shape != (n + 1,):
        bad = f"{n} names, shapes {shapes.shape}, offsets {offsets.shape} (want [N, 2] and [N + 1])"
    elif not (len(rows) == len(cols) == len(depths)):
        bad = f"{len(rows)} rows, {len(cols)} columns and {len(depths)} depths"
    elif n and (offsets[0] != 0 or np.any(np.diff(offsets) < 0) or offsets[-1] != len(depths)):
        bad = f"offsets must rise from 0 to the {len(depths)} points"
    elif np.any(shapes < 1):
        bad = "an image size below 1 pixel"
    elif not np.all(np.isfinite(depths)) or np.any(depths <= 0):
        bad = "a depth that is NaN, inf or not positive"
    if bad:
        raise ValueError(
            f"{path}: not a consistent dipe ground-truth file: {bad}; remake it with `dipe kitti export-gt`"
        )


def export_ground_truth(
    root: str | Path,
    entries: Sequence,
    out_path: str | Path,
    camera: int = 2,
    legacy_minus_one: bool = False,
) -> list[GroundTruthDepth]:
    """Project the Velodyne scan of every split entry into ``camera`` and save the set to ``out_path``.

    ``entries`` are :class:`~dipe.data.splits.SplitEntry` (``folder`` = ``date/drive_sync``). Every
    calibration and scan is checked to exist before any projection, so a missing file fails at once and
    nothing is written.
    """
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"KITTI raw folder not found: {root}")
    if not entries:
        raise ValueError("the split has no entries")
    calibs: dict[str, KittiRawCalib] = {}
    for e in entries:
        date = e.folder.split("/")[0]
        if date not in calibs:
            calibs[date] = read_raw_calib(root / date, velodyne=True)
        scan = velodyne_path(root, e.folder, e.frame)
        try:
            check_velodyne_size(scan)
        except (FileNotFoundError, ValueError) as err:
            raise type(err)(f"{err} (split entry {e.folder} {e.frame})") from None
    items = []
    for e in entries:
        calib = calibs[e.folder.split("/")[0]]
        if camera not in calib.P_rect:
            raise ValueError(f"{calib.path}: no P_rect_0{camera}")
        W, H = calib.image_size[camera]
        depth = project_velodyne(
            read_velodyne(velodyne_path(root, e.folder, e.frame)),
            calib.velo_to_image(camera),
            W,
            H,
            legacy_minus_one,
        )
        items.append(GroundTruthDepth(f"{e.folder} {e.frame:010d}", depth))
    save_ground_truth(out_path, items)
    return items
