"""``dipe demo``: early errors, the pieces, and the whole pipeline end to end at a tiny size."""

from __future__ import annotations

import json
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
import yaml

from dipe.apps.demo import DemoOptions, run_demo
from dipe.apps.pipeline.checks import check_budget, check_writable_folder
from dipe.apps.pipeline.grid import pick_oncoming
from dipe.cli import main
from dipe.report import broken_links, local_references
from dipe.training.device import pick_precision, resolve_device

TINY_OVERRIDES = {"data.batch_size": 4, "data.val_batch_size": 2, "data.num_workers": 0}


def _tiny():
    from dipe.synth import SynthConfig

    return SynthConfig.preset("tiny", test_frames=7)  # pose snippets need 5 frames


@pytest.mark.parametrize("minutes", [0, -1, float("nan"), float("inf"), "ten"])
def test_budget_must_be_positive(minutes):
    with pytest.raises(ValueError, match="--minutes"):
        check_budget(minutes)


def test_budget_in_seconds():
    assert check_budget(2.5) == 150.0


def test_cli_rejects_zero_minutes_before_any_work(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["demo", "--minutes", "0", "--out", str(out)]) == 2
    assert "--minutes must be a positive number" in capsys.readouterr().err
    assert not out.exists()


def test_output_folder_that_is_a_file(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(NotADirectoryError, match="is not a folder"):
        check_writable_folder(f)
    assert main(["demo", "--minutes", "1", "--out", str(f / "sub")]) == 2
    assert "file" in capsys.readouterr().err


@pytest.mark.parametrize("seed", ["-5", str(2**32)])
def test_a_seed_numpy_refuses_is_named_before_any_data_or_folder(tmp_path, capsys, seed):
    """--seed -5 generated the benchmark, then stopped in training on numpy's "-5 is not in bounds"."""
    out = tmp_path / "out"
    assert main(["demo", "--seed", seed, "--out", str(out)]) == 2
    assert f"--seed: {seed} is out of range; seeds are integers from 0 to 4294967295" in capsys.readouterr().err
    assert not out.exists()
    assert main(["ablate", "--seeds", f"0,{seed}", "--out", str(out)]) == 2
    assert f"--seeds: {seed} is out of range" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.parametrize("command", ["demo", "ablate"])
def test_a_data_file_is_refused_before_the_output_folder_is_made(tmp_path, capsys, command):
    (tmp_path / "afile").write_text("x")
    out = tmp_path / "out"
    assert main([command, "--data", str(tmp_path / "afile"), "--out", str(out)]) == 2
    assert f"--data {tmp_path / 'afile'} is not a folder" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs /proc")
def test_unwritable_output_folder_is_a_clear_error(capsys):
    # /proc refuses new folders even for root, where file permissions would not.
    with pytest.raises(ValueError, match="/proc/dipe-demo-out is not writable"):
        check_writable_folder("/proc/dipe-demo-out")
    assert main(["demo", "--minutes", "1", "--out", "/proc/dipe-demo-out"]) == 2
    assert "not writable" in capsys.readouterr().err


def test_precision_choice():
    assert pick_precision("cpu") in ("32", "bf16-mixed")
    if not torch.cuda.is_available():
        assert pick_precision("cuda") == "32"


def test_device_policy_names_bad_values():
    assert resolve_device("cpu") == "cpu"
    assert resolve_device("auto") == ("cuda" if torch.cuda.is_available() else "cpu")
    with pytest.raises(ValueError, match="--device must be auto, cpu or cuda, got 'tpu'"):
        resolve_device("tpu")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="no CUDA device"):
            resolve_device("cuda")


def test_precision_follows_the_cpu_flags(monkeypatch):
    """Native bf16 (AMX or AVX512-BF16) -> bf16-mixed; oneDNN's emulation on plain AVX512 -> float32."""
    import dipe.training.device as device

    if not torch.backends.mkldnn.is_available():
        pytest.skip("no oneDNN")
    monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: True, raising=False)
    monkeypatch.setattr(device, "cpu_flags", lambda: {"avx512f", "amx_bf16"})
    assert device.pick_precision("cpu") == "bf16-mixed"
    monkeypatch.setattr(device, "cpu_flags", lambda: {"avx512f", "avx2"})
    assert device.pick_precision("cpu") == "32"


def test_machine_description_is_one_line_with_cpu_and_torch():
    from dipe.system import cpu_flags, describe_machine

    text = describe_machine()
    assert "\n" not in text and f"torch {torch.__version__}" in text and "cores" in text
    assert isinstance(cpu_flags(), set)


def test_demo_settings_are_read_from_the_packaged_yaml(tmp_path, monkeypatch):
    """configs/demo.yaml is the one truth of the demo's training set-up: editing it changes the run."""
    import shutil

    import dipe.config
    from dipe.apps.pipeline.presets import demo_config
    from dipe.synth import generate

    data = tmp_path / "data"
    generate(data, _tiny(), progress=False)
    config = demo_config(data, tmp_path / "run", 60, "cpu")
    assert config.optim.lr == 5e-4 and config.data.batch_size == 8 and config.trainer.devices == 1
    assert (config.data.width, config.data.height) == (64, 64)  # half of tiny's 128x64, at least 64
    assert config.trainer.auto_mask_warmup_steps == 150 and config.trainer.max_time == "60"
    # The recipe is a number of steps (the preset's trainer.max_steps); the clock is only an optional cap.
    assert config.trainer.max_steps == 500
    assert config.model.pose_downsample == 2  # the pose network on 2x2-pooled frames (docs/decisions.md)
    # float32 on every CPU, AMX included: the recipe's numbers must not depend on the machine.
    import dipe.training.device as device

    monkeypatch.setattr(device, "cpu_flags", lambda: {"avx512f", "amx_bf16", "amx_tile"})
    assert config.trainer.precision == "32" and demo_config(data, tmp_path / "run", 60, "cpu").trainer.precision == "32"
    asked = demo_config(data, tmp_path / "run", 60, "cpu", overrides={"trainer.precision": "bf16-mixed"})
    assert asked.trainer.precision == "bf16-mixed"
    uncapped = demo_config(data, tmp_path / "run", None, "cpu", max_steps=7)
    assert (uncapped.trainer.max_time, uncapped.trainer.max_steps) == ("", 7)
    copy = tmp_path / "configs"
    shutil.copytree(dipe.config.PACKAGED_CONFIGS, copy)
    text = (copy / "demo.yaml").read_text().replace("lr: 5.0e-4", "lr: 2.0e-4")
    text = text.replace("  batch_size: 8", "  batch_size: 2")
    (copy / "demo.yaml").write_text(text)
    monkeypatch.setattr(dipe.config, "PACKAGED_CONFIGS", copy)
    edited = demo_config(data, tmp_path / "run", 60, "cpu", overrides={"data.num_workers": 0})
    assert edited.optim.lr == 2e-4 and edited.data.batch_size == 2 and edited.data.num_workers == 0


def test_each_preset_is_a_packaged_training_setup(tmp_path):
    """--preset tiny|demo|full picks configs/demo_tiny.yaml, demo.yaml, demo_full.yaml (all on demo.yaml)."""
    from dipe.apps.pipeline.presets import TRAINING_PRESETS, demo_config
    from dipe.config import resolve_config_path
    from dipe.synth import generate

    data = tmp_path / "data"
    generate(data, _tiny(), progress=False)
    assert set(TRAINING_PRESETS) == {"tiny", "demo", "full"}
    for name in TRAINING_PRESETS.values():
        assert resolve_config_path(name).is_file()
    tiny = demo_config(data, tmp_path / "run", 60, "cpu", preset="tiny")
    full = demo_config(data, tmp_path / "run", 60, "cpu", preset="full")
    assert (tiny.data.batch_size, tiny.data.num_workers) == (2, 0)  # the tiny benchmark has 4 training samples
    assert (full.data.batch_size, full.data.num_workers) == (16, 4)
    assert (tiny.trainer.max_steps, full.trainer.max_steps) == (10, 20000)  # each preset's own recipe
    for c in (tiny, full):
        assert c.optim.lr == 5e-4 and c.trainer.devices == 1 and c.trainer.auto_mask_warmup_steps == 150
    with pytest.raises(ValueError, match="unknown preset 'huge'"):
        demo_config(data, tmp_path / "run", 60, "cpu", preset="huge")


def test_pick_oncoming_prefers_big_cars_and_spreads_frames():
    def sample(name, pixels):
        m = torch.zeros(1, 4, 4, dtype=torch.uint8)
        m.view(-1)[:pixels] = 2
        return SimpleNamespace(name=name, motion=m)

    samples = [sample("test/000/000001", 9), sample("test/000/000002", 10), sample("test/000/000010", 3),
               sample("test/001/000002", 5), sample("test/001/000004", 1)]
    # 000/000002 (10 px) first; 000/000001 is too close to it; then 001/000002, then 000/000010.
    assert pick_oncoming(samples, 3, min_gap=6) == [1, 3, 2]
    assert pick_oncoming(samples, 10, min_gap=1) == [1, 0, 3, 2, 4]


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    """One tiny demo: 7-frame test sequence, four training steps (two epochs), no time cap, everything else
    real."""
    out = tmp_path_factory.mktemp("demo")
    options = DemoOptions(out=out, synth=_tiny(), steps=4, overrides=TINY_OVERRIDES, progress=False, grid_rows=2)
    lines: list[str] = []
    result = run_demo(options, printer=lines.append)
    return SimpleNamespace(out=out, options=options, result=result, lines=lines)


def test_demo_writes_every_artefact(demo_run):
    out = demo_run.out
    for name in ("report.html", "report.md", "metrics.json", "train/config.yaml", "train/checkpoints/last.ckpt",
                 "train/metrics.jsonl", "eval/depth/metrics.json", "eval/depth/per_image.csv",
                 "eval/pose/000/metrics.json"):
        assert (out / name).is_file(), name
    # last.ckpt leads to a real file (retention of the others is trainer.keep_checkpoints' job).
    assert (out / "train" / "checkpoints" / "last.ckpt").resolve().is_file()
    figures = {p.name for p in (out / "figures").iterdir()}
    assert {"masks_oncoming.png", "error_histograms.png", "training_curves.png", "trajectory_000.png"} <= figures
    from PIL import Image

    with Image.open(out / "figures" / "masks_oncoming.png") as im:  # two grid rows of 64x128 panels
        assert im.width > 300 and im.height > 100
    config = yaml.safe_load((out / "train" / "config.yaml").read_text())
    assert config["trainer"]["devices"] == 1 and config["data"]["width"] == 64
    assert demo_run.result.training.global_step == 4


def test_demo_trains_exactly_the_steps_it_is_given(demo_run):
    """--steps 4: four optimiser steps, stopped by its steps (not the clock), and no headline about a cap."""
    rows = [json.loads(s) for s in (demo_run.out / "train" / "metrics.jsonl").read_text().splitlines()]
    assert max(r["step"] for r in rows) == 4
    training = json.loads((demo_run.out / "metrics.json").read_text())["training"]
    assert (training["global_step"], training["steps_planned"], training["stop_reason"]) == (4, 4, "steps")
    assert training["time_cap_minutes"] is None and demo_run.result.headline is None
    assert yaml.safe_load((demo_run.out / "train" / "config.yaml").read_text())["trainer"]["max_time"] == ""
    assert any("[2/5] training 4 steps on cpu" in line for line in demo_run.lines)
    assert any(line.strip() == "stopped at step 4 of 4: its steps" for line in demo_run.lines)
    md = (demo_run.out / "report.md").read_text()
    assert "time cap" not in md and "(4 of 4 steps)" in md


def test_demo_metrics_parse_and_agree_with_the_evaluation(demo_run):
    m = json.loads((demo_run.out / "metrics.json").read_text())
    depth = m["depth"]
    for key in ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3"):
        assert math.isfinite(depth["all"][key])
        assert math.isfinite(m["reference_row_prior"]["all"][key])
    assert {"static", "same_direction", "oncoming"} <= set(depth)
    assert 0 < depth["all"]["abs_rel"] < 5 and 0 <= depth["all"]["a1"] <= 1
    runner = json.loads((demo_run.out / "eval" / "depth" / "metrics.json").read_text())
    assert depth["all"]["abs_rel"] == pytest.approx(runner["abs_rel"])
    # The per-class reference is computed by this module, the overall one by the runner: they must agree.
    assert m["reference_row_prior"]["all"]["abs_rel"] == pytest.approx(runner["reference_row_mean"]["abs_rel"])
    assert m["pose"]["sequences"][0]["snippets"] == 7 - 5 + 1
    assert m["training"]["status"] == "trained"
    assert m["timings_s"]["train_s"] > 0


def test_demo_report_is_self_contained_and_complete(demo_run):
    html = demo_run.out / "report.html"
    assert broken_links(html) == []
    refs = set(local_references(html))
    assert {"figures/masks_oncoming.png", "figures/error_histograms.png", "figures/training_curves.png",
            "figures/trajectory_000.png"} <= refs
    text = html.read_text()
    assert "row-prior reference" in text and "oncoming cars" in text
    md = (demo_run.out / "report.md").read_text()
    assert "| **DiPE (this run): all** |" in md
    assert "from scratch" in md or "ImageNet" in md
    assert "the pose network sees the frames average-pooled 2x2 (model.pose_downsample" in md  # its one departure
    assert "AbsRel" in demo_run.result.table_markdown


def test_rerun_reuses_the_finished_training(demo_run):
    lines: list[str] = []
    result = run_demo(demo_run.options, printer=lines.append)
    assert result.training.status == "reused"
    assert any("reusing the finished run" in line for line in lines)
    assert any("reusing the synthetic benchmark" in line for line in lines)
    assert result.abs_rel == pytest.approx(demo_run.result.abs_rel)


def test_interrupted_training_leaves_no_report_and_resumes(demo_run, monkeypatch, tmp_path):
    """Ctrl-C during training (Lightning exits with SystemExit): no report, not even the stale one; the
    next run of the same configuration resumes from last.ckpt."""
    import shutil

    import dipe.training.run as run_module

    out = tmp_path / "again"
    shutil.copytree(demo_run.out, out, ignore=shutil.ignore_patterns("eval", "figures"))
    (out / "train" / "dipe_stage_done.json").unlink()  # as if it had been stopped before the end
    calls = []

    def interrupted(config, resume=None, printer=print):
        calls.append(resume)
        raise SystemExit(1)

    monkeypatch.setattr(run_module, "train", interrupted)
    options = DemoOptions(out=out, minutes=1, data=out / "data", synth=_tiny(), max_steps=2,
                          overrides=TINY_OVERRIDES, progress=False)
    with pytest.raises(KeyboardInterrupt, match="run the same command again"):
        run_demo(options, printer=lambda _: None)
    assert calls == [None]  # another data path -> another config -> fresh start, not a resume of the copy
    for name in ("report.html", "report.md", "metrics.json"):
        assert not (out / name).exists(), name

    # Same configuration as the stopped run -> resume from its last checkpoint.
    (out / "train" / "checkpoints").mkdir(parents=True, exist_ok=True)
    shutil.copyfile(demo_run.out / "train" / "checkpoints" / "last.ckpt", out / "train" / "checkpoints" / "last.ckpt")
    from dipe.apps.pipeline.presets import demo_config
    from dipe.config import save_config

    config = demo_config(out / "data", out / "train", 60, "cpu", 0, 2, False, TINY_OVERRIDES)
    save_config(config, out / "train" / "config.yaml")
    calls.clear()
    with pytest.raises(KeyboardInterrupt):
        run_demo(options, printer=lambda _: None)
    assert calls == ["last"]


def test_reference_row_prior_is_a_real_baseline(demo_run):
    """The row prior must be a fair predictor: computed from training depths, finite and positive per row."""
    from dipe.evaluation.row_prior import synth_row_prior

    prior = synth_row_prior(demo_run.out / "data", "train", every=4)
    assert prior.shape == (64,)  # the ground truth stays at the native 128x64
    assert np.all(np.isfinite(prior)) and np.all(prior > 0)
    assert prior[-1] < prior[len(prior) // 2]  # the road below the horizon is nearer at the bottom


def _md_section(md: str, heading: str) -> str:
    start = md.index(f"## {heading}\n")
    end = md.find("\n## ", start + 1)
    return md[start : end if end >= 0 else len(md)]


def _md_tables(text: str) -> list[list[list[str]]]:
    """Every Markdown table of ``text``: rows of cells, header first, the --- row left out."""
    tables, current = [], []
    for line in text.splitlines() + [""]:
        if line.startswith("|"):
            cells = [c.strip().strip("*") for c in line.strip().strip("|").split("|")]
            if not all(set(c) <= {"-", " "} and c for c in cells):
                current.append(cells)
        elif current:
            tables.append(current)
            current = []
    return tables


def _pct(x):
    return "-" if x is None else f"{100 * x:.1f}"


def test_demo_reports_what_the_masks_remove_per_motion_class(demo_run):
    """The section exists with the oracle and the trained tables, one row per mask, fractions in [0, 1],
    and metrics.json holds the same numbers as the tables."""
    from dipe.evaluation.mask_diagnostics import DIAGNOSED_MASKS, MOTION_CLASSES

    m = json.loads((demo_run.out / "metrics.json").read_text())["mask_diagnostics"]
    assert m["targets"] == 5  # the tiny test sequence of 7 frames: 5 targets with both neighbours (< 40)
    assert m["step"] == 4 and m["trained"]["samples"] == 5 and m["oracle"]["samples"] == 5
    md = (demo_run.out / "report.md").read_text()
    section = _md_section(md, "What the masks remove, per motion class")
    assert "5 evenly spaced test targets" in section and "Oracle" in section and "within 25%" in section
    tables = _md_tables(section)
    assert len(tables) == 3  # oracle per class, trained per class, trained by depth right / wrong
    classes = [name for name, _ in MOTION_CLASSES] + ["all"]
    for table, kind in zip(tables[:2], ("oracle", "trained"), strict=True):
        counts = m[kind]["masks"]
        assert [row[0] for row in table[2:]][:2] == ["outlier", "in_image"]
        assert len(table) == 2 + len(DIAGNOSED_MASKS)  # header, pixels, one row per mask
        assert table[1][1:] == [f"{counts['final'][c]['all']['pixels']:,}" for c in classes]
        for mask, row in zip(DIAGNOSED_MASKS, table[2:], strict=True):
            for c, cell in zip(classes, row[1:], strict=True):
                k = counts[mask][c]["all"]
                for f in (k["pair_fraction"], k["pixel_fraction"]):
                    assert f is None or 0 <= f <= 1
                assert cell == f"{_pct(k['pair_fraction'])} / {_pct(k['pixel_fraction'])}", (kind, mask, c)
    split = tables[2]
    assert len(split) == 2 + len(DIAGNOSED_MASKS)
    assert "static, depth right" in split[0] or "static, depth wrong" in split[0]
    trained = m["trained"]["masks"]
    bucket = {"depth right": "right", "depth wrong": "wrong", "no ground truth": "no_gt"}
    for mask, row in zip(DIAGNOSED_MASKS, split[2:], strict=True):
        for title, cell in zip(split[0][1:], row[1:], strict=True):
            cname, btitle = title.split(", ")
            c = {"static": "static", "same direction": "same_direction", "oncoming": "oncoming",
                 "other movers": "other"}[cname]
            assert cell == _pct(trained[mask][c][bucket[btitle]]["pair_fraction"]), (mask, title)
    # The compact summary agrees with the counts: outlier removals of static pixels with right depth.
    k = trained["outlier"]["static"]["right"]
    got = m["summary"]["trained"]["outlier"]["static_depth_right"]
    assert got == (pytest.approx(k["removed_pairs"] / k["pairs"]) if k["pairs"] else None)
    assert "What the masks remove, per motion class" in (demo_run.out / "report.html").read_text()
    assert m["oracle"]["masks"]["final"]["all"]["all"]["pixels"] == 5 * 64 * 128  # native size for the oracle
    assert m["trained"]["masks"]["final"]["all"]["all"]["pixels"] == 5 * 64 * 64  # the training size


# --- a demo defined by its steps; --minutes is only a cap (issue #20) ---


def test_help_documents_steps_and_minutes(capsys):
    with pytest.raises(SystemExit):
        main(["demo", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "--steps STEPS optimiser steps to train (default: the preset's recipe, trainer.max_steps" in text
    assert "--minutes MINUTES an optional time cap on training in minutes" in text and "(default: none;" in text


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--steps", "0"], "--steps must be a positive number of optimiser steps, got '0'"),
        (["--steps", "-3"], "--steps must be a positive number of optimiser steps, got '-3'"),
        (["--steps", "many"], "--steps must be a positive number of optimiser steps, got 'many'"),
        (["--minutes", "-1"], "--minutes must be a positive number of minutes, got -1.0"),
        (["--minutes", "nan"], "--minutes must be a positive number of minutes, got nan"),
        (["--minutes", "inf"], "--minutes must be a positive number of minutes, got inf"),
        (["--eval-max-images", "-1"], "--eval-max-images must be 0 (every test frame) or a positive count, got -1"),
    ],
)
def test_bad_steps_or_minutes_are_one_line_before_any_work(tmp_path, capsys, args, message):
    out = tmp_path / "out"
    assert main(["demo", *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err == f"dipe demo: error: {message}\n"
    assert not out.exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--optim.lr", "abc"], "config key 'optim.lr': expected a number, got 'abc'"),
        (["--optim.nokey", "1"], "unknown config key 'optim.nokey'"),
        (["--data.height", "63"], "config key 'data.height': 63 must be a multiple of 32"),
    ],
)
def test_bad_override_is_one_line_before_the_benchmark_is_generated(tmp_path, monkeypatch, capsys, args, message):
    import dipe.apps.demo as demo

    def not_reached(*a, **k):
        raise AssertionError("the benchmark was prepared before the overrides were checked")

    monkeypatch.setattr(demo, "prepare_data", not_reached)
    out = tmp_path / "out"
    assert main(["demo", "--preset", "tiny", *args, "--out", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_cli_passes_steps_and_the_optional_cap(monkeypatch, tmp_path, capsys):
    import dipe.apps.demo as demo

    seen = []

    def fake(options, printer=print, command="dipe demo"):
        seen.append(options)
        raise ValueError("stop here")

    monkeypatch.setattr(demo, "run_demo", fake)
    main(["demo", "--preset", "tiny", "--steps", "4", "--out", str(tmp_path)])
    main(["demo", "--minutes", "2.5", "--out", str(tmp_path)])
    main(["demo", "--max-steps", "3", "--out", str(tmp_path)])  # the older spelling still works
    assert [(o.steps, o.minutes) for o in seen] == [(4, None), (None, 2.5), (3, None)]
    assert DemoOptions(max_steps=5).steps == 5 and DemoOptions().minutes is None


def _outcome(**kw):
    from dipe.apps.pipeline.train import TrainingOutcome

    base = {"checkpoint": Path("x"), "global_step": 7, "epoch": 3, "wall_s": 12.0, "status": "trained",
            "stop_reason": "time", "steps_planned": 400, "seconds_per_step": 0.5, "first_step_s": 3.0}
    return TrainingOutcome(**{**base, **kw})


def test_stop_headline_by_hand():
    """Numbers worked out by hand: 400 steps at 0.5 s/step = 200 s = 3.3 min; from one step of 3 s, 20 min."""
    from dipe.apps.pipeline.demo_report import stop_headline

    assert stop_headline(_outcome(), 0.2, 400) == (
        "Stopped by the time cap at step 7 of 400 (--minutes 0.2): the result is under-trained; the full run takes "
        "about 3.3 min on this machine at the measured 0.5 s/step. Run without --minutes to train all 400 steps."
    )
    one = stop_headline(_outcome(global_step=1, seconds_per_step=float("nan")), 0.2, 400)
    assert "at step 1 of 400" in one and "up to about 20 min on this machine (only one step was measured" in one
    none = stop_headline(_outcome(global_step=0, seconds_per_step=float("nan"), first_step_s=float("nan")), 0.01, 400)
    assert none.startswith("No training step finished within the time cap (--minutes 0.01)")
    assert none.endswith("To train its 400 steps, run without --minutes or with a longer cap.")
    assert stop_headline(_outcome(stop_reason="steps", global_step=400), None, 400) is None


def test_demo_headline_adds_the_collapse_warning_by_hand():
    """A collapsed depth network (disparity spread 1e-26, docs/faq.md) is named in the headline,
    after a cap's sentence; a healthy spread, or no validation (NaN), adds nothing."""
    from dipe.apps.pipeline.demo_report import demo_headline, stop_headline

    done = {"stop_reason": "steps", "global_step": 400}
    collapsed = demo_headline(_outcome(**done, disp_spread=1e-26), None, 400)
    assert collapsed.startswith("The depth network predicts one constant depth (disparity spread 1.0e-26 over")
    assert "at step 400)" in collapsed and "--optim.warmup_steps 100" in collapsed
    assert demo_headline(_outcome(**done, disp_spread=0.1), None, 400) is None
    assert demo_headline(_outcome(**done), None, 400) is None  # NaN: no validation ran
    capped = demo_headline(_outcome(disp_spread=1e-26), 0.2, 400)
    assert capped.startswith(stop_headline(_outcome(), 0.2, 400) + " The depth network predicts one constant")
    nothing = _outcome(global_step=0, seconds_per_step=float("nan"), first_step_s=float("nan"), disp_spread=1e-26)
    assert demo_headline(nothing, 0.01, 400) == stop_headline(nothing, 0.01, 400)


def test_a_collapsed_network_is_named_in_the_report_headline_and_the_last_line(demo_run, tmp_path, collapsed_depth):
    """Every disparity head saturated (as in the seed-3 collapse): the run's report says so at its top, the
    console's last line too, and a rerun that reuses the finished run keeps saying it."""
    import contextlib
    import io

    argv = ["demo", "--preset", "tiny", "--steps", "2", "--out", str(tmp_path / "out"), "--data",
            str(demo_run.out / "data"), "--no-progress", "--eval-max-images", "2"]
    for _ in range(2):  # trained, then reused from its finished-run marker
        stdout = io.StringIO()
        with contextlib.redirect_stdout(stdout):
            assert main(argv) == 0
        last = stdout.getvalue().strip().splitlines()[-1]
        assert last.startswith("dipe demo: The depth network predicts one constant depth"), last
        md = (tmp_path / "out" / "report.md").read_text().splitlines()
        assert md[2].startswith("**The depth network predicts one constant depth"), md[2]
        assert json.loads((tmp_path / "out" / "metrics.json").read_text())["headline"] in md[2]
    assert "reusing the finished run" in stdout.getvalue()


@pytest.fixture(scope="module")
def capped_run(demo_run, tmp_path_factory):
    """``dipe demo --preset tiny --steps 400 --minutes 0.2`` on the fixture's benchmark: the cap stops it."""
    import contextlib
    import io

    out = tmp_path_factory.mktemp("capped")
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        rc = main(["demo", "--preset", "tiny", "--steps", "400", "--minutes", "0.2", "--out", str(out),
                   "--data", str(demo_run.out / "data"), "--no-progress", "--eval-max-images", "3"])
    return SimpleNamespace(out=out, rc=rc, stdout=stdout.getvalue())


def test_a_capped_run_says_so_in_the_headline_and_the_last_line(capped_run):
    assert capped_run.rc == 0
    m = json.loads((capped_run.out / "metrics.json").read_text())
    t = m["training"]
    step = t["global_step"]
    assert t["stop_reason"] == "time" and 1 <= step < 400 and t["steps_planned"] == 400
    assert t["time_cap_minutes"] == 0.2
    headline = f"Stopped by the time cap at step {step} of 400 (--minutes 0.2): the result is under-trained"
    speed = "at the measured" if step >= 2 else "only one step was measured"
    md = (capped_run.out / "report.md").read_text().splitlines()
    assert md[0].startswith("# dipe demo") and md[2].startswith(f"**{headline}; the full run takes ")  # the top
    assert speed in md[2] and m["headline"] in md[2]
    assert headline in (capped_run.out / "report.html").read_text()
    last = capped_run.stdout.rstrip().splitlines()[-1]
    assert last.startswith(f"dipe demo: {headline}") and speed in last
    assert f"stopped by the time cap of 12 s at step {step} of 400: under-trained" in capped_run.stdout


def test_a_cap_shorter_than_the_first_step_writes_a_report_that_no_step_finished(demo_run, tmp_path, capsys):
    """0.0001 min (6 ms) is over before the set-up is: no step, nothing evaluated, a complete report, exit 1."""
    out = tmp_path / "out"
    rc = main(["demo", "--preset", "tiny", "--steps", "400", "--minutes", "0.0001", "--out", str(out),
               "--data", str(demo_run.out / "data"), "--no-progress"])
    assert rc == 1
    printed = capsys.readouterr().out.rstrip().splitlines()
    assert printed[-1].startswith("dipe demo: No training step finished within the time cap (--minutes 0.0001)")
    md = (out / "report.md").read_text()
    assert "**No training step finished within the time cap (--minutes 0.0001): nothing was trained" in md
    assert "0 of 400 steps" in md and broken_links(out / "report.html") == []
    m = json.loads((out / "metrics.json").read_text())
    assert (m["training"]["global_step"], m["training"]["stop_reason"]) == (0, "time")
    assert "depth" not in m and not (out / "eval").exists()
    assert not (out / "train" / "dipe_stage_done.json").exists()  # not a finished run: a rerun tries again


def test_a_demo_on_the_rotation_prior_scores_the_poses_put_on_two_view_geometry(demo_run, tmp_path, monkeypatch):
    """A pose network trained on ``objective.pose_prior: two_view_rotation`` only means something on the
    two views' rotations; the demo's pose table must score it so, as ``evaluate_pose`` does by hand."""
    pytest.importorskip("cv2")
    from dipe.apps.pipeline.evaluate import _two_view
    from dipe.data.frames import TargetFrames
    from dipe.data.synth import SynthDataset
    from dipe.evaluation.pose import evaluate_pose
    from dipe.inference import PoseEstimator

    data = demo_run.out / "data"
    overrides = {**TINY_OVERRIDES, "objective.pose_prior": "two_view_rotation", "objective.sparse_depth_weight": 0.5}
    out = tmp_path / "run"
    run_demo(DemoOptions(out=out, data=data, steps=2, overrides=overrides, progress=False, grid_rows=1),
             printer=lambda _: None)
    got = json.loads((out / "eval" / "pose" / "000" / "metrics.json").read_text())
    est = PoseEstimator.from_checkpoint(out / "train" / "checkpoints" / "last.ckpt")
    assert est.pose_prior == "two_view_rotation"
    seq = SynthDataset(data, "test", offsets=(0,)).sequences[0]
    test = SynthDataset(data, "test", offsets=(0,), height=est.height, width=est.width, sequences=[seq.name])
    pairs = _two_view(seq, test.native_width, test.native_height, lambda _: None)
    args = dict(mode="pairs", num_frames=2, plot=False, two_view=pairs)
    on = evaluate_pose(est.predict, TargetFrames(test), seq.poses.double().numpy(), pose_prior=pairs,
                       prior="two_view_rotation", **args)
    alone = evaluate_pose(est.predict, TargetFrames(test), seq.poses.double().numpy(), **args)
    assert got["ate_mean"] == pytest.approx(on.ate_mean, rel=1e-9)
    assert abs(on.ate_mean - alone.ate_mean) > 1e-9
    # Without OpenCV there is no prior to put the poses on: one clear error, never the raw network's score.
    import dipe.apps.pipeline.evaluate as evaluation

    monkeypatch.setattr(evaluation, "_two_view", lambda *a, **k: None)
    with pytest.raises(RuntimeError, match="two_view_rotation.*opencv-python-headless"):
        evaluation.evaluate_run(out / "train" / "checkpoints" / "last.ckpt", data, tmp_path / "eval2",
                                progress=False, printer=lambda _: None)
