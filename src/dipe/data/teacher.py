"""A dataset's samples with the classical two-view poses of their frame pairs attached, for the pose
teacher (:mod:`dipe.teacher`, ``objective.pose_teacher_weight``).

Two-view geometry (:mod:`dipe.two_view`) runs once per sequence on the frames as stored (reduced to at
most 640 pixels wide, :func:`dipe.data.check_geometry.reduce_frame`), before the first step. A sample
with target ``t`` and source offset ``o`` gets ``T_{t->t+o}`` chained from the pairs between them, with a
unit translation; it is marked invalid when any pair on the way was undecided. The sample also gets the
target's tracked points with their triangulated depth (the pair from ``t`` to ``t + 1``), at most
``SPARSE_POINTS`` of them, for the sparse depth term.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
from torch.utils.data import Dataset

from dipe.data.check_geometry import reduced_pairs
from dipe.data.sample import Sample
from dipe.two_view import K_pixels_from_norm, PairGeometry, TwoViewConfig, read_grey

__all__ = ["SPARSE_POINTS", "TwoViewTeacher", "sparse_points", "teacher_poses"]

SPARSE_POINTS = 256  # points per sample (padded with invalid ones): one size so that samples stack


def teacher_poses(pairs: list[PairGeometry], t: int, offsets: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """``T_{t->t+o}`` ``[S, 4, 4]`` for each non-zero offset (unit translation) and ``valid`` ``[S]``."""
    Ts, valid = [], []
    for o in offsets:
        if o == 0:
            continue
        T = np.eye(4)
        ok = True
        if o > 0:
            for i in range(t, t + o):  # T_{t->i+1} = T_{i->i+1} T_{t->i}
                ok &= pairs[i].ok
                T = pairs[i].T @ T
        else:
            for i in range(t - 1, t + o - 1, -1):  # T_{t->i} = T_{i->i+1}^-1 T_{t->i+1}
                ok &= pairs[i].ok
                T = np.linalg.inv(pairs[i].T) @ T
        n = np.linalg.norm(T[:3, 3])
        if n < 1e-9:
            ok = False
        else:
            T[:3, 3] /= n
        Ts.append(T)
        valid.append(ok)
    return np.stack(Ts), np.array(valid, dtype=bool)


def sparse_points(pair: PairGeometry | None, count: int = SPARSE_POINTS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A pair's triangulated points in its first view as ``uv`` ``[count, 2]`` (fractions of width and
    height), ``depth`` ``[count]`` and ``valid`` ``[count]``; ``count`` spread over the points by rank of
    corner strength when there are more, padded with invalid ones when fewer."""
    uv = np.zeros((count, 2), np.float32)
    depth = np.ones(count, np.float32)
    valid = np.zeros(count, bool)
    points = None if pair is None else pair.points
    if points is not None and len(points):
        n = len(points)
        pick = np.arange(n) if n <= count else np.linspace(0, n - 1, count).round().astype(int)
        W, H = points.size
        uv[: len(pick)] = (points.xy[pick] + 0.5) / np.array([W, H], np.float32)
        depth[: len(pick)] = points.depth[pick]
        valid[: len(pick)] = True
    return uv, depth, valid


class TwoViewTeacher(Dataset):
    """``dataset[i]`` with ``teacher_T`` and ``teacher_valid`` set; ``dataset`` is a
    :class:`dipe.data.folder.FolderDataset` (or a video dataset, which is one)."""

    def __init__(
        self,
        dataset: Dataset,
        config: TwoViewConfig | None = None,
        printer: Callable[[str], None] | None = print,
    ) -> None:
        for attr in ("sequences", "index", "offsets"):
            if not hasattr(dataset, attr):
                raise ValueError(
                    f"objective.pose_teacher_weight needs frame-folder or video data (the frames of each "
                    f"sequence in order); {type(dataset).__name__} has no {attr!r}"
                )
        self.dataset = dataset
        self.offsets = dataset.offsets
        self.pairs: list[list[PairGeometry]] = []
        for seq in dataset.sequences:
            self.pairs.append(self._sequence_pairs(seq, config))
        n = sum(len(p) for p in self.pairs)
        ok = sum(q.ok for p in self.pairs for q in p)
        self.decided_share = ok / n if n else 0.0
        if printer is not None:
            printer(f"  pose teacher: two-view geometry decided {ok} of {n} frame pairs")

    @staticmethod
    def _sequence_pairs(seq, config: TwoViewConfig | None) -> list[PairGeometry]:
        from dipe.data.folder import image_size

        K = K_pixels_from_norm(seq.K_norm, *image_size(seq.frames[0]))
        return reduced_pairs((read_grey(p) for p in seq.frames), K, config)

    def __len__(self) -> int:
        return len(self.dataset)

    def __getattr__(self, name: str):
        # Everything else (sequences, notes, the split record) is the wrapped dataset's: the data check and
        # the run folder read them through the wrapper.
        if name == "dataset":
            raise AttributeError(name)
        return getattr(self.dataset, name)

    def __getitem__(self, i: int) -> Sample:
        sample = self.dataset[i]
        s, t = self.dataset.index[i]
        pairs = self.pairs[s]
        T, valid = teacher_poses(pairs, t, self.offsets)
        uv, depth, ok = sparse_points(pairs[t] if t < len(pairs) else None)
        return sample.with_(
            teacher_T=torch.from_numpy(T).float(),
            teacher_valid=torch.from_numpy(valid),
            sparse_uv=torch.from_numpy(uv),
            sparse_depth=torch.from_numpy(depth),
            sparse_valid=torch.from_numpy(ok),
        )
