"""``objective.outlier_statistics: kept``, a named alternative to the paper's outlier mask: its band's
``mu`` and ``sigma`` come from the pixels the other masks keep. Hand-worked cases; the default stays the
paper's."""

from __future__ import annotations

import pytest
import torch
from test_objective import OFFSETS, _random_problem

from dipe.masks import outlier_mask, outlier_mask_over_kept
from dipe.objective import ObjectiveConfig, dipe_objective


def test_statistics_over_the_kept_pixels_by_hand():
    # one sample, one view, 10 pixels: eight at 0.1 and 0.3 alternately, two at 1.0 that the other masks drop
    values = torch.tensor([0.1, 0.3, 0.1, 0.3, 0.1, 0.3, 0.1, 0.3, 1.0, 1.0])
    errors = values.view(1, 1, 1, 1, 10)
    keep = (values < 1.0).view(1, 1, 1, 1, 10)
    # kept: mu 0.2, unbiased sigma sqrt(8 * 0.01 / 7) = 0.106904; band (0.093096, 0.253452): 0.1 in, 0.3 out
    got = outlier_mask_over_kept(errors, keep, lower=1.0, upper=0.5).view(-1).tolist()
    assert got == [True, False] * 4 + [False, False]
    # the paper's statistics over all 10: mu 0.36, sigma 0.3718; band (-0.0118, 0.5459): 0.1 and 0.3 in
    assert outlier_mask(errors, 1.0, 0.5).view(-1).tolist() == [True] * 8 + [False, False]


def test_all_kept_is_the_paper_and_statistics_stay_per_sample():
    g = torch.Generator().manual_seed(0)
    errors = torch.rand(3, 2, 1, 8, 16, generator=g)
    everything = torch.ones_like(errors, dtype=torch.bool)
    assert torch.equal(outlier_mask_over_kept(errors, everything), outlier_mask(errors))
    # sample 1 keeps fewer than 2 pixels: it falls back to all of them; the others are untouched by it
    keep = torch.rand(3, 2, 1, 8, 16, generator=g) > 0.3
    keep[1] = False
    keep[1, 0, 0, 0, 0] = True
    got = outlier_mask_over_kept(errors, keep)
    assert torch.equal(got[1], outlier_mask(errors[1:2])[0])
    alone = outlier_mask_over_kept(errors[2:3], keep[2:3])
    assert torch.equal(got[2], alone[0])
    with pytest.raises(ValueError, match="keep must have the shape"):
        outlier_mask_over_kept(errors, keep[:, :1])
    with pytest.raises(ValueError, match="non-negative"):
        outlier_mask_over_kept(errors, keep, lower=-1.0)


def test_objective_option_changes_only_the_outlier_mask_and_the_default_is_the_paper():
    images, disps, T, K = _random_problem()
    paper = dipe_objective(images, OFFSETS, disps, T, K, ObjectiveConfig())
    default = ObjectiveConfig()
    assert default.outlier_statistics == "all"
    kept = dipe_objective(images, OFFSETS, disps, T, K, ObjectiveConfig(outlier_statistics="kept"))
    for r, (a, b) in enumerate(zip(paper.scales, kept.scales, strict=True)):
        for name in ("in_image", "auto", "min_reprojection"):
            assert torch.equal(a.masks[name], b.masks[name]), (r, name)
        others = a.masks["in_image"] & a.masks["auto"] & a.masks["min_reprojection"]
        expected = outlier_mask_over_kept(a.errors, others)
        assert torch.equal(b.masks["outlier"], expected), r
        assert torch.equal(b.masks["final"], expected & others), r
    assert not all(
        torch.equal(a.masks["outlier"], b.masks["outlier"]) for a, b in zip(paper.scales, kept.scales, strict=True)
    )
    assert list(kept.scales[0].masks) == list(paper.scales[0].masks)  # same names, same order
    with pytest.raises(ValueError, match="objective.outlier_statistics must be one of"):
        ObjectiveConfig(outlier_statistics="robust")
