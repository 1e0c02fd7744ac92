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
    assert demo_recipes.curve(tmp_path / "pairs_b8_s0", "static") == pytest.approx({98: 0.46, 500: 0.20})
    static = demo_recipes.table(tmp_path, ["pairs_b8"], [0, 1], "static")
    assert "test AbsRel (static pixels) at step" in static and "| 0.200 |" in static
    assert "pairs_b8: final test AbsRel (static pixels) 0.210 ± 0.014 over 2 seed(s)" in static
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


def test_a_last_link_is_scored_under_its_target_and_the_final_checkpoint_survives(tmp_path):
    # keep_checkpoints "last,every=1" makes last.ckpt a link when the run ends on an epoch's last step; the
    # script once scored the epoch file, deleted it and then failed on the dangling link
    ckpts = tmp_path / "checkpoints"
    ckpts.mkdir()
    for stem in ("epoch=00-step=000098", "epoch=04-step=000490", "epoch=05-step=000500"):
        (ckpts / f"{stem}.ckpt").write_bytes(b"x")
    (ckpts / "last.ckpt").symlink_to("epoch=05-step=000500.ckpt")
    found = sorted(ckpts.glob("*.ckpt"))
    assert [c.name for c in demo_recipes.to_score(found)] == [
        "epoch=00-step=000098.ckpt", "epoch=04-step=000490.ckpt", "epoch=05-step=000500.ckpt"]  # fmt: skip
    assert [c.name for c in demo_recipes.to_delete(found)] == ["epoch=00-step=000098.ckpt", "epoch=04-step=000490.ckpt"]
    (ckpts / "last.ckpt").unlink()  # a run stopped mid-epoch: last.ckpt is a file of its own, kept
    (ckpts / "last.ckpt").write_bytes(b"y")
    found = sorted(ckpts.glob("*.ckpt"))
    assert "last.ckpt" in [c.name for c in demo_recipes.to_score(found)]
    assert "last.ckpt" not in [c.name for c in demo_recipes.to_delete(found)]
