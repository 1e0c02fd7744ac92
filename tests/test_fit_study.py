"""bench/fit_study.py: two seeds of a tiny `dipe fit` on the first 30 frames of the shared KITTI 07 sample, run
side by side; each seed's figures are its own fit's and raw-sample scores, the mean ± sd row is theirs, the
references stand beside them, and a second run reuses the fits."""

from __future__ import annotations

import json
import shutil
import statistics
import sys
from pathlib import Path

import pytest

pytest.importorskip("av")
pytest.importorskip("cv2")

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

import fit_study  # noqa: E402
from test_fit import _small_kitti_clip  # noqa: E402

TINY = ["--steps", "2", "--height", "64", "--width", "192", "--batch-size", "2", "--model.pretrained", "scratch",
        "--data.options.val_fraction", "0.2"]  # fmt: skip


def test_bad_seeds_are_refused_before_anything_runs(tmp_path, capsys):
    for bad in ("1,1", "x", "-1", ""):
        with pytest.raises(SystemExit) as info:
            fit_study.main(["--out", str(tmp_path / "s"), "--seeds", bad])
        assert info.value.code == 2 and "--seeds" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        fit_study.main(["--out", str(tmp_path / "s"), "--clip", "a.mp4"])
    assert "give --clip and --poses together" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()


@pytest.mark.slow
def test_two_seeds_make_one_table_of_their_own_figures_beside_the_references(shared, tmp_path, capsys):
    clip, poses = _small_kitti_clip(shared("kitti_odom_sample"), tmp_path / "clip")
    raw = shared("kitti_raw_sample")
    out = tmp_path / "study"
    argv = ["--out", str(out), "--seeds", "0,1", "--clip", str(clip), "--poses", str(poses), "--raw", str(raw),
            "--", *TINY]  # fmt: skip
    assert fit_study.main(argv) == 0
    text = capsys.readouterr().out
    study = json.loads((out / "study.json").read_text())
    assert study["fit options"] == TINY
    for k in (0, 1):
        fit = json.loads((out / f"seed{k}" / "fit.json").read_text())
        assert fit["seed"] == k and fit["steps"] == 2
        rows = {r["frames"].split(" (")[0]: r for r in fit["pose"]}
        row = study["seeds"][str(k)]
        assert row["all snippets"] == rows["all frames"]["network"][0]
        assert row["held-out tail"] == rows["held-out tail"]["network"][0]
        held = fit["depth_held_out"]["results"]["fitted depth network"]["abs_rel"]
        assert row["the clip's held-out frames"] == held
        scored = json.loads((out / f"seed{k}" / "depth_raw" / "metrics.json").read_text())
        assert row["raw sample"] == scored["abs_rel"] and scored["options"]["median_scaling"] is True
    lines = {line.split(" | ")[0]: line for line in (out / "study.md").read_text().splitlines() if line.startswith("|")}
    raws = [study["seeds"][k]["raw sample"] for k in ("0", "1")]
    mean_row = lines["| **mean ± sd (2 seeds)**"]
    assert f"{statistics.mean(raws):.3f} ± {statistics.stdev(raws):.3f}" in mean_row
    refs = next(line for name, line in lines.items() if name.startswith("| references"))
    constant = json.loads((out / "seed1" / "depth_raw" / "constant.json").read_text())["abs_rel"]
    assert f"{constant:.3f} / " in refs  # one depth for every pixel / the row prior, on the raw sample
    assert mean_row in text
    # A second run reuses every fit and score: no fit is started again.
    assert fit_study.main(argv) == 0
    again = capsys.readouterr().out
    assert "seed 0: reusing" in again and "seed 1: reusing" in again and "started" not in again
    # A raw sample that cannot be scored stops the study with one line, not a traceback.
    shutil.rmtree(out / "seed1" / "depth_raw")
    (tmp_path / "no_raw_frames").mkdir()
    bad = [*argv[: argv.index("--raw") + 1], str(tmp_path / "no_raw_frames"), *argv[argv.index("--raw") + 2 :]]
    assert fit_study.main(bad) == 1
    assert "scoring seed 1 on the raw sample failed" in capsys.readouterr().err
