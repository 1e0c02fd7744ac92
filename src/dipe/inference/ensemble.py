"""Several depth models as one: whether a model's errors are its seed's or the recipe's.

Monocular models each learn their own unknown scale, so their depths are averaged in log space after each
is divided by its own median per image: the geometric mean of scale-free depths. An ensemble removes what
the seeds disagree on and keeps what they share, so an ensemble no better than its members says the error
is the recipe's (a bias), not the seed's (a variance).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor

from dipe.inference.images import DepthModel, DepthPrediction, predict_images

__all__ = ["DepthEnsemble"]


class DepthEnsemble:
    """A :class:`~dipe.inference.DepthModel` whose depth is the geometric mean of its members' median-scaled depths.

    Each image's depth has median 1 (for an even pixel count, near 1): an ensemble of monocular models has
    no scale of its own, so evaluate it with median scaling. The members must take one input size.
    """

    def __init__(self, members: Sequence[DepthModel]):
        if not members:
            raise ValueError("an ensemble needs at least one depth model")
        sizes = sorted({(int(m.height), int(m.width)) for m in members})
        if len(sizes) != 1:
            raise ValueError(f"ensemble members must take one input size (height, width), got {sizes}")
        self.members = list(members)
        self.height, self.width = sizes[0]

    def predict_batch(self, images: Tensor) -> Tensor:
        """Depth ``[B, 1, H, W]`` of ``[B, 3, H, W]`` images, median 1 per image."""
        logs = []
        for member in self.members:
            depth = torch.as_tensor(member.predict_batch(images)).float()
            if depth.ndim != 4 or depth.shape[1] != 1:
                raise ValueError(f"a member returned depth of shape {tuple(depth.shape)}, not [B, 1, H, W]")
            if not bool((depth > 0).all()) or not bool(torch.isfinite(depth).all()):
                raise ValueError("a member returned depth that is not positive and finite")
            log = depth.log()
            logs.append(log - log.flatten(1).median(dim=1).values.view(-1, 1, 1, 1))
        shapes = sorted({tuple(x.shape) for x in logs})
        if len(shapes) != 1:
            raise ValueError(f"members returned depths of different shapes: {shapes}")
        return torch.stack(logs).mean(dim=0).exp()

    def predict(self, image: Any, batch_size: int = 8) -> DepthPrediction | list[DepthPrediction]:
        """Depth of images in any common form, each at its own size (as :meth:`DepthEstimator.predict`)."""
        return predict_images(self, image, batch_size)
