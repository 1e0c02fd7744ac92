"""bench/demo_recipes.py: the learning-curve table is read back from the run folders as they are written
(per-epoch checkpoints scored into curve/<checkpoint>/metrics.json, the run's log line of its speed)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

import demo_recipes  # noqa: E402


def _fake_run(out: Path, name: str, seed: int, points: dict[str, float], final_step: int, speed: str) -> None:
    folder = out / f"{name}_s{seed}"
    for stem, abs_rel in points.items():
        (folder / "curve" / stem).mkdir(parents=True)
        metrics = {"abs_rel": abs_rel, "static": {"abs_rel": abs_rel + 0.01, "pixels": 10}}
        (folder / "curve" / stem / "metrics.json").write_text(json.dumps(metrics))
    (folder / "train").mkdir(parents=True)
    (folder / "train" / "dipe_stage_done.json").write_text(json.dumps({"global_step": final_step}))
    (folder / "curve.done").write_text("")
    (out / f"{name}_s{seed}.log").write_text(f"  measured 1.25 steps/s ({speed} s/step); 500 steps expected\n")


def test_curves_are_read_by_step_and_the_table_pairs_samples_and_seeds(tmp_path):
    _fake_run(tmp_path, "pairs_b8", 0, {"epoch=00-step=000098": 0.45, "last": 0.19}, 500, "0.800")
    _fake_run(tmp_path, "pairs_b8", 1, {"epoch=00-step=000098": 0.40, "last": 0.21}, 500, "0.810")
    _fake_run(tmp_path, "pairs_b4", 0, {"epoch=00-step=000196": 0.39, "last": 0.18}, 1000, "0.550")
    assert demo_recipes.curve(tmp_path / "pairs_b8_s0") == {98: 0.45, 500: 0.19}
    assert demo_recipes.seconds_per_step(tmp_path / "pairs_b4_s0.log") == pytest.approx(0.55)
    text = demo_recipes.table(tmp_path, ["pairs_b8", "pairs_b4", "all_b8"], [0, 1])
    assert "| pairs_b8 | 0 | 98 (784): 0.450, 500 (4000): 0.190 | 0.190 | 0.8 |" in text
    assert "| pairs_b4 | 0 | 196 (784): 0.390, 1000 (4000): 0.180 | 0.180 | 0.55 |" in text  # batch 4: samples
    assert "pairs_b8: final test AbsRel 0.200 ± 0.014 over 2 seed(s)" in text
    assert "all_b8" not in text  # not run: no row
    (tmp_path / "pairs_b4_s0" / "train" / "dipe_stage_done.json").unlink()  # a run stopped before its end
    assert demo_recipes.curve(tmp_path / "pairs_b4_s0") == {196: 0.39}
    text = demo_recipes.table(tmp_path, ["pairs_b4"], [0])
    assert "| stopped at step 196 |" in text and "pairs_b4: final" not in text


def test_unknown_candidates_are_refused_by_name(capsys):
    with pytest.raises(SystemExit):
        demo_recipes.main(["--data", "d", "--candidates", "pairs_b8,bigger", "--report"])
    assert "unknown candidates ['bigger']" in capsys.readouterr().err
