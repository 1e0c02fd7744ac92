"""Classical two-view geometry: the ego-motion reference a learnt pose network has to beat.

Between neighbouring frames ``i`` and ``i+1`` (greyscale, any size, pixel intrinsics ``K``):
KLT tracks (Shi-Tomasi corners followed by pyramidal Lucas-Kanade, kept only when the backward track
returns within ``fb_px``), the five-point essential matrix inside a robust estimator (MAGSAC++ by default,
``estimator``; threshold ``ransac_px``) and the cheirality test of ``cv2.recoverPose``. The result is
``T_{i->i+1}`` in the project's convention (points of camera i into camera i+1) with a translation of unit
length: two views fix the direction of travel, never its length, so the snippet ATE's one scale per snippet
is what gives the reference a length (:func:`dipe.evaluation.pose.reference_snippet_ates`).

A pair where geometry cannot decide is *marked*, never guessed: too few tracks, too little parallax
after the rotation is taken out (a camera that stands still, or one that only rotates), or too few
RANSAC inliers. Callers skip such pairs and say how many they skipped.

A decided pair also carries its inliers triangulated (:class:`SparseDepth`): the depth of each tracked point
in the first view, in units of the pair's unit baseline, so known up to one scale per pair. Points with too
little parallax (near the direction of travel, or far away) are dropped, their depth being mostly noise.

OpenCV (``opencv-python-headless``) is a declared dependency; without it :func:`require_cv2` raises one
:class:`TwoViewUnavailable` line that says what is skipped and how to install it.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

__all__ = [
    "INSTALL_HINT",
    "LUMA",
    "K_pixels_from_norm",
    "PairGeometry",
    "SparseDepth",
    "TwoViewConfig",
    "TwoViewUnavailable",
    "chain_pairs",
    "corners",
    "pair_geometry",
    "read_grey",
    "require_cv2",
    "scale_K_pixels",
    "sequence_geometry",
    "to_grey_uint8",
    "track_points",
    "triangulate",
]

INSTALL_HINT = "pip install opencv-python-headless"
LUMA = (0.299, 0.587, 0.114)  # RGB -> grey weights (ITU-R BT.601), as PIL and OpenCV convert
ESTIMATORS = ("magsac", "ransac")


class TwoViewUnavailable(RuntimeError):
    """OpenCV is missing: the two-view reference is skipped, nothing else."""


def require_cv2():
    """The ``cv2`` module, or :class:`TwoViewUnavailable` (one line naming the install) when OpenCV is missing."""
    try:
        import cv2
    except ImportError:
        raise TwoViewUnavailable(
            f"OpenCV is not installed: the classical two-view reference is skipped ({INSTALL_HINT} adds it)"
        ) from None
    return cv2


@dataclass(frozen=True)
class TwoViewConfig:
    """Tracking and RANSAC settings (pixels are those of the images given, intrinsics to match).

    Attributes:
        max_corners: Shi-Tomasi corners detected in the first frame of a pair.
        quality: corner quality relative to the best corner (``goodFeaturesToTrack``'s ``qualityLevel``).
        min_distance: minimum distance between corners, pixels.
        window: Lucas-Kanade window side, pixels.
        max_level: pyramid levels of the tracker above the image itself (OpenCV's ``maxLevel``; 0 = none).
        fb_px: forward-backward tolerance: a track whose backward track misses its start by more is dropped.
        estimator: the essential matrix's robust estimator, ``"magsac"`` (OpenCV's MAGSAC++, the default) or
            ``"ransac"`` (plain RANSAC). On the varied drive's 830 decided pairs (320x96) MAGSAC++ halves the
            median rotation error and the pairs more than 1 degree off (docs/results.md).
        ransac_px: inlier threshold of the essential matrix, pixels.
        confidence: the estimator's confidence.
        min_tracks: fewer tracks than this and the pair is marked ``too few tracks``.
        min_inliers: fewer cheirality-consistent inliers than this and the pair is marked ``too few inliers``.
        min_parallax_px: median displacement of the inliers once the recovered rotation is undone; below
            it the translation's direction is noise (``no parallax``, or ``pure rotation`` when the
            camera turned by more than ``rotation_only_deg``).
        rotation_only_deg: see ``min_parallax_px``.
        min_point_parallax_px: a triangulated point (:class:`SparseDepth`) is kept only when its own
            displacement, rotation undone, is at least this; its depth's relative error is about the
            tracking error over this.
    """

    max_corners: int = 2000
    quality: float = 0.01
    min_distance: float = 7.0
    window: int = 21
    max_level: int = 3
    fb_px: float = 1.0
    ransac_px: float = 0.5
    confidence: float = 0.999
    min_tracks: int = 30
    min_inliers: int = 20
    min_parallax_px: float = 0.5
    rotation_only_deg: float = 0.5
    min_point_parallax_px: float = 1.5
    estimator: str = "magsac"

    def __post_init__(self) -> None:
        if self.estimator not in ESTIMATORS:
            raise ValueError(f"TwoViewConfig.estimator must be one of {ESTIMATORS}, got {self.estimator!r}")
        if not isinstance(self.max_level, int) or self.max_level < 0:
            raise ValueError(f"TwoViewConfig.max_level must be an integer >= 0, got {self.max_level!r}")
        for name in ("max_corners", "window", "min_tracks", "min_inliers"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"TwoViewConfig.{name} must be a positive integer, got {value!r}")
        for name in ("quality", "min_distance", "fb_px", "ransac_px", "confidence", "min_parallax_px",
                     "min_point_parallax_px"):
            value = float(getattr(self, name))
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"TwoViewConfig.{name} must be a positive number, got {value!r}")
        if not 0 < self.confidence < 1:
            raise ValueError(f"TwoViewConfig.confidence must be in (0, 1), got {self.confidence!r}")


@dataclass
class SparseDepth:
    """Tracked points of a pair's first view with their triangulated depth (unit baseline: one unknown
    scale per pair, which a scale-free loss such as :func:`dipe.teacher.sparse_depth_loss` ignores)."""

    xy: np.ndarray  # [N, 2] pixel coordinates in the first view (OpenCV's: pixel centres at integers)
    depth: np.ndarray  # [N] z in the first camera, > 0
    size: tuple[int, int]  # (width, height) of the images the pixels are of

    def __len__(self) -> int:
        return len(self.depth)


@dataclass
class PairGeometry:
    """What two views say about the camera's motion between them.

    ``T`` is ``T_{i->i+1}`` ``[4, 4]`` with a unit translation when ``ok``; the identity otherwise.
    ``reason`` says why a pair was not ``ok`` (empty when it was). ``points``: the inliers triangulated
    when ``ok`` (None otherwise); not part of ``to_dict()``.
    """

    ok: bool
    reason: str
    T: np.ndarray = field(repr=False)
    tracks: int
    inliers: int
    inlier_share: float  # inliers / tracks (0 when no tracks)
    rotation_deg: float  # angle of the recovered rotation (nan when none was recovered)
    parallax_px: float  # median displacement of the inliers with the rotation undone (nan when none)
    flow_px: float  # median displacement of all tracks, rotation included (nan when none)
    points: SparseDepth | None = field(default=None, repr=False)

    def to_dict(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "points"}
        d["T"] = self.T.tolist()
        return d


def to_grey_uint8(image: np.ndarray) -> np.ndarray:
    """``[H, W]``, ``[H, W, 3|4]`` (uint8 or float in [0, 1]) or ``[3, H, W]`` float -> ``[H, W]`` uint8."""
    a = np.asarray(image)
    if a.ndim == 3 and a.shape[0] in (1, 3) and a.shape[-1] not in (1, 3, 4):
        a = np.moveaxis(a, 0, -1)
    if a.dtype != np.uint8:
        a = np.clip(np.nan_to_num(a.astype(np.float32)) * 255.0 + 0.5, 0, 255).astype(np.uint8)
    if a.ndim == 3:
        if a.shape[-1] == 1:
            a = a[..., 0]
        else:
            a = np.round(a[..., :3].astype(np.float32) @ np.array(LUMA, np.float32))
            a = a.clip(0, 255).astype(np.uint8)
    if a.ndim != 2:
        raise ValueError(f"expected a greyscale or colour image, got shape {np.asarray(image).shape}")
    return np.ascontiguousarray(a)


def read_grey(path: str | Path) -> np.ndarray:
    """An image file -> ``[H, W]`` uint8 grey (errors name the file)."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            return np.asarray(im.convert("L"))
    except (OSError, UnidentifiedImageError) as e:
        raise ValueError(f"cannot read image {path}: {e}") from None


def K_pixels_from_norm(K_norm, width: int, height: int) -> np.ndarray:
    """Normalised intrinsics (pixel centres at ``i + 0.5``, the project's convention) -> OpenCV's pixel
    ``K`` (pixel centres at integers) for an image of ``width`` x ``height``."""
    K = np.asarray(K_norm, dtype=np.float64)[:3, :3].copy()
    K[0] *= width
    K[1] *= height
    K[0, 2] -= 0.5
    K[1, 2] -= 0.5
    K[2] = (0.0, 0.0, 1.0)
    return K


def scale_K_pixels(K: np.ndarray, factor: float) -> np.ndarray:
    """OpenCV's pixel ``K`` of an image resized by ``factor``: the centre scales as ``(c + 0.5) * factor - 0.5``."""
    K = np.asarray(K, dtype=np.float64).copy()
    K[0, 0] *= factor
    K[1, 1] *= factor
    K[:2, 2] = (K[:2, 2] + 0.5) * factor - 0.5
    return K


def _check_K(K: np.ndarray) -> np.ndarray:
    # Contiguous: OpenCV's USAC estimators read a strided view (a slice of a 3x4 projection) wrongly and find
    # no essential matrix at all.
    K = np.ascontiguousarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"two-view geometry needs pixel intrinsics K [3, 3] with fx, fy > 0, got {K.tolist()}")
    return K


def _failed(reason: str, tracks: int = 0, inliers: int = 0, rotation=np.nan, parallax=np.nan, flow=np.nan):
    return PairGeometry(
        ok=False,
        reason=reason,
        T=np.eye(4),
        tracks=int(tracks),
        inliers=int(inliers),
        inlier_share=float(inliers / tracks) if tracks else 0.0,
        rotation_deg=float(rotation),
        parallax_px=float(parallax),
        flow_px=float(flow),
    )


def corners(image: np.ndarray, config: TwoViewConfig | None = None) -> np.ndarray:
    """Shi-Tomasi corners ``[N, 2]`` float32 of a greyscale uint8 image, as the pairs track them."""
    cv2 = require_cv2()
    cfg = config or TwoViewConfig()
    found = cv2.goodFeaturesToTrack(image, cfg.max_corners, cfg.quality, cfg.min_distance)
    return np.zeros((0, 2), np.float32) if found is None else found.reshape(-1, 2).astype(np.float32)


def track_points(
    a: np.ndarray, b: np.ndarray, points: np.ndarray, config: TwoViewConfig | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Pyramidal Lucas-Kanade from greyscale ``a`` to ``b``: where ``points`` ``[N, 2]`` went, and which
    are kept (tracked both ways, back within ``fb_px`` of the start, and inside ``b``)."""
    cv2 = require_cv2()
    cfg = config or TwoViewConfig()
    if not len(points):
        return np.zeros((0, 2), np.float32), np.zeros(0, bool)
    p0 = points.reshape(-1, 1, 2).astype(np.float32)
    lk = dict(winSize=(cfg.window, cfg.window), maxLevel=cfg.max_level)
    p1, st, _ = cv2.calcOpticalFlowPyrLK(a, b, p0, None, **lk)
    back, st_back, _ = cv2.calcOpticalFlowPyrLK(b, a, p1, None, **lk)
    fb = np.linalg.norm((back - p0).reshape(-1, 2), axis=1)
    H, W = a.shape
    q = p1.reshape(-1, 2)
    inside = (q[:, 0] >= 0) & (q[:, 0] <= W - 1) & (q[:, 1] >= 0) & (q[:, 1] <= H - 1)
    return q, (st.reshape(-1) == 1) & (st_back.reshape(-1) == 1) & (fb < cfg.fb_px) & inside


def _tracks(a: np.ndarray, b: np.ndarray, cfg: TwoViewConfig) -> tuple[np.ndarray, np.ndarray]:
    p0 = corners(a, cfg)
    p1, good = track_points(a, b, p0, cfg)
    return p0[good], p1[good]


def pair_geometry(
    image_a: np.ndarray, image_b: np.ndarray, K: np.ndarray, config: TwoViewConfig | None = None
) -> PairGeometry:
    """Relative pose ``T_{a->b}`` of two frames of one camera (unit translation), or a marked failure.

    Args:
        image_a, image_b: the frames, greyscale or colour (see :func:`to_grey_uint8`), same size.
        K: pixel intrinsics ``[3, 3]`` of that size.
        config: tracking and RANSAC settings (:class:`TwoViewConfig`).
    """
    cv2 = require_cv2()
    cfg = config or TwoViewConfig()
    K = _check_K(K)
    a, b = to_grey_uint8(image_a), to_grey_uint8(image_b)
    if a.shape != b.shape:
        raise ValueError(f"two frames of different sizes: {a.shape} and {b.shape}")
    p0, p1 = _tracks(a, b, cfg)
    n = len(p0)
    if n < cfg.min_tracks:
        return _failed(f"too few tracks ({n} < {cfg.min_tracks})", n)
    flow = float(np.median(np.linalg.norm(p1 - p0, axis=1)))
    if flow < cfg.min_parallax_px:
        # Nothing moved in the image (no rotation either): the essential matrix would be noise.
        return _failed(f"no parallax (median flow {flow:.2f} px)", n, rotation=0.0, parallax=flow, flow=flow)
    try:
        E, mask = cv2.findEssentialMat(
            p0.astype(np.float64), p1.astype(np.float64), K,
            method=cv2.USAC_MAGSAC if cfg.estimator == "magsac" else cv2.RANSAC,
            prob=cfg.confidence, threshold=cfg.ransac_px,
        )
    except cv2.error:
        return _failed("no essential matrix (degenerate tracks)", n, flow=flow)
    if E is None or E.shape != (3, 3):
        # Several solutions ([3k, 3]) or none: degenerate tracks; take the first when there are several.
        if E is None or E.shape[0] < 3:
            return _failed("no essential matrix", n, flow=flow)
        E = E[:3]
    # The cheirality test counts only points nearer than distanceThresh baselines (50 by default): with a
    # unit baseline standing for 0.1-1 m of driving, most of a street is farther, so the limit is lifted.
    inl, R, t, mask_pose, _ = cv2.recoverPose(
        E, p0.astype(np.float64), p1.astype(np.float64), K, distanceThresh=1e4, mask=mask.copy()
    )
    keep = mask_pose.reshape(-1) > 0
    inl = int(keep.sum())
    angle = float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))))
    if inl < cfg.min_inliers:
        return _failed(f"too few inliers ({inl} < {cfg.min_inliers})", n, inl, angle, flow=flow)
    # Undo the rotation: p0 mapped by the infinite homography K R K^-1 is where it would be with no
    # translation; what is left is the parallax that fixes the direction of travel.
    Hinf = K @ R @ np.linalg.inv(K)
    x0 = np.c_[p0[keep], np.ones(inl)] @ Hinf.T
    derotated = x0[:, :2] / x0[:, 2:3]
    point_parallax = np.linalg.norm(p1[keep] - derotated, axis=1)
    parallax = float(np.median(point_parallax))
    if parallax < cfg.min_parallax_px:
        why = "pure rotation" if angle > cfg.rotation_only_deg else "no parallax"
        return _failed(f"{why} (median parallax {parallax:.2f} px)", n, inl, angle, parallax, flow)
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t.reshape(3) / max(np.linalg.norm(t), 1e-12)
    strong = point_parallax >= cfg.min_point_parallax_px
    points = triangulate(K, T, p0[keep][strong], p1[keep][strong], (a.shape[1], a.shape[0]))
    return PairGeometry(True, "", T, n, inl, inl / n, angle, parallax, flow, points)


def triangulate(
    K: np.ndarray, T: np.ndarray, p0: np.ndarray, p1: np.ndarray, size: tuple[int, int]
) -> SparseDepth:
    """Depth in camera 0 of matched pixels ``p0`` -> ``p1`` ``[N, 2]`` of two views related by ``T_{0->1}``
    (OpenCV's linear triangulation, pixel ``K``); points behind either camera are dropped. ``size``: the
    images' (width, height)."""
    cv2 = require_cv2()
    if len(p0) == 0:
        return SparseDepth(np.zeros((0, 2), np.float32), np.zeros(0, np.float32), size)
    P0 = K @ np.eye(4)[:3]
    P1 = K @ T[:3]
    X = cv2.triangulatePoints(P0, P1, p0.T.astype(np.float64), p1.T.astype(np.float64))
    X = X[:3] / X[3]
    z0 = X[2]
    z1 = (T[:3, :3] @ X + T[:3, 3:4])[2]
    good = np.isfinite(z0) & (z0 > 0) & (z1 > 0)
    return SparseDepth(p0[good].astype(np.float32), z0[good].astype(np.float32), size)


def sequence_geometry(
    frames: Iterable[np.ndarray] | Sequence[np.ndarray],
    K: np.ndarray,
    config: TwoViewConfig | None = None,
    progress: Callable[[int], None] | None = None,
) -> list[PairGeometry]:
    """:func:`pair_geometry` of every neighbouring pair of a frame sequence (read one frame at a time)."""
    out: list[PairGeometry] = []
    prev = None
    for i, frame in enumerate(frames):
        grey = to_grey_uint8(frame)
        if prev is not None:
            out.append(pair_geometry(prev, grey, K, config))
            if progress is not None:
                progress(i)
        prev = grey
    return out


def chain_pairs(pairs: Sequence[PairGeometry], lengths: Sequence[float] | None = None) -> np.ndarray:
    """``T_{i->i+1}`` ``[N-1, 4, 4]`` of the pairs, each translation scaled by ``lengths`` (default 1).

    Failed pairs give the identity (the camera is taken to have stood still there); callers that score
    the reference skip every snippet containing one instead.
    """
    T = np.stack([p.T.copy() for p in pairs]) if pairs else np.zeros((0, 4, 4))
    if lengths is not None:
        if len(lengths) != len(pairs):
            raise ValueError(f"{len(lengths)} lengths for {len(pairs)} pairs")
        T[:, :3, 3] *= np.asarray(lengths, dtype=np.float64)[:, None]
    return T
