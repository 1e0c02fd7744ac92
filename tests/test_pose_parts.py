"""The pose error's parts: each mix of the estimate's and the truth's rotation, direction and length is
scored by hand-checkable cases (a direction turned by a known angle, lengths off by one factor)."""

from __future__ import annotations

import numpy as np
import pytest

from dipe.evaluation.pose_parts import mix_steps, pose_error_parts, step_parts
from dipe.evaluation.snippets import snippet_ates


def _rot_y(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


def _drive(n: int = 12) -> np.ndarray:
    """A camera turning 2 degrees per frame about y while its speed grows from 0.5 to 1.6 m per frame."""
    speeds = np.linspace(0.5, 1.6, n - 1)
    rotation = np.repeat(_rot_y(2.0)[None], n - 1, axis=0)
    direction = np.repeat(np.array([[np.sin(np.radians(1.0)), 0.0, np.cos(np.radians(1.0))]]), n - 1, axis=0)
    return mix_steps(rotation, direction, speeds)


def test_step_parts_round_trip_through_mix_steps():
    poses = _drive()
    world = np.eye(4)
    world[:3, :3] = _rot_y(30.0)
    world[:3, 3] = [5.0, -1.0, 2.0]
    parts = step_parts(world @ poses)  # the steps do not depend on where the first camera is
    np.testing.assert_allclose(mix_steps(parts.rotation, parts.direction, parts.length), poses, atol=1e-12)
    np.testing.assert_allclose(parts.length, np.linspace(0.5, 1.6, 11), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(parts.direction, axis=1), 1.0, atol=1e-12)


def test_a_direction_turned_by_5_degrees_is_all_of_the_error():
    gt = _drive()
    p = step_parts(gt)
    turned = (_rot_y(5.0) @ p.direction.T).T
    est = mix_steps(p.rotation, turned, 3.0 * p.length)  # lengths off by one factor: no error in the ATE
    parts = pose_error_parts(est, gt)
    assert parts.direction_error_deg == pytest.approx(5.0, abs=1e-9)
    assert parts.rotation_error_deg == pytest.approx(0.0, abs=1e-6)
    assert parts.length_correlation == pytest.approx(1.0)
    assert parts.ates[("truth", "truth", "truth")] == pytest.approx(0.0, abs=1e-12)
    assert parts.ates[("estimate", "truth", "estimate")] == pytest.approx(0.0, abs=1e-9)
    own = parts.ates[("estimate", "estimate", "estimate")]
    assert own > 0.01
    assert parts.ates[("truth", "estimate", "truth")] == pytest.approx(own, rel=1e-9)
    # the estimate itself scores what the snippet ATE gives it directly
    snips = lambda poses: np.stack([poses[k : k + 5] for k in range(len(poses) - 4)])  # noqa: E731
    assert own == pytest.approx(float(np.mean(snippet_ates(snips(gt), snips(est)))), rel=1e-12)
    # constant lengths cost the accelerating drive something even with every other part true
    assert parts.ates[("truth", "truth", "constant")] > 1e-4
    assert parts.rows()[0][:3] == ["estimate", "estimate", "estimate"]
    assert len(parts.rows()) == 12


def test_constant_lengths_on_a_constant_speed_drive_score_zero_and_have_no_correlation():
    p = step_parts(_drive())
    gt = mix_steps(p.rotation, p.direction, np.full(11, 1.2))
    parts = pose_error_parts(gt, gt)
    assert parts.ates[("estimate", "estimate", "constant")] == pytest.approx(0.0, abs=1e-12)
    assert np.isnan(parts.length_correlation)


@pytest.mark.parametrize(
    "pred, gt, match",
    [
        (np.eye(4)[None], np.eye(4)[None], r"N >= 2"),
        (np.tile(np.eye(4), (6, 1, 1)), np.tile(np.eye(4), (7, 1, 1)), "differ in length"),
        (np.tile(np.eye(4), (3, 1, 1)), np.tile(np.eye(4), (3, 1, 1)), "shorter than a snippet"),
        (np.full((6, 4, 4), np.nan), np.tile(np.eye(4), (6, 1, 1)), "NaN"),
    ],
)
def test_bad_trajectories_are_one_clear_error(pred, gt, match):
    with pytest.raises(ValueError, match=match):
        pose_error_parts(pred, gt)
