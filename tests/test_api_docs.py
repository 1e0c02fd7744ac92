"""The API reference (docs/api, Sphinx) builds from the docstrings with warnings as errors and every
cross-reference resolved (``nitpicky``), and a reference to a name that does not exist fails the build."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import pytest

# Sphinx's napoleon reads autodoc's options the old way (a deprecation warning per docstring, not ours).
pytestmark = pytest.mark.filterwarnings("ignore:The mapping interface for autodoc options")

ROOT = Path(__file__).resolve().parents[1]
API = ROOT / "docs" / "api"


def _build(source: Path, out: Path) -> int:
    """``python -m sphinx -W --keep-going -E -b html`` in this process (torch and dipe are imported once)."""
    pytest.importorskip("sphinx")
    from sphinx.cmd.build import build_main

    return build_main(["-W", "--keep-going", "-E", "-q", "-b", "html", "-d", str(out / ".doctrees"), str(source),
                       str(out)])  # fmt: skip


@pytest.fixture
def own_sys_path(monkeypatch):
    """conf.py puts the checkout's src/ first on sys.path; undone after the test."""
    monkeypatch.setattr(sys, "path", list(sys.path))
    return monkeypatch


@pytest.mark.slow
def test_the_api_reference_builds_with_warnings_as_errors(tmp_path, own_sys_path, capsys):
    out = tmp_path / "html"
    code = _build(API, out)
    warnings = capsys.readouterr().err
    assert code == 0, f"the API reference has warnings:\n{warnings[-4000:]}"
    pages = {path.stem: path.read_text(encoding="utf-8") for path in out.glob("*.html")}
    expected = {  # page -> objects it must document (their anchors)
        "masks": ["dipe.masks.outlier_mask", "dipe.masks.auto_mask", "dipe.masks.min_reprojection_mask"],
        "geometry": ["dipe.geometry.warp", "dipe.geometry.disp_to_depth", "dipe.geometry.backproject"],
        "photometric": ["dipe.photometric.photometric_error", "dipe.photometric.smoothness_loss"],
        "objective": ["dipe.objective.dipe_objective", "dipe.objective.ObjectiveConfig",
                      "dipe.objective.ObjectiveConfig.outlier_lower", "dipe.objective.ObjectiveConfig.multiscale"],
        "inference": ["dipe.inference.DepthEstimator", "dipe.inference.DepthEstimator.from_checkpoint",
                      "dipe.inference.PoseEstimator.from_pretrained", "dipe.inference.INFERENCE_OVERRIDES",
                      "dipe.inference.DepthEnsemble"],
        "models": ["dipe.models.DepthNet", "dipe.models.PoseNet", "dipe.models.checkpoint.load_networks"],
        "data": ["dipe.data.Sample", "dipe.data.Batch", "dipe.data.folder.FolderDataset",
                 "dipe.data.kitti.KittiRawDataset", "dipe.data.augment.crop_sample"],
        "two_view": ["dipe.two_view.pair_geometry"],
        "training": ["dipe.training.step.compute_losses", "dipe.training.step.StepOutput"],
        "evaluation": ["dipe.evaluation.depth_metrics"],
        "config": ["dipe.config.RunConfig"],
    }  # fmt: skip
    for page, anchors in expected.items():
        assert page in pages, f"no {page}.html in {sorted(pages)}"
        for anchor in anchors:
            assert f'id="{anchor}"' in pages[page], f"{page}.html does not document {anchor}"
    # the from_checkpoint of each estimator returns that estimator (not the private base class)
    assert "_Estimator" not in pages["inference"] and "_E<" not in pages["inference"]


def test_a_reference_to_a_name_that_does_not_exist_fails_the_build(tmp_path, own_sys_path, capsys):
    """A tiny copy of the reference (the real conf.py) with one module whose docstring names
    ``dipe.masks.outlier_mask`` (which exists) and ``dipe.nope`` (which does not)."""
    source = tmp_path / "src"
    source.mkdir()
    shutil.copy(API / "conf.py", source / "conf.py")
    (source / "index.md").write_text(
        "# Tiny\n\n```{eval-rst}\n.. autofunction:: dipe.masks.outlier_mask\n\n.. automodule:: badref_module\n```\n"
    )
    (tmp_path / "badref_module.py").write_text(
        '"""A module of the test."""\n\n\n'
        "def keep() -> None:\n"
        '    """Calls :func:`dipe.masks.outlier_mask`, then :func:`dipe.nope`."""\n'
    )
    own_sys_path.syspath_prepend(str(tmp_path))
    code = _build(source, tmp_path / "html")
    warnings = capsys.readouterr().err
    assert code != 0
    problems = [line for line in warnings.splitlines() if "WARNING" in line]
    assert len(problems) == 1 and "reference target not found: dipe.nope" in problems[0], warnings
    assert "badref_module" in problems[0]  # the message names where the bad reference is
