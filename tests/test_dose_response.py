"""The dose-response study over traffic density: paired intervals and the power calculation on hand-worked
cases, the refusal to pool runs that differ in anything but the seed (naming the key), the figure, and
``dipe ablate``'s handling of the new keys (``--synth.traffic``, ``--traffic``, the outlier warm-up)."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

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


# --- warm starts of their own: the crossed design's interval and variance split, and the checks of --init


def _crossed(name: str, table: dict[tuple[int, int], float], base: float = 0.30) -> list[VariantResult]:
    runs = []
    for (j, k), value in table.items():
        r = _run(name, k, base + value, base + 2 * value)
        r.init_seed = j
        runs.append(r)
    return runs


# d_jk = W_j + S_k (+ E_jk): warm starts 0, 1, 2 move the difference by +0.11 / +0.01 / -0.09, arm seed 1
# adds 0.02 to arm seed 0. Row means 0.11, 0.01, -0.09 (grand mean 0.01): MS_w = 2 * 0.02 / 2 = 0.02;
# column means 0.00 / 0.02: MS_s = 3 * 0.0002 / 1 = 0.0006; additive, so MS_e = 0:
# s2_w = 0.02 / 2 = 0.01, s2_s = 0.0006 / 3 = 0.0002, warm share 0.01 / 0.0102.
ADDITIVE = {(0, 0): 0.10, (0, 1): 0.12, (1, 0): 0.00, (1, 1): 0.02, (2, 0): -0.10, (2, 1): -0.08}


def test_variance_split_on_a_hand_made_table():
    from dipe.apps.pipeline.dose_response import variance_split

    split = variance_split(ADDITIVE)
    assert (split.warm_starts, split.arm_seeds) == (3, 2)
    assert (split.ms_warm, split.ms_arm, split.ms_residual) == pytest.approx((0.02, 0.0006, 0.0), abs=1e-12)
    assert (split.var_warm, split.var_arm, split.var_residual) == pytest.approx((0.01, 0.0002, 0.0), abs=1e-12)
    assert split.warm_share == pytest.approx(0.01 / 0.0102) and split.arm_share == pytest.approx(0.0002 / 0.0102)
    # an interaction of +-0.01 whose rows and columns sum to zero leaves MS_w and MS_s, and adds
    # SS_e = 4 * 0.0001 over (3-1)(2-1) = 2 df: MS_e = 0.0002, s2_w = (0.02 - 0.0002) / 2, s2_s = 0.0004 / 3
    e = {(0, 0): 0.01, (0, 1): -0.01, (1, 0): -0.01, (1, 1): 0.01, (2, 0): 0.0, (2, 1): 0.0}
    noisy = variance_split({u: ADDITIVE[u] + e[u] for u in ADDITIVE})
    assert noisy.ms_residual == pytest.approx(0.0002) and noisy.ms_warm == pytest.approx(0.02)
    assert noisy.var_warm == pytest.approx(0.0099) and noisy.var_arm == pytest.approx(0.0004 / 3)
    assert noisy.warm_share == pytest.approx(0.0099 / (0.0099 + 0.0004 / 3 + 0.0002))
    # the warm start explains nothing: identical rows -> MS_w = 0 < MS_e, truncated at zero
    flat = variance_split({(j, k): (0.01 if (j + k) % 2 else -0.01) for j in range(2) for k in range(2)})
    assert flat.var_warm == 0.0 and flat.warm_share == 0.0 and flat.arm_share == 1.0
    # one arm seed per warm start cannot separate the two; an incomplete table keeps the shared arm seeds
    assert variance_split({(0, 0): 0.1, (1, 1): 0.2, (2, 2): 0.3}) is None
    partial = variance_split({**ADDITIVE, (0, 5): 0.3})
    assert partial.arm_seeds == 2 and partial.var_warm == pytest.approx(0.01)
    # five warm starts with arm seed 0, three of them with arm seed 1 too: the 3 x 2 block is analysed
    five = variance_split({**ADDITIVE, (3, 0): 0.5, (4, 0): -0.2})
    assert (five.warm_starts, five.arm_seeds) == (3, 2) and five.var_warm == pytest.approx(0.01)


def test_crossed_interval_is_over_the_warm_starts():
    from dipe.apps.pipeline.dose_response import crossed_interval

    base = dict.fromkeys(ADDITIVE, 0.3)
    iv = crossed_interval({u: 0.3 + d for u, d in ADDITIVE.items()}, base)
    # warm-start means 0.11, 0.01, -0.09: sd 0.1, t(2) = 4.303 -> half width 4.303 * 0.1 / sqrt(3)
    assert iv.mean == pytest.approx(0.01) and iv.seeds[0] == (0, 0) and len(iv.differences) == 6
    half = 4.303 * 0.1 / math.sqrt(3)
    assert (iv.low, iv.high) == pytest.approx((0.01 - half, 0.01 + half))
    one = crossed_interval({(0, 0): 0.2, (0, 1): 0.1}, {(0, 0): 0.3, (0, 1): 0.3})
    assert one.mean == pytest.approx(-0.15) and math.isnan(one.low)  # one warm start: no interval


def test_dose_response_pairs_crossed_runs_by_warm_start_and_seed():
    base = _crossed("baseline", dict.fromkeys(ADDITIVE, 0.0))
    arm = _crossed("outlier", ADDITIVE)
    (point,) = [p for p in dose_response({1.0: base + arm}) if p.pixel_class == "all"]
    assert point.interval.seeds == tuple(sorted(ADDITIVE))
    assert point.interval.differences == pytest.approx([ADDITIVE[u] for u in sorted(ADDITIVE)])
    assert point.split.warm_share == pytest.approx(0.01 / 0.0102)
    (onc,) = [p for p in dose_response({1.0: base + arm}) if p.pixel_class == "oncoming"]
    assert onc.split.var_warm == pytest.approx(4 * 0.01)  # the oncoming differences are twice as large
    table = dose_response_table([point])
    assert table.header[-2:] == ["warm-start share of the spread", "arm-seed share"]
    assert table.rows[0][6].startswith("w0s0: +0.1000 / w0s1: +0.1200") and table.rows[0][-2] == "98%"
    # one warm start per seed ({seed}): paired by seed as before, no shares to show
    own = [r for r in base + arm if r.init_seed == r.seed]
    (plain,) = [p for p in dose_response({1.0: own}) if p.pixel_class == "all"]
    assert plain.interval.seeds == (0, 1) and plain.split is None
    assert len(dose_response_table([plain]).header) == 10


def _fake_checkpoint(path, data_root, **changes):
    """A dipe training checkpoint's shape (config, both networks, step) without training one."""
    import torch

    config = {
        "name": "ablate_baseline", "out": str(path.parent), "data": {"root": str(data_root), "batch_size": 8},
        "model": {"num_layers": 18, "init_from": None}, "objective": {"outlier_mask": False},
        "trainer": {"seed": 0, "max_steps": 10, "max_time": "00:00:10:00"}, "log": {"every_n_steps": 10},
    }  # fmt: skip
    step = changes.pop("step", 10)
    for key, value in changes.items():
        section, _, name = key.partition(".")
        if name:
            config[section][name] = value
        else:
            config[section] = value
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {"depth_net.w": torch.zeros(2), "pose_net.w": torch.zeros(2)}
    torch.save({"dipe_config": config, "state_dict": state, "global_step": step}, path)
    return path


def _benchmark(folder, traffic=1.0):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "dataset.json").write_text(json.dumps({"seed": 0, "parameters": {"seed": 0, "traffic": traffic}}))
    return folder


def test_warm_starts_of_other_configurations_are_refused_naming_the_key(tmp_path):
    from dipe.apps.pipeline.warm_starts import check_warm_starts, plan_warm_starts

    data, copy, dense = _benchmark(tmp_path / "d1"), _benchmark(tmp_path / "copy"), _benchmark(tmp_path / "d4", 4.0)
    pattern = str(tmp_path / "warm" / "s{seed}" / "last.ckpt")

    def check(**changes):
        _fake_checkpoint(tmp_path / "warm" / "s0" / "last.ckpt", data)
        _fake_checkpoint(tmp_path / "warm" / "s1" / "last.ckpt", changes.pop("root", data), **changes)
        return check_warm_starts(plan_warm_starts(pattern, [0, 1]))

    # their own seed, output folder, time bound and logging, and another copy of the same benchmark: fine
    assert len(check(**{"trainer.seed": 1, "out": "elsewhere", "trainer.max_time": None, "log.every_n_steps": 1},
                     root=copy)) == 2  # fmt: skip
    for changes, key in (
        ({"root": dense}, "synth.traffic"),
        ({"objective.outlier_mask": True}, "objective.outlier_mask"),
        ({"model.num_layers": 34}, "model.num_layers"),
        ({"data.batch_size": 4}, "data.batch_size"),
        ({"step": 7}, "steps trained"),  # e.g. stopped by its time cap
    ):
        with pytest.raises(ValueError, match=rf"warm starts of one comparison differ in '{key}'") as info:
            check(**changes)
        assert "seed 0" in str(info.value) and "seed 1" in str(info.value), key
    # a benchmark folder that is gone: compared by its path
    with pytest.raises(ValueError, match="differ in 'data.root'"):
        check(root=tmp_path / "gone")


def test_init_placeholders_name_each_units_checkpoint(tmp_path):
    from dipe.apps.pipeline.warm_starts import check_warm_starts, plan_warm_starts

    shared = plan_warm_starts("w/last.ckpt", [0, 1])
    assert shared.units == ((None, 0), (None, 1)) and set(shared.paths.values()) == {Path("w/last.ckpt")}
    own = plan_warm_starts("w_t{traffic}/s{seed}.ckpt", [3, 5], traffic=4.0)
    assert own.paths == {(3, 3): Path("w_t4/s3.ckpt"), (5, 5): Path("w_t4/s5.ckpt")} and not own.crossed
    assert own.pattern == "w_t4/s{seed}.ckpt"
    crossed = plan_warm_starts("w/s{init_seed}.ckpt", [0, 1], init_seeds=[7, 8])
    assert crossed.units == ((7, 0), (7, 1), (8, 0), (8, 1)) and crossed.crossed
    assert crossed.paths[8, 1] == Path("w/s8.ckpt")
    assert plan_warm_starts(None, [0]).paths == {(None, 0): None}
    for init, kwargs, message in (
        ("w/s{init_seed}.ckpt", {}, "say which warm starts with --init-seeds"),
        ("w/last.ckpt", {"init_seeds": [0]}, "needs an {init_seed} placeholder"),
        (None, {"init_seeds": [0]}, "--init-seeds needs --init"),
        ("w/{seed}_{init_seed}.ckpt", {"init_seeds": [0]}, "not both"),
        ("w/s{sed}.ckpt", {}, "unknown placeholder {sed}"),
        ("w_t{traffic}.ckpt", {}, "no density was asked for"),
    ):
        with pytest.raises(ValueError, match=re.escape(message)):
            plan_warm_starts(init, [0, 1], **kwargs)
    _fake_checkpoint(tmp_path / "s0.ckpt", tmp_path)
    with pytest.raises(FileNotFoundError) as info:
        check_warm_starts(plan_warm_starts(str(tmp_path / "s{seed}.ckpt"), [0, 1], traffic=4.0))
    assert str(info.value) == f"--init for traffic 4, seed 1: checkpoint not found: {tmp_path / 's1.ckpt'}"
    with pytest.raises(FileNotFoundError, match=r"--init for warm-start seed 2: checkpoint not found"):
        check_warm_starts(plan_warm_starts(str(tmp_path / "s{init_seed}.ckpt"), [0], init_seeds=[0, 2]))
    (tmp_path / "s3.ckpt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match=r"--init for seed 3: .*not a readable checkpoint"):
        check_warm_starts(plan_warm_starts(str(tmp_path / "s{seed}.ckpt"), [0, 3]))
