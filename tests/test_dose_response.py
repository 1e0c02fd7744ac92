"""The dose-response study over traffic density: paired intervals and the power calculation on hand-worked
cases, the refusal to pool runs that differ in anything but the seed (naming the key), the figure, and
``dipe ablate``'s handling of the new keys (``--synth.traffic``, ``--traffic``, the outlier warm-up)."""

from __future__ import annotations

import json
import math

import pytest

from dipe.apps.ablate import parse_traffic
from dipe.apps.pipeline.ablation_report import main_table, settings_caption
from dipe.apps.pipeline.dose_response import (
    detectable_difference,
    dose_response,
    dose_response_figure,
    dose_response_table,
    paired_interval,
    t_quantile,
)
from dipe.apps.pipeline.results import VariantResult, check_same_settings
from dipe.cli import main


def _run(name: str, seed: int, abs_rel: float, oncoming: float, traffic: float = 1.0, **settings) -> VariantResult:
    metrics = dict(abs_rel=abs_rel, sq_rel=1.0, rmse=5.0, rmse_log=0.3, a1=0.6, a2=0.8, a3=0.9)
    ref = dict(metrics, abs_rel=0.4)
    return VariantResult(
        name=name, description=name, objective={},
        depth={"all": metrics, "static": metrics, "same_direction": metrics,
               "oncoming": dict(metrics, abs_rel=oncoming)},
        pixels={"static": 1000, "same_direction": 10, "oncoming": 20},
        reference={"all": ref, "static": ref, "same_direction": ref, "oncoming": ref},
        pose_ate=0.05, trajectory_ate=0.5, global_step=10, train_wall_s=1.0, eval_wall_s=1.0,
        peak_rss_mib=1.0, start_rss_mib=1.0, per_image={}, per_image_class={}, seed=seed, target_steps=10,
        settings={
            "data.root": f"runs/traffic{traffic:g}/data", "synth.traffic": traffic, "synth.seed": 0,
            "test.mover_share": 0.02 * traffic, "data.size": "160x64", "data.batch_size": 8,
            "trainer.max_steps": 10, "model.init_from": None, "trainer.auto_mask_warmup_steps": 0,
            "trainer.outlier_warmup_steps": 0, "trainer.seed": seed, **settings,
        },
    )  # fmt: skip


def test_paired_interval_and_power_by_hand():
    iv = paired_interval({0: 0.12, 1: 0.11, 2: 0.10}, {0: 0.13, 1: 0.13, 2: 0.13})
    # differences -0.01, -0.02, -0.03: mean -0.02, sd 0.01, t(2) = 4.303: half width 0.024843
    assert iv.differences == pytest.approx((-0.01, -0.02, -0.03)) and iv.mean == pytest.approx(-0.02)
    assert (iv.low, iv.high) == pytest.approx((-0.02 - 0.024843, -0.02 + 0.024843), abs=1e-6)
    assert not iv.exceeds
    clear = paired_interval({0: 0.10, 1: 0.101, 2: 0.099}, {0: 0.13, 1: 0.13, 2: 0.13})
    assert clear.exceeds and clear.high < 0
    assert paired_interval({0: 0.1, 5: 0.2}, {0: 0.2, 1: 0.3}).seeds == (0,)  # only paired seeds count
    assert math.isnan(paired_interval({0: 0.1}, {0: 0.2}).low)
    assert t_quantile(2) == 4.303 and t_quantile(11) == 2.228 and t_quantile(500) == 1.96
    # sd of differences 0.008 at 3 seeds: (4.303 + 1.061) * 0.008 / sqrt(3) = 0.02478
    assert detectable_difference(0.008, 3) == pytest.approx(0.024775, abs=1e-5)
    assert detectable_difference(0.008, 10) == pytest.approx((2.262 + 0.883) * 0.008 / math.sqrt(10))
    with pytest.raises(ValueError, match="at least 2 seeds"):
        detectable_difference(0.008, 1)


def test_runs_at_different_densities_are_not_pooled_as_seeds():
    runs = [_run("outlier", 0, 0.12, 0.3, traffic=1.0), _run("outlier", 1, 0.12, 0.3, traffic=4.0)]
    with pytest.raises(ValueError, match=r"differ in 'data.root'|differ in 'synth.traffic'") as info:
        check_same_settings(runs)
    assert "dose-response" in str(info.value)
    same_root = [_run("outlier", 0, 0.12, 0.3), _run("outlier", 1, 0.12, 0.3, **{"synth.traffic": 4.0})]
    with pytest.raises(ValueError, match=r"differ in 'synth.traffic' \(1.0 vs 4.0\)"):
        check_same_settings(same_root)
    check_same_settings([_run("outlier", 0, 0.12, 0.3), _run("outlier", 1, 0.13, 0.3)])  # seeds only: fine
    # one density's folder holding the runs of another
    with pytest.raises(ValueError, match=r"synth.traffic"):
        dose_response({1.0: [_run("baseline", 0, 0.13, 0.4, traffic=4.0), _run("outlier", 0, 0.12, 0.3, traffic=4.0)]})
    # an arm and its baseline on another budget cannot be paired
    with pytest.raises(ValueError, match=r"differ in 'trainer.max_steps'"):
        dose_response(
            {1.0: [_run("baseline", 0, 0.13, 0.4), _run("outlier", 0, 0.12, 0.3, **{"trainer.max_steps": 5})]}
        )
    # ...but the arm's own schedule may differ from the baseline's
    warm = dose_response(
        {1.0: [_run("baseline", 0, 0.13, 0.4), _run("outlier", 0, 0.12, 0.3, **{"trainer.outlier_warmup_steps": 5})]}
    )
    assert {p.pixel_class for p in warm} == {"all", "static", "same_direction", "oncoming"}


def test_dose_response_table_and_figure(tmp_path):
    studies = {}
    for traffic, gain in ((0.0, 0.0), (1.0, -0.01), (4.0, -0.04)):
        studies[traffic] = [
            *(_run("baseline", s, 0.13 + 0.001 * s, 0.40, traffic) for s in range(3)),
            *(_run("outlier", s, 0.13 + 0.001 * s, 0.40 + gain + 0.001 * s, traffic) for s in range(3)),
        ]
    points = dose_response(studies)
    onc = {p.traffic: p for p in points if p.pixel_class == "oncoming"}
    assert onc[4.0].interval.mean == pytest.approx(-0.04 + 0.001) and onc[4.0].mover_share == pytest.approx(0.08)
    assert onc[4.0].interval.exceeds and not onc[0.0].interval.exceeds
    table = dose_response_table(points)
    rows = [r for r in table.rows if r[3] == "oncoming"]
    assert [r[0] for r in rows] == ["0", "1", "4"] and rows[2][1] == "8.0%" and rows[2][-1] == "**yes**"
    path = dose_response_figure(points, tmp_path / "dose.png")
    assert path.stat().st_size > 5000


def test_means_are_over_the_paired_seeds_only():
    # A study read while it runs: seed 1's baseline is done, its outlier run is not yet.
    runs = [_run("baseline", 0, 0.30, 0.4), _run("baseline", 1, 0.40, 0.4), _run("outlier", 0, 0.29, 0.4)]
    (point,) = [p for p in dose_response({1.0: runs}) if p.pixel_class == "all"]
    assert point.interval.seeds == (0,)
    assert (point.baseline_mean, point.arm_mean) == pytest.approx((0.30, 0.29))
    assert point.arm_mean - point.baseline_mean == pytest.approx(point.interval.mean)


def test_a_class_without_pixels_is_left_out():
    runs = [_run("baseline", s, 0.13, 0.4, 0.0) for s in range(2)] + [
        _run("outlier", s, 0.12, 0.3, 0.0) for s in range(2)
    ]
    for r in runs:
        r.depth["oncoming"]["abs_rel"] = None  # what the evaluation stores for a class with no test pixels
    points = dose_response({0.0: runs})
    assert {p.pixel_class for p in points} == {"all", "static", "same_direction"}


def test_the_table_records_traffic_and_the_schedule():
    runs = [_run("baseline", 0, 0.13, 0.4, 4.0, **{"trainer.outlier_warmup_steps": 50})]
    caption = main_table(runs).caption
    assert "traffic 4 (movers 8.0% of the test pixels)" in caption
    assert "outlier mask off for the first 50 steps (trainer.outlier_warmup_steps)" in caption
    assert settings_caption({}) == ""


def test_parse_traffic():
    assert parse_traffic("0,1,4") == [0.0, 1.0, 4.0] and parse_traffic(2.5) == [2.5]
    for text, message in (
        ("0,x", "not a number"),
        ("1,1", "twice"),
        ("-1", r"synth traffic must be a number"),
        ("nan", "synth traffic must be"),
        ("9", "too dense"),
        ("", "not a number"),
    ):
        with pytest.raises(ValueError, match=message):
            parse_traffic(text)


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--synth.traffic", "-1"], "synth traffic must be a number"),
        (["--synth.traffic", ".nan"], "synth traffic must be a number"),
        (["--traffic", "0,1,50"], "synth traffic must be a number"),
        (["--traffic", "0,1", "--data", "somewhere"], "--data names one benchmark"),
        (["--trainer.outlier_warmup_steps", "-3"], "trainer.outlier_warmup_steps' must be >= 0"),
        (["--trainer.outlier_warmup_steps", "1.5"], "expected an integer"),
    ],
)
def test_ablate_bad_new_keys_are_one_error_before_work(extra, message, tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["ablate", "--preset", "tiny", "--variants", "baseline", "--steps", "1", "--out", str(out), *extra]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not (out / "data").exists()


def test_ablate_records_the_new_keys(tmp_path):
    """One tiny run: --synth.traffic and --trainer.outlier_warmup_steps reach the run, its record and the table."""
    out = tmp_path / "out"
    argv = [
        "ablate",
        "--preset",
        "tiny",
        "--variants",
        "outlier",
        "--steps",
        "2",
        "--out",
        str(out),
        "--synth.traffic",
        "4",
        "--trainer.outlier_warmup_steps",
        "1",
        "--eval-max-images",
        "2",
        "--no-progress",
        "--data.batch_size",
        "2",
        "--data.val_batch_size",
        "2",
        "--data.num_workers",
        "0",
    ]
    assert main(argv) == 0
    meta = json.loads((out / "data" / "dataset.json").read_text())
    assert meta["traffic"] == 4.0
    run = json.loads((out / "outlier" / "seed0" / "result.json").read_text())
    assert run["settings"]["synth.traffic"] == 4.0 and run["settings"]["trainer.outlier_warmup_steps"] == 1
    assert run["settings"]["test.mover_share"] == meta["statistics"]["test"]["mover_pixel_fraction"]
    table = (out / "ablation_table.md").read_text()
    assert "traffic 4 (movers" in table and "outlier mask off for the first 1 steps" in table
    header = json.loads((out / "ablation.json").read_text())["settings"]
    assert header["synth.traffic"] == 4.0 and "trainer.seed" not in header
    # the same data folder named with --data at another density is refused, naming the key
    again = [a if a != "4" else "2" for a in argv] + ["--data", str(out / "data")]
    assert main(again) == 2
