"""``dipe ablate``: variants, the noise estimates (frames and seeds), the written reading, the bad inputs,
and (slow) the command end to end: equal steps, seeds, resuming between seeds, --init."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import yaml

from dipe.apps.pipeline.ablation_report import ablation_report, main_table, reading
from dipe.apps.pipeline.checks import check_steps, parse_seeds
from dipe.apps.pipeline.memory import PeakMemory
from dipe.apps.pipeline.presets import load_variants, parse_variants
from dipe.apps.pipeline.results import VariantResult
from dipe.cli import main
from dipe.evaluation.compare import paired_difference, seed_comparison

VARIANTS = load_variants()

ROOT = Path(__file__).resolve().parents[1]


def test_parse_variants():
    assert parse_variants("baseline, dipe") == ["baseline", "dipe"]
    with pytest.raises(ValueError, match="unknown variant 'fancy'"):
        parse_variants("baseline,fancy")
    with pytest.raises(ValueError, match="twice"):
        parse_variants("dipe,dipe")
    with pytest.raises(ValueError, match="no variant"):
        parse_variants(" , ")


def test_variants_switch_only_the_objective_as_in_table_two():
    from dipe.objective import ObjectiveConfig

    on = {n: ObjectiveConfig(**VARIANTS[n].objective) for n in ("baseline", "outlier", "weighted", "dipe")}
    assert [c.outlier_mask for c in on.values()] == [False, True, False, True]
    assert [c.multiscale for c in on.values()] == ["plain", "plain", "weighted", "weighted"]
    assert on["dipe"] == ObjectiveConfig()  # the last row is the paper's default objective
    for c in on.values():
        assert c.in_image_mask and c.auto_mask and c.min_reprojection


@pytest.mark.parametrize("name", ["baseline", "outlier", "weighted", "dipe"])
def test_variants_agree_with_the_ablation_configs(name):
    path = ROOT / "src" / "dipe" / "configs" / f"ablation_{name}.yaml"
    if not path.is_file():
        pytest.skip(f"{path} not in this checkout")
    from dipe.config import load_config

    from_file = load_config(path).objective
    from dipe.objective import ObjectiveConfig

    assert ObjectiveConfig(**VARIANTS[name].objective) == from_file


def test_paired_difference_hand_cases():
    names = [f"test/000/{i:06d}" for i in range(40)]
    base = {n: 0.3 for n in names}
    better = {n: 0.2 for n in names}
    d = paired_difference(better, base)
    assert d.value == pytest.approx(-0.1) and d.low == pytest.approx(-0.1) and d.high == pytest.approx(-0.1)
    assert d.significant and d.images == 40
    rng = np.random.default_rng(1)
    noisy = {n: 0.3 + rng.normal(0, 0.05) for n in names}
    symmetric = {n: 0.3 - (noisy[n] - 0.3) for n in names}  # mirror image: the opposite difference
    d = paired_difference(noisy, base)
    assert d.low < d.value < d.high
    mirrored = paired_difference(symmetric, base)
    assert mirrored.value == pytest.approx(-d.value)
    # Weights: a class metric averaged by pixels.
    w = {n: (10.0 if i < 20 else 0.0) for i, n in enumerate(names)}
    half = {n: (0.2 if i < 20 else 0.9) for i, n in enumerate(names)}
    assert paired_difference(half, base, w).value == pytest.approx(-0.1)
    assert paired_difference({}, base).images == 0


def test_block_bootstrap_is_wider_than_independent_frames_for_correlated_errors():
    """Neighbouring frames carry nearly the same error: treating them as independent would overstate
    certainty. With blocks of 8 correlated frames the interval must be wider than with blocks of 1."""
    rng = np.random.default_rng(0)
    names = [f"test/000/{i:06d}" for i in range(64)]
    per_block = rng.normal(0, 0.05, 8).repeat(8)
    v = {n: 0.3 + per_block[i] for i, n in enumerate(names)}
    b = dict.fromkeys(names, 0.3)
    wide = paired_difference(v, b, block=8)
    narrow = paired_difference(v, b, block=1)
    assert (wide.high - wide.low) > 1.5 * (narrow.high - narrow.low)


def _result(
    name: str, abs_rels: list[float], oncoming: float, steps: int = 100, seed: int = 0, target: int = 0
) -> VariantResult:
    names = [f"test/000/{i:06d}" for i in range(len(abs_rels))]
    metrics = dict(abs_rel=float(np.mean(abs_rels)), sq_rel=1.0, rmse=5.0, rmse_log=0.3, a1=0.6, a2=0.8, a3=0.9)
    ref = dict(abs_rel=0.40, sq_rel=4.0, rmse=9.0, rmse_log=0.43, a1=0.4, a2=0.7, a3=0.87)
    return VariantResult(
        name=name, description=VARIANTS[name].description, objective=VARIANTS[name].objective,
        depth={"all": metrics, "static": metrics, "same_direction": metrics,
               "oncoming": dict(metrics, abs_rel=oncoming)},
        pixels={"static": 1000, "same_direction": 10, "oncoming": 20},
        reference={"all": ref, "static": ref, "same_direction": ref, "oncoming": ref},
        pose_ate=0.05, trajectory_ate=0.5, global_step=steps, train_wall_s=60.0, eval_wall_s=5.0,
        peak_rss_mib=2000.0, start_rss_mib=500.0,
        per_image=dict(zip(names, abs_rels, strict=True)),
        per_image_class={"oncoming": {n: [oncoming, 20.0] for n in names}},
        seed=seed, target_steps=target,
    )


def test_reading_says_better_only_beyond_noise_and_mentions_what_is_not_measured():
    rng = np.random.default_rng(0)
    base = list(0.30 + rng.normal(0, 0.02, 48))
    results = [
        _result("baseline", base, 0.5),
        _result("outlier", [x - 0.05 for x in base], 0.4),  # clearly better on every frame
        # noise only: +-0.02 in alternating blocks of 8 frames, mean difference 0
        _result("weighted", [x + (0.02 if (i // 8) % 2 else -0.02) for i, x in enumerate(base)], 0.5),
        _result("dipe", [x + 0.04 for x in base], 0.6, steps=60),  # clearly worse
    ]
    text = reading(results)
    joined = "\n".join(text)
    assert "Lowest AbsRel: **outlier**" in text[0] and "Every variant beats the reference" in text[0]
    line = {r: next(t for t in text if t.startswith(f"**{r}** vs baseline")) for r in ("outlier", "weighted", "dipe")}
    assert "better than the baseline beyond the evaluation noise" in line["outlier"]
    assert "On oncoming cars: 0.400 vs 0.500" in line["outlier"] and "lower" in line["outlier"]
    assert "within the evaluation noise" in line["weighted"]
    assert "worse than the baseline beyond" in line["dipe"]
    assert "not the same number of steps (60..100)" in joined
    assert "seed-to-seed variation" in joined


def test_reading_without_a_baseline_and_a_variant_behind_the_reference():
    results = [_result("dipe", [0.5] * 10, 0.5), _result("outlier", [0.3] * 10, 0.3)]
    text = reading(results)
    assert "dipe did not learn enough" in text[0]
    assert any("No baseline" in t for t in text)


def test_ablation_report_has_every_metric_per_class_time_and_memory(tmp_path):
    rng = np.random.default_rng(0)
    results = [_result("baseline", list(0.3 + rng.normal(0, 0.02, 16)), 0.5), _result("dipe", [0.25] * 16, 0.4)]
    header = {"seed": 0, "minutes": 5, "precision": "bf16-mixed", "device": "cpu", "machine": "test box",
              "command": "dipe ablate"}
    report = ablation_report(results, {}, header)
    md = report.markdown()
    for word in ("AbsRel", "SqRel", "RMSE log", "δ<1.25³", "steps", "train (s)", "peak RSS (MiB)",
                 "oncoming cars", "cars, same direction", "static scene", "row-prior reference", "ATE"):
        assert word in md, word
    assert "| **dipe** |" in md  # best row in bold
    assert "| baseline | M_p + M_a + M_mr, plain multi-scale | 0.295 | 1.000 |" in md
    assert "| 100 | 60 | 2000 |" in md  # steps, train seconds, peak MiB


def test_peak_memory_sees_an_allocation():
    import time

    with PeakMemory(interval_s=0.01) as m:
        block = np.full(256 * 2**20 // 8, 1.0)  # 256 MiB of fresh pages, all written
        time.sleep(0.3)
        kept = float(block[::4096].sum())
        del block
    assert kept > 0
    assert m.peak_mib - m.start_mib > 128


def test_cli_errors_before_work(tmp_path, capsys):
    out = tmp_path / "ab"
    assert main(["ablate", "--minutes", "0", "--out", str(out)]) == 2
    assert "--minutes" in capsys.readouterr().err
    assert main(["ablate", "--variants", "baseline,nope", "--out", str(out)]) == 2
    assert "unknown variant 'nope'" in capsys.readouterr().err
    assert main(["ablate", "--config", str(tmp_path / "missing.yaml"), "--out", str(out)]) == 2
    assert "missing.yaml" in capsys.readouterr().err
    assert not out.exists()


def test_config_must_be_the_synthetic_benchmark(tmp_path, capsys):
    cfg = tmp_path / "kitti.yaml"
    cfg.write_text(yaml.safe_dump({"data": {"dataset": "kitti", "root": str(tmp_path)}}))
    data = tmp_path / "data"
    from dipe.synth import SynthConfig, generate

    generate(data, SynthConfig.preset("tiny", test_frames=7), progress=False)
    assert main(["ablate", "--config", str(cfg), "--data", str(data), "--out", str(tmp_path / "o"),
                 "--minutes", "1"]) == 2
    assert "must use dataset 'synth'" in capsys.readouterr().err


def test_variants_are_read_from_the_packaged_yaml(tmp_path, monkeypatch):
    """The ablation's variants are their YAML files: editing one changes the variant and its run config."""
    import shutil

    import dipe.config
    from dipe.apps.ablate import AblationOptions
    from dipe.apps.pipeline.presets import load_variant
    from dipe.apps.pipeline.runs import run_settings
    from dipe.synth import SynthConfig, generate

    assert VARIANTS["outlier"].objective["outlier_mask"] is True
    assert VARIANTS["outlier"].description == "baseline + outlier mask M_ol"
    copy = tmp_path / "configs"
    shutil.copytree(dipe.config.PACKAGED_CONFIGS, copy)
    path = copy / "ablation_outlier.yaml"
    path.write_text(path.read_text().replace("multiscale: plain", "multiscale: weighted\n  outlier_upper: 0.9"))
    monkeypatch.setattr(dipe.config, "PACKAGED_CONFIGS", copy)
    edited = load_variant("outlier")
    assert edited.objective["multiscale"] == "weighted" and edited.objective["outlier_upper"] == 0.9
    data = tmp_path / "data"
    generate(data, SynthConfig.preset("tiny", test_frames=7), progress=False)
    config = run_settings(AblationOptions(out=tmp_path / "o", steps=7), data, "cpu", edited, 3, tmp_path / "run")
    assert config.objective.multiscale == "weighted" and config.objective.outlier_upper == 0.9
    assert config.trainer.max_steps == 7 and config.trainer.seed == 3 and config.trainer.devices == 1
    # the demo pools the pose network's frames; the study keeps the paper's full-resolution pose input,
    # unless asked
    assert config.model.pose_downsample == 1
    asked = AblationOptions(out=tmp_path / "o", steps=7, overrides={"model.pose_downsample": 2})
    assert run_settings(asked, data, "cpu", edited, 3, tmp_path / "run").model.pose_downsample == 2


@pytest.mark.parametrize("text,message", [("", "no seed"), (" , ", "no seed"), ("0,1,0", "twice"),
                                          ("0,x", "'x' is not an integer"), ("1.5", "'1.5' is not an integer"),
                                          ("-1", "-1 is out of range"), ("4294967296", "from 0 to 4294967295")])
def test_bad_seeds(text, message):
    with pytest.raises(ValueError, match=message):
        parse_seeds(text)


def test_seeds_and_steps_parse():
    assert parse_seeds("0, 1,2") == [0, 1, 2] and parse_seeds([4]) == [4]
    assert check_steps(3) == 3
    for bad in (0, -2, 1.5, True):
        with pytest.raises(ValueError, match="--steps must be a positive number"):
            check_steps(bad)


@pytest.mark.parametrize("argv,message", [
    (["--steps", "0"], "--steps must be a positive number of optimiser steps, got '0'"),
    (["--steps", "x"], "--steps must be a positive number of optimiser steps, got 'x'"),
    (["--seeds", ""], "--seeds names no seed"),
    (["--seeds", "0,0"], "names a seed twice"),
    (["--seeds", "0,one"], "'one' is not an integer seed"),
    (["--eval-max-images", "-2"], "--eval-max-images must be 0 (every test frame) or a positive count, got -2"),
])
def test_cli_bad_steps_and_seeds_are_one_error_before_work(tmp_path, capsys, argv, message):
    out = tmp_path / "ab"
    assert main(["ablate", *argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("error") == 1
    assert not out.exists()


def test_seed_comparison_hand_cases():
    c = seed_comparison({0: 0.20, 1: 0.22, 2: 0.21}, {0: 0.30, 1: 0.31, 2: 0.29})
    assert c.differences == pytest.approx((-0.10, -0.09, -0.08)) and c.mean == pytest.approx(-0.09)
    assert c.variant_std == pytest.approx(0.01) and c.baseline_std == pytest.approx(0.01)
    assert c.spread == pytest.approx(0.01) and c.exceeds_spread
    mixed = seed_comparison({0: 0.20, 1: 0.32}, {0: 0.30, 1: 0.30})  # one seed better, one worse
    assert not mixed.exceeds_spread
    small = seed_comparison({0: 0.295, 1: 0.315}, {0: 0.30, 1: 0.32})  # same sign, but inside the spread
    assert small.mean == pytest.approx(-0.005) and not small.exceeds_spread
    assert not seed_comparison({0: 0.2}, {0: 0.3}).exceeds_spread  # one seed: no spread to compare with


def _seeded(name, values, oncoming, steps=100, target=0):
    return [_result(name, [v] * 16, o, steps=steps, seed=s, target=target)
            for s, (v, o) in enumerate(zip(values, oncoming, strict=True))]


def test_reading_and_table_over_seeds():
    results = [
        *_seeded("baseline", [0.30, 0.31, 0.29], [0.50, 0.52, 0.48]),
        *_seeded("outlier", [0.20, 0.22, 0.21], [0.40, 0.42, 0.41]),  # better on every seed, far beyond spread
        *_seeded("weighted", [0.29, 0.32, 0.30], [0.50, 0.53, 0.47]),  # mixed signs: noise
    ]
    text = reading(results)
    line = {r: next(t for t in text if t.startswith(f"**{r}** vs baseline")) for r in ("outlier", "weighted")}
    assert "over seeds 0, 1, 2" in line["outlier"]
    assert "paired differences per seed -0.1000, -0.0900, -0.0800 (mean -0.0900)" in line["outlier"]
    assert "better than the baseline beyond the seed spread" in line["outlier"]
    assert "oncoming cars -0.0900 (spread 0.0200, exceeds the seed spread)" in line["outlier"]
    assert "within the seed spread of the baseline" in line["weighted"]
    assert "static scene" in line["weighted"] and "cars, same direction" in line["weighted"]
    assert "Lowest AbsRel: **outlier** (0.210, mean over seeds)" in text[0]
    md = main_table(results)
    rows = {r[0]: r for r in md.rows}
    assert set(rows) == {"baseline", "outlier", "weighted", "row-prior reference"}  # one row per variant
    assert rows["outlier"][2] == "0.210 ± 0.010"
    assert rows["outlier"][-2] == "0,1,2"
    assert rows["outlier"][-1] == "seed 0: -0.1000, seed 1: -0.0900, seed 2: -0.0800"
    assert rows["baseline"][-1] == "—"


def test_a_run_stopped_before_its_steps_is_flagged_and_left_out_of_the_reading():
    results = [*_seeded("baseline", [0.30, 0.31], [0.5, 0.5], steps=50, target=50),
               *_seeded("dipe", [0.10, 0.11], [0.2, 0.2], steps=50, target=50)]
    results[3].global_step = 31  # seed 1 of dipe was stopped by --minutes
    text = reading(results)
    assert "Excluded from the reading" in text[0] and "dipe (seed 1: 31/50)" in text[0]
    assert not any(t.startswith("**dipe** vs baseline") for t in text)
    assert "Lowest AbsRel: **baseline**" in text[1]
    rows = {r[0]: r for r in main_table(results).rows}
    assert rows["dipe"][9] == "31..50* (stopped by --minutes before 50)"
    assert rows["baseline"][9] == 50


def test_a_run_stopped_by_the_time_cap_leads_the_report_with_how_long_a_full_run_takes():
    """400 steps at the mean measured 0.5 s/step (0.4 and 0.6) = 200 s = 3.3 min."""
    from dipe.apps.pipeline.ablation_report import capped_headline

    results = [*_seeded("baseline", [0.30], [0.5], steps=400, target=400),
               *_seeded("dipe", [0.10], [0.2], steps=31, target=400)]
    results[0].seconds_per_step, results[1].seconds_per_step = 0.4, 0.6
    headline = capped_headline(results, 5)
    assert headline == (
        "1 of 2 runs stopped by the time cap (--minutes 5 per run) before their steps (dipe seed 0 at step 31 of "
        "400): under-trained, flagged in the table and left out of the reading; a run of 400 steps takes about "
        "3.3 min on this machine at the measured 0.5 s/step."
    )
    header = {"seeds": [0], "steps": 400, "minutes": 5, "precision": "32", "device": "cpu", "machine": "box",
              "command": "dipe ablate"}
    assert ablation_report(results, {}, header).markdown().splitlines()[2].startswith(f"**{headline}** Variants")
    results[1].global_step = 400
    assert capped_headline(results, 5) is None
    assert not ablation_report(results, {}, header).markdown().splitlines()[2].startswith("**")
    # A stored record keeps the speed; NaN, written as null, reads back as NaN.
    again = VariantResult.from_dict({**dataclasses.asdict(results[0]), "seconds_per_step": None})
    assert np.isnan(again.seconds_per_step) and again.target_steps == 400


@pytest.fixture(scope="module")
def ablation(tmp_path_factory):
    """A tiny ablation of two variants, two steps, seed 0, with dipe's objective made slow on purpose."""
    import dipe.training.module as module
    from dipe.apps.ablate import AblationOptions, run_ablation
    from dipe.synth import SynthConfig

    out = tmp_path_factory.mktemp("ablate")
    real = module.compute_losses
    slowed = []

    def slow_for_the_outlier_mask(batch, depth_net, pose_net, objective, *args, **kwargs):
        if objective.outlier_mask:
            slowed.append(1)
            import time

            time.sleep(0.5)
        return real(batch, depth_net, pose_net, objective, *args, **kwargs)

    mp = pytest.MonkeyPatch()
    mp.setattr(module, "compute_losses", slow_for_the_outlier_mask)
    options = AblationOptions(out=out, variants=["baseline", "dipe"], steps=2, minutes=5, seeds=[0],
                              synth=SynthConfig.preset("tiny", test_frames=7), progress=False, eval_max_images=3,
                              overrides={"data.batch_size": 2, "data.val_batch_size": 2, "data.num_workers": 0,
                                         "data.val_max_samples": 2})
    lines: list[str] = []
    try:
        result = run_ablation(options, printer=lines.append)
    finally:
        mp.undo()
    return SimpleNamespace(out=out, options=options, result=result, lines=lines, slowed=slowed)


def test_ablation_trains_equal_steps_even_when_one_variant_is_slower(ablation):
    data = json.loads((ablation.out / "ablation.json").read_text())
    assert ablation.slowed  # the dipe variant really was slowed down
    assert [(v["name"], v["seed"], v["global_step"]) for v in data["variants"]] == [("baseline", 0, 2), ("dipe", 0, 2)]
    assert data["steps"] == 2 and data["seeds"] == [0]
    for v in data["variants"]:
        assert not v["stopped_early"] and v["peak_rss_mib"] > 100 and v["train_wall_s"] > 0
        assert 0 < v["depth"]["all"]["abs_rel"] < 5
        assert v["stop_reason"] == "steps" and v["seconds_per_step"] > 0  # its steps, not the 5-minute cap
    assert data["headline"] is None and ablation.result.headline is None
    assert "time cap" not in ablation.result.markdown.read_text()
    assert data["variants"][0]["objective"]["outlier_mask"] is False
    assert data["variants"][1]["objective"]["outlier_mask"] is True
    from dipe.report import broken_links

    assert broken_links(ablation.result.html) == []
    table = (ablation.out / "ablation_table.md").read_text()
    names = [line.split("|")[1].strip(" *") for line in table.splitlines() if line.startswith("| ")][2:]
    assert names == ["baseline", "dipe", "row-prior reference"]  # one row per variant
    for name in ("baseline", "dipe"):
        assert (ablation.out / name / "seed0" / "train" / "config.yaml").is_file()


def test_ablation_reports_what_the_masks_remove_per_variant_and_stores_it_with_each_run(ablation):
    """Before the rerun below adds seed 1: the compact comparison, the table along training, the oracle once
    and each variant's tables, with the numbers of ablation.json, and the counts kept in result.json."""
    from dipe.apps.pipeline.diagnostics import diagnostics_from_dict
    from dipe.apps.pipeline.diagnostics_tables import REMOVAL_COLUMNS
    from dipe.evaluation.mask_diagnostics import DIAGNOSED_MASKS

    data = json.loads((ablation.out / "ablation.json").read_text())["mask_diagnostics"]
    assert data["targets"] == 5 and set(data["variants"]) == {"baseline", "dipe"}
    md = ablation.result.markdown.read_text()
    assert "## What the masks remove, per motion class" in md and "5 evenly spaced test targets" in md
    compact = _md_tables_after(md, "% of (pixel, source) pairs removed on the test targets")
    assert [r[0] for r in compact[1:]] == ["baseline", "dipe", "oracle (true depth and motion)"]
    assert compact[0][2:] == [title for _, _, title in REMOVAL_COLUMNS]
    summaries = {**{n: v["summary"] for n, v in data["variants"].items()},
                 "oracle (true depth and motion)": data["oracle_summary"]}
    for row in compact[1:]:
        for (mask, group, _), cell in zip(REMOVAL_COLUMNS, row[2:], strict=True):
            value = summaries[row[0]][mask][group]
            assert value is None or 0 <= value <= 1
            assert cell == _pct(value), (row[0], mask, group)
    along = _md_tables_after(md, "The same % along training")
    assert [(r[0], r[1]) for r in along[1:]] == [("baseline", "2"), ("dipe", "2")]  # only last.ckpt: the final
    for row in along[1:]:
        point = data["variants"][row[0]]["over_training"][0]
        assert point["step"] == 2 and row[3:] == [_pct(point["summary"][m][g]) for m, g, _ in REMOVAL_COLUMNS]
    # Per variant (seed 0) and the oracle once: the per-class table with one row per mask.
    for caption, counts in (("baseline (seed 0): % of pairs / % of pixels", data["variants"]["baseline"]["trained"]),
                            ("Oracle: % of pairs / % of pixels", data["oracle"])):
        table = _md_tables_after(md, caption)
        assert len(table) == 2 + len(DIAGNOSED_MASKS)
        final = table[[r[0] for r in table].index("final")]
        k = counts["masks"]["final"]["all"]["all"]
        assert final[-1] == f"{_pct(k['pair_fraction'])} / {_pct(k['pixel_fraction'])}"
    base = _md_tables_after(md, "baseline (seed 0): % of pairs / % of pixels")
    assert "outlier (off: not in final)" in [r[0] for r in base]  # the baseline's final has no outlier mask
    # Stored with the run: the counts rebuild the pooled table exactly.
    stored = json.loads((ablation.out / "baseline" / "seed0" / "result.json").read_text())["mask_diagnostics"]
    assert stored["targets"] == 5 and [p["step"] for p in stored["points"]] == [2]
    assert stored["settings"] == {"max_targets": 40, "correct_within": 0.25}
    rebuilt = diagnostics_from_dict(stored["points"][-1]["counts"])
    assert rebuilt.to_dict() == data["variants"]["baseline"]["trained"]
    assert "outlier" not in rebuilt.enabled


def test_rerun_continues_with_missing_seeds_and_redoes_runs_of_other_settings(ablation):
    """Interrupted between seeds: the rerun reuses the finished (variant, seed) runs, trains the missing
    ones, and redoes a run whose stored settings fingerprint differs instead of mixing it in."""
    import dataclasses

    from dipe.apps.ablate import run_ablation

    (ablation.out / "dipe" / "seed0" / "settings.json").write_text('{"fingerprint": "another setting"}')
    more = dataclasses.replace(ablation.options, seeds=[0, 1])
    lines: list[str] = []
    again = run_ablation(more, printer=lines.append)
    status = {(r.name, r.seed): r.status for r in again.results}
    assert status == {("baseline", 0): "reused", ("dipe", 0): "trained", ("baseline", 1): "trained",
                      ("dipe", 1): "trained"}
    assert any("holds a run of other settings; redoing it" in line for line in lines)
    # The reused run's mask diagnostics come from its result.json: nothing recomputed before the next run.
    start = lines.index(next(line for line in lines if "baseline, seed 0" in line))
    block = lines[start + 1 : next(i for i in range(start + 1, len(lines)) if lines[i].startswith("["))]
    assert not any("mask diagnostics at step" in line for line in block)
    assert sum("mask diagnostics at step" in line for line in lines) == 3  # one per trained run
    pooled = json.loads(again.json.read_text())["mask_diagnostics"]["variants"]
    assert pooled["baseline"]["seeds"] == [0, 1] and pooled["baseline"]["trained"]["samples"] == 10
    assert "baseline (seeds 0,1 pooled)" in again.markdown.read_text()
    assert all(r.global_step == 2 for r in again.results)
    fingerprints = {json.loads((ablation.out / n / f"seed{s}" / "result.json").read_text())["fingerprint"]
                    for n in ("baseline", "dipe") for s in (0, 1)}
    assert len(fingerprints) == 4  # a different setting per run, each stored with its run
    md = again.markdown.read_text()
    assert "± " in md and "seed 0: " in md and "seed 1: " in md
    assert "2 seeds each" in md


def test_init_loads_exactly_the_checkpoints_weights_with_a_fresh_optimiser(ablation, tmp_path):
    """--init / model.init_from: at the start of training (after setup, before the first step) every
    network parameter is the checkpoint's, bit for bit; optimiser state and step counter are fresh."""
    import lightning as L
    import torch

    from dipe.apps.ablate import AblationOptions
    from dipe.apps.pipeline.runs import run_settings
    from dipe.training.run import train

    ckpt = ablation.out / "baseline" / "seed0" / "train" / "checkpoints" / "last.ckpt"
    saved = torch.load(ckpt, map_location="cpu", weights_only=True)["state_dict"]
    options = AblationOptions(out=tmp_path, steps=1, init=ckpt, overrides=ablation.options.overrides)
    config = run_settings(options, ablation.out / "data", "cpu", VARIANTS["dipe"], 5, tmp_path / "run")
    assert config.model.init_from == str(ckpt)
    seen = {}

    class Probe(L.Callback):
        def on_train_start(self, trainer, pl_module):
            state = pl_module.state_dict()
            nets = [k for k in saved if k.startswith(("depth_net.", "pose_net."))]
            seen["equal"] = all(torch.equal(state[k].cpu(), saved[k]) for k in nets)
            seen["keys"] = len(nets)
            seen["step"] = trainer.global_step
            seen["optimiser_state"] = sum(len(o.state) for o in trainer.optimizers)
            seen["lr"] = trainer.optimizers[0].param_groups[0]["lr"]

    result = train(config, printer=lambda _: None, extra_callbacks=[Probe()])
    assert seen["equal"] and seen["keys"] > 100
    assert seen["step"] == 0 and seen["optimiser_state"] == 0 and seen["lr"] == config.optim.lr
    assert result.global_step == 1


def test_init_bad_inputs_are_one_clear_error_before_any_training(ablation, tmp_path, capsys):
    import torch

    ckpt = ablation.out / "baseline" / "seed0" / "train" / "checkpoints" / "last.ckpt"
    data = ablation.out / "data"
    foreign = tmp_path / "foreign.ckpt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    garbage = tmp_path / "garbage.ckpt"
    garbage.write_bytes(b"not a checkpoint at all")
    cases = [
        (["--init", str(tmp_path / "missing.ckpt")], "checkpoint not found"),
        (["--init", str(foreign)], "not a dipe training checkpoint"),
        (["--init", str(garbage)], "not a readable checkpoint"),
        (["--init", str(ckpt), "--model.num_layers", "34"], "model.num_layers: checkpoint 18, run 34"),
        (["--init", str(ckpt), "--model.pose_mode", "all"], "model.pose_mode: checkpoint 'pairs', run 'all'"),
        # a demo checkpoint (pose on pooled frames) into the study (full resolution): the same weights' shapes
        (["--init", str(ckpt), "--model.pose_downsample", "2"],
         "model.pose_downsample: checkpoint 1, run 2 (pass --model.pose_downsample 1"),
    ]
    for extra, message in cases:
        out = tmp_path / "out"
        assert main(["ablate", "--data", str(data), "--out", str(out), "--steps", "1", "--variants", "baseline",
                     "--no-progress", *extra]) == 2, extra
        err = capsys.readouterr().err
        assert message in err, (extra, err)
        assert not (out / "baseline").exists()  # nothing trained


def test_dipe_train_takes_init_from_too(ablation, tmp_path, capsys):
    """The same key outside the ablation: a mismatch stops dipe train before its first step."""
    ckpt = ablation.out / "baseline" / "seed0" / "train" / "checkpoints" / "last.ckpt"
    cfg = yaml.safe_load((ablation.out / "baseline" / "seed0" / "train" / "config.yaml").read_text())
    cfg["out"] = str(tmp_path / "run")
    cfg["model"]["num_layers"] = 34
    cfg["model"]["init_from"] = str(ckpt)
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(cfg))
    assert main(["train", "--config", str(path), "--trainer.max_steps", "1"]) == 2
    assert "does not match this run's architecture" in capsys.readouterr().err
    assert not (tmp_path / "run" / "checkpoints").exists()


def _md_tables_after(md: str, caption_start: str) -> list[list[str]]:
    """The Markdown table whose caption starts with ``caption_start``: rows of cells, the --- row left out."""
    lines = md.splitlines()
    i = next(k for k, line in enumerate(lines) if line.startswith(caption_start))
    rows = []
    for line in lines[i + 1 :]:
        if line.startswith("|"):
            cells = [c.strip().strip("*") for c in line.strip().strip("|").split("|")]
            if not all(c and set(c) <= {"-"} for c in cells):
                rows.append(cells)
        elif rows:
            break
    return rows


def _pct(x):
    return "-" if x is None else f"{100 * x:.1f}"


def test_diagnostics_along_training_start_at_the_init_checkpoint(ablation):
    """With --init the start is step 0; the kept epoch checkpoint and last.ckpt (same step) count once."""
    from dipe.apps.pipeline.diagnostics import diagnostics_over_training, training_points
    from dipe.config import load_config

    init = ablation.out / "baseline" / "seed0" / "train" / "checkpoints" / "last.ckpt"
    run = ablation.out / "dipe" / "seed0" / "train"
    points = training_points(run, 2, init=init)
    assert [(p.step, p.checkpoint.name) for p in points] == [(0, "last.ckpt"), (2, "last.ckpt")]
    assert points[0].checkpoint == init
    config = load_config(run / "config.yaml")
    over = diagnostics_over_training(points, config, ablation.out / "data", printer=lambda _: None)
    assert [step for step, _ in over] == [0, 2]
    for _, d in over:
        assert d.samples == 5 and "outlier" in d.enabled
        assert 0 <= d.removed_fraction("outlier", "static") <= 1


def test_training_points_pick_the_kept_checkpoints_evenly(tmp_path):
    from dipe.apps.pipeline.diagnostics import training_points

    ckpts = tmp_path / "train" / "checkpoints"
    ckpts.mkdir(parents=True)
    for step in (10, 20, 30, 40, 50, 60, 70, 80):
        (ckpts / f"epoch={step // 10 - 1:02d}-step={step:06d}.ckpt").write_bytes(b"x")
    (ckpts / "last.ckpt").write_bytes(b"x")
    (ckpts / "notes.txt").write_text("not a checkpoint")
    points = training_points(tmp_path / "train", 80, init=tmp_path / "init.ckpt", limit=4)
    assert [p.step for p in points] == [0, 30, 50, 80]  # first, last and evenly spaced of 0,10..80
    assert points[-1].checkpoint.name == "last.ckpt" and points[0].checkpoint.name == "init.ckpt"
    assert [p.step for p in training_points(tmp_path / "train", 80, limit=20)] == [10, 20, 30, 40, 50, 60, 70, 80]
    assert training_points(tmp_path / "nothing", 5) == []


def test_removal_summary_and_pooling_on_a_hand_made_case():
    """Movers pool every class but static; seeds pool by adding counts, not by averaging fractions."""
    from dipe.apps.pipeline.diagnostics import diagnostics_from_dict, pooled_diagnostics, removal_summary
    from dipe.evaluation.mask_diagnostics import MaskCounts, MaskDiagnostics

    def diag(static_right, static_wrong, same, oncoming):
        d = MaskDiagnostics.empty()
        for mask in ("outlier", "final"):
            d.cells[(mask, "static", "right")] = MaskCounts(5, 10, static_right, 0)
            d.cells[(mask, "static", "wrong")] = MaskCounts(2, 4, static_wrong, 0)
            d.cells[(mask, "same_direction", "wrong")] = MaskCounts(2, 4, same, 0)
            d.cells[(mask, "oncoming", "right")] = MaskCounts(3, 6, oncoming, 0)
        d.samples = 1
        return d

    a, b = diag(3, 1, 4, 6), diag(1, 3, 0, 0)
    s = removal_summary(a)
    assert s["outlier"] == {"static_depth_right": 0.3, "static_depth_wrong": 0.25, "movers": 1.0}
    assert s["final"] == s["outlier"]
    pooled = removal_summary(a + b)["outlier"]  # (3+1)/20, (1+3)/8, (4+6)/20
    assert pooled == {"static_depth_right": 0.2, "static_depth_wrong": 0.5, "movers": 0.5}
    assert removal_summary(MaskDiagnostics.empty())["outlier"]["movers"] is None
    runs = [SimpleNamespace(name="dipe", seed=s, mask_diagnostics={"targets": 1, "points": [
        {"step": 0, "counts": b.to_dict()}, {"step": 9, "counts": d.to_dict()}]}) for s, d in ((0, a), (1, b))]
    seeds, total = pooled_diagnostics(runs)["dipe"]
    assert seeds == [0, 1] and removal_summary(total)["outlier"] == pooled  # the final points, pooled
    assert diagnostics_from_dict(a.to_dict()).to_dict() == a.to_dict()
    with pytest.raises(ValueError, match="not a stored mask diagnostics record"):
        diagnostics_from_dict({"enabled": []})


def test_a_test_split_without_motion_labels_is_named(ablation, tmp_path):
    import shutil

    from dipe.apps.pipeline.diagnostics import missing_labels

    data = tmp_path / "data"
    shutil.copytree(ablation.out / "data", data)
    assert missing_labels(data) is None
    shutil.rmtree(data / "test" / "000" / "motion")
    assert missing_labels(data) == "test sequence 000 has no motion labels"


def test_drop_checkpoints_keeps_the_results_and_a_rerun_reuses_them(ablation, tmp_path):
    """--drop-checkpoints: each run's checkpoints go once its result (metrics, mask diagnostics) is stored,
    a marker says so, and the same command again reuses the stored results without training or diagnosing."""
    import dataclasses

    from dipe.apps.ablate import DROPPED_MARKER, run_ablation

    options = dataclasses.replace(
        ablation.options, out=tmp_path / "dropped", data=ablation.out / "data", variants=["baseline"],
        drop_checkpoints=True,
    )  # fmt: skip
    first = run_ablation(options, printer=lambda line: None)
    run = tmp_path / "dropped" / "baseline" / "seed0"
    assert not list(run.rglob("*.ckpt")) and (run / "train" / DROPPED_MARKER).is_file()
    stored = json.loads((run / "result.json").read_text())
    assert stored["global_step"] == 2 and stored["mask_diagnostics"]["points"]
    lines: list[str] = []
    again = run_ablation(options, printer=lines.append)
    assert [r.status for r in again.results] == ["reused"]
    assert again.results[0].depth == first.results[0].depth
    assert not any("mask diagnostics at step" in line or "train:" in line for line in lines)
    # diagnostics of other settings cannot be recomputed without checkpoints: said, and the stored ones kept
    stored["mask_diagnostics"]["settings"] = {"max_targets": -1}
    (run / "result.json").write_text(json.dumps(stored))
    lines.clear()
    run_ablation(options, printer=lines.append)
    assert any("not recomputed, the checkpoints" in line for line in lines)


# --- every seed its own warm start (--init with {seed}, or {init_seed} with --init-seeds): which checkpoint
# each run starts from, the checks before any training, the report. Training and evaluation are replaced by
# a record of what each run was given, so these run in seconds.


@pytest.fixture
def recorded_training(monkeypatch):
    """run_ablation with train/evaluate replaced: each run records (seed, model.init_from, its folder) and gets
    the AbsRel ``values(variant, init path, seed)`` (default 0.3)."""
    import dipe.apps.ablate as ablate
    from dipe.apps.pipeline.diagnostics import CORRECT_WITHIN, MAX_TARGETS

    seen: list[tuple[int, str | None, Path]] = []
    state = SimpleNamespace(seen=seen, values=lambda variant, init, seed: 0.3)

    def train_stage(config, printer):
        seen.append((config.trainer.seed, config.model.init_from, Path(config.out)))
        return SimpleNamespace(status="trained", global_step=config.trainer.max_steps, checkpoint=None)

    def variant_result(variant, evaluation, training, wall, memory, previous, seed, steps, fingerprint, settings):
        value = state.values(variant.name, seen[-1][1], seed)
        r = _result(variant.name, [value] * 4, value + 0.1, steps=steps, seed=seed, target=steps)
        r.fingerprint, r.settings = fingerprint, settings
        r.mask_diagnostics = {"settings": {"max_targets": MAX_TARGETS, "correct_within": CORRECT_WITHIN}}
        return r

    monkeypatch.setattr(ablate, "train_stage", train_stage)
    monkeypatch.setattr(ablate, "evaluate_run", lambda *args, **kwargs: None)
    monkeypatch.setattr(ablate, "variant_result", variant_result)
    monkeypatch.setattr(ablate, "oracle_diagnostics", lambda *args, **kwargs: None)
    return state


def _warm_copies(ablation, folder: Path, seeds) -> str:
    """Copies of the fixture's checkpoint as each seed's warm start; returns the {seed}-free folder pattern."""
    import shutil

    ckpt = ablation.out / "baseline" / "seed0" / "train" / "checkpoints" / "last.ckpt"
    for k in seeds:
        (folder / f"s{k}").mkdir(parents=True, exist_ok=True)
        shutil.copy(ckpt, folder / f"s{k}" / "last.ckpt")
    return str(folder)


def test_a_per_seed_init_starts_each_seed_from_its_own_checkpoint(ablation, recorded_training, tmp_path):
    from dipe.apps.ablate import run_ablation

    warm = _warm_copies(ablation, tmp_path / "warm", (0, 1))
    options = dataclasses.replace(ablation.options, out=tmp_path / "own", data=ablation.out / "data",
                                  seeds=[0, 1], init=Path(warm) / "s{seed}" / "last.ckpt",
                                  variants=["baseline", "outlier"])  # fmt: skip
    recorded_training.values = lambda v, init, seed: 0.30 + 0.01 * seed - (0.02 if v == "outlier" else 0.0)
    result = run_ablation(options, printer=lambda _: None)
    started = [(seed, init, run.relative_to(tmp_path / "own")) for seed, init, run in recorded_training.seen]
    assert started == [
        (0, f"{warm}/s0/last.ckpt", Path("baseline/seed0/train")),
        (0, f"{warm}/s0/last.ckpt", Path("outlier/seed0/train")),
        (1, f"{warm}/s1/last.ckpt", Path("baseline/seed1/train")),
        (1, f"{warm}/s1/last.ckpt", Path("outlier/seed1/train")),
    ]
    # pooled over seeds by the pattern; each run's own checkpoint is its init_seed and in its fingerprint
    assert {r.settings["model.init_from"] for r in result.results} == {f"{warm}/s{{seed}}/last.ckpt"}
    assert [r.init_seed for r in result.results] == [0, 0, 1, 1]
    data = json.loads(result.json.read_text())
    assert data["init"] == f"{warm}/s{{seed}}/last.ckpt"
    (spread,) = [row for row in data["warm_start_spread"] if row["pixels"] == "all"]
    assert spread["pairs"] == [[0, 0], [1, 1]] and spread["differences"] == pytest.approx([-0.02, -0.02])
    assert spread["variance"] is None  # one arm seed per warm start: the two sources are not separable
    md = result.markdown.read_text()
    assert "## Warm starts and arm seeds" in md and "cannot be told apart" in md
    assert "every seed its own warm start (seed k continues warm start k): the weights of" in md


def test_crossed_warm_starts_and_arm_seeds_give_the_interval_and_the_split(ablation, recorded_training, tmp_path):
    """3 warm starts x 2 arm seeds in one command, the differences the hand-made table of
    test_dose_response (warm share 0.01 / 0.0102)."""
    from dipe.apps.ablate import run_ablation

    warm = _warm_copies(ablation, tmp_path / "warm", (0, 1, 2))
    table = {(0, 0): 0.10, (0, 1): 0.12, (1, 0): 0.00, (1, 1): 0.02, (2, 0): -0.10, (2, 1): -0.08}

    def values(variant, init, seed):
        j = int(Path(init).parent.name[1:])
        return 0.30 + 0.01 * j + 0.003 * seed + (table[j, seed] if variant == "outlier" else 0.0)

    recorded_training.values = values
    options = dataclasses.replace(ablation.options, out=tmp_path / "crossed", data=ablation.out / "data",
                                  seeds=[0, 1], init_seeds=[0, 1, 2], init=Path(warm) / "s{init_seed}" / "last.ckpt",
                                  variants=["baseline", "outlier"])  # fmt: skip
    result = run_ablation(options, printer=lambda _: None)
    runs = [(seed, Path(init).parent.name, str(run.relative_to(tmp_path / "crossed")))
            for seed, init, run in recorded_training.seen]  # fmt: skip
    assert len(runs) == 12 and runs[:3] == [(0, "s0", "baseline/init0/seed0/train"),
                                            (0, "s0", "outlier/init0/seed0/train"),
                                            (1, "s0", "baseline/init0/seed1/train")]  # fmt: skip
    assert runs[-1] == (1, "s2", "outlier/init2/seed1/train")
    assert (tmp_path / "crossed" / "outlier" / "init2" / "seed1" / "result.json").is_file()
    data = json.loads(result.json.read_text())
    assert data["init_seeds"] == [0, 1, 2]
    (spread,) = [row for row in data["warm_start_spread"] if row["pixels"] == "all"]
    assert spread["pairs"] == [[j, k] for j in range(3) for k in range(2)]
    assert spread["differences"] == pytest.approx([table[j, k] for j in range(3) for k in range(2)])
    half = 4.303 * 0.1 / np.sqrt(3)  # warm-start means 0.11 / 0.01 / -0.09
    assert (spread["mean"], spread["low"], spread["high"]) == pytest.approx((0.01, 0.01 - half, 0.01 + half))
    assert spread["variance"]["warm_share"] == pytest.approx(0.01 / 0.0102)
    md = result.markdown.read_text()
    assert "w0s1: +0.1200" in md and "| 98% | 2% |" in md
    assert "(warm starts 0, 1, 2, each continued with every seed)" in md and "2 seeds x 3 warm starts each." in md
    rows = {r[0]: r for r in main_table(result.results).rows}  # paired by (warm start, seed), not by seed alone
    assert rows["outlier"][-1].startswith("w0s0: +0.1000, w0s1: +0.1200, w1s0: +0.0000")
    assert rows["outlier"][-2] == "0,1"


def test_a_missing_per_seed_checkpoint_is_named_before_any_training(ablation, recorded_training, tmp_path, capsys):
    warm = _warm_copies(ablation, tmp_path / "warm", (0,))
    out = tmp_path / "out"
    argv = ["ablate", "--data", str(ablation.out / "data"), "--out", str(out), "--steps", "1", "--no-progress",
            "--variants", "baseline", "--seeds", "0,1", "--init", f"{warm}/s{{seed}}/last.ckpt"]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"--init for seed 1: checkpoint not found: {warm}/s1/last.ckpt" in err and err.count("\n") == 1
    assert not out.exists() and recorded_training.seen == []  # nothing trained, no run folder
    # in a dose-response study every density's warm starts are checked before the first density trains
    assert main(["ablate", *argv[3:], "--traffic", "1,4", "--init", f"{warm}/s{{seed}}_t{{traffic}}.ckpt"]) == 2
    assert f"--init for traffic 1, seed 0: checkpoint not found: {warm}/s0_t1.ckpt" in capsys.readouterr().err
    assert not out.exists() and recorded_training.seen == []
    # warm starts trained differently: refused naming the key
    import torch

    other = torch.load(f"{warm}/s0/last.ckpt", map_location="cpu", weights_only=True)
    other["dipe_config"]["objective"]["outlier_mask"] = True
    (tmp_path / "warm" / "s1").mkdir()
    torch.save(other, tmp_path / "warm" / "s1" / "last.ckpt")
    assert main(argv) == 2
    assert "warm starts of one comparison differ in 'objective.outlier_mask'" in capsys.readouterr().err
    assert not out.exists() and recorded_training.seen == []
    assert main([*argv[:-2], "--init-seeds", "0,0", "--init", f"{warm}/s{{init_seed}}/last.ckpt"]) == 2
    assert "--init-seeds: 0,0 names a seed twice" in capsys.readouterr().err


def test_a_dose_response_span_gives_each_density_and_seed_its_own_warm_start(ablation, recorded_training, tmp_path):
    """--traffic 1,4 with {traffic} in --data and {traffic} and {seed} in --init: each density's runs train on its
    own benchmark, each seed's from that density's warm start of that seed."""
    import shutil

    from dipe.apps.ablate import run_dose_response
    from dipe.synth import SynthConfig, generate

    shutil.copytree(ablation.out / "data", tmp_path / "data" / "traffic1")
    generate(tmp_path / "data" / "traffic4", SynthConfig.preset("tiny", test_frames=7, traffic=4.0), progress=False)
    for t in (1, 4):
        _warm_copies(ablation, tmp_path / f"warm_t{t}", (0, 1))
    options = dataclasses.replace(
        ablation.options, out=tmp_path / "span", variants=["baseline", "outlier"], seeds=[0, 1], traffic=[1.0, 4.0],
        synth=SynthConfig.preset("tiny", test_frames=7), data=tmp_path / "data" / "traffic{traffic}",
        init=tmp_path / "warm_t{traffic}" / "s{seed}" / "last.ckpt",
    )  # fmt: skip
    span = run_dose_response(options, printer=lambda _: None)
    started = [(Path(init).relative_to(tmp_path).parts[:2], seed) for seed, init, _ in recorded_training.seen]
    assert started == [(("warm_t1", "s0"), 0)] * 2 + [(("warm_t1", "s1"), 1)] * 2 + [
        (("warm_t4", "s0"), 0)] * 2 + [(("warm_t4", "s1"), 1)] * 2  # fmt: skip
    assert {r.settings["data.root"] for r in span.studies[4.0].results} == {str(tmp_path / "data" / "traffic4")}
    assert {r.settings["synth.traffic"] for r in span.studies[4.0].results} == {4.0}
    assert {p.traffic for p in span.points} == {1.0, 4.0}
