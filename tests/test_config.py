"""RunConfig: paper defaults, YAML round trip, includes, overrides, and errors that name the key."""

from __future__ import annotations

from pathlib import Path

import pytest

from dipe.config import (
    RunConfig,
    config_from_dict,
    load_config,
    parse_overrides,
    save_config,
)

CONFIGS = Path(__file__).resolve().parents[1] / "src" / "dipe" / "configs"


def test_defaults_are_the_papers():
    c = RunConfig()
    assert (c.data.width, c.data.height, c.data.batch_size, c.data.offsets) == (640, 192, 16, (0, -1, 1))
    assert (c.optim.lr, c.optim.milestones, c.optim.gamma, c.trainer.max_epochs) == (1e-4, (15, 18), 0.2, 20)
    assert c.model.pose_mode == "pairs" and c.objective.multiscale == "weighted" and c.objective.outlier_mask


def test_saved_config_reloads_equal(tmp_path):
    c = load_config(
        None,
        {
            "data.root": "/x",
            "data.offsets": [0, -2, -1, 1, 2],
            "trainer.devices": 2,
            "objective.outlier_upper": 0.7,
            "data.options": {"camera": 0},
        },
    )
    path = save_config(c, tmp_path / "run" / "config.yaml")
    again = load_config(path)
    assert again == c  # the saved name wins over the file stem
    assert again.data.offsets == (0, -2, -1, 1, 2) and again.trainer.devices == 2
    assert [p.name for p in path.parent.iterdir()] == ["config.yaml"]  # no temporary left behind


def test_overrides_are_typed():
    o = parse_overrides(["--objective.outlier_mask", "false", "--optim.lr=1e-3", "--trainer.max-steps", "10"])
    c = load_config(None, o)
    assert c.objective.outlier_mask is False and c.optim.lr == pytest.approx(1e-3) and c.trainer.max_steps == 10


@pytest.mark.parametrize(
    "tree, words",
    [
        ({"data": {"rot": "x"}}, ["data.rot", "data.root"]),
        ({"objective": {"outlier_mak": True}}, ["objective.outlier_mak"]),
        ({"data": {"offsets": [-1, 1]}}, ["data.offsets", "[-1, 1]"]),
        ({"data": {"width": 100}}, ["data.width", "100", "32"]),
        ({"trainer": {"precision": "fp8", "accelerator": "cpu"}}, ["trainer.precision", "fp8"]),
        ({"trainer": {"keep_checkpoints": "last,bset"}}, ["trainer.keep_checkpoints", "bset"]),
        ({"objective": {"multiscale": "fancy"}}, ["objective.multiscale", "fancy"]),
        ({"trainer": {"max_steps": "ten"}}, ["trainer.max_steps", "ten"]),
        ({"data": {"dataset": "nope"}}, ["data.dataset", "nope"]),
        ({"trainer": {"max_time": "soon"}}, ["trainer.max_time", "soon"]),
        ({"data": {"crop_prob": 1.5}}, ["data.crop_prob", "1.5"]),
        ({"data": {"crop_scale": 0.8}}, ["data.crop_scale", "0.8"]),
        # NaN passes every range check ("< 0" is False): refused by name for every key, nested options too.
        ({"objective": {"pose_teacher_weight": float("nan")}}, ["objective.pose_teacher_weight", "finite", "nan"]),
        ({"optim": {"weight_decay": float("nan")}}, ["optim.weight_decay", "finite"]),
        ({"data": {"options": {"intrinsics": [1.0, 2.0, float("inf"), 4.0]}}}, ["data.options.intrinsics[2]", "inf"]),
    ],
)
def test_bad_values_name_the_key(tree, words):
    with pytest.raises(ValueError) as err:
        config_from_dict(tree)
    for w in words:
        assert w in str(err.value)


def test_include_and_cycle(tmp_path):
    (tmp_path / "a.yaml").write_text("data: {batch_size: 4}\noptim: {lr: 2.0e-4}\n")
    (tmp_path / "b.yaml").write_text("base: a.yaml\ndata: {batch_size: 8}\n")
    c = load_config(tmp_path / "b.yaml")
    assert (c.name, c.data.batch_size, c.optim.lr) == ("b", 8, 2e-4)
    (tmp_path / "c.yaml").write_text("base: d.yaml\n")
    (tmp_path / "d.yaml").write_text("base: c.yaml\n")
    with pytest.raises(ValueError, match="cycle"):
        load_config(tmp_path / "c.yaml")
    with pytest.raises(FileNotFoundError, match="missing.yaml"):
        load_config(tmp_path / "missing.yaml")


def test_every_shipped_config_loads_and_the_ablations_match_table_ii():
    files = sorted(CONFIGS.glob("*.yaml"))
    assert len(files) >= 11
    configs = {f.stem: load_config(f) for f in files}
    table = {  # outlier mask, multi-scale scheme
        "ablation_baseline": (False, "plain"),
        "ablation_outlier": (True, "plain"),
        "ablation_weighted": (False, "weighted"),
        "ablation_dipe": (True, "weighted"),
        "monodepth2": (False, "full_resolution"),
    }
    for name, (outlier, scheme) in table.items():
        o = configs[name].objective
        assert (o.outlier_mask, o.multiscale) == (outlier, scheme), name
        assert o.in_image_mask and o.auto_mask and o.min_reprojection
    assert configs["kitti_odom_all5"].data.offsets == (0, -2, -1, 1, 2)
    assert not configs["kitti_odom_all5"].objective.min_reprojection
    assert configs["kitti_odom_all3"].model.pose_mode == "all"
    assert configs["kitti_eigen_zhou"] == load_config(CONFIGS / "kitti_eigen_zhou.yaml")


def test_zero_padded_override_stays_a_string():
    from dipe.config import parse_overrides

    assert parse_overrides(["--data.train_split", "07", "--trainer.max_steps", "10"]) == {
        "data.train_split": "07",
        "trainer.max_steps": 10,
    }


def test_pose_decoder_learning_rate_scale_makes_a_second_param_group():
    from dipe.config import RunConfig, validate_config
    from dipe.training.module import DiPEModule

    cfg = RunConfig()
    cfg.data.width, cfg.data.height = 64, 64
    cfg.model.pretrained = "scratch"
    cfg.optim.pose_decoder_lr_scale = 20.0
    module = DiPEModule(cfg, pretrained="scratch")
    groups = module.configure_optimizers()["optimizer"].param_groups
    assert [g["lr"] for g in groups] == [1e-4, 2e-3]
    n_decoder = sum(1 for _ in module.pose_net.decoder.parameters())
    assert len(groups[1]["params"]) == n_decoder
    assert len(groups[0]["params"]) + n_decoder == sum(1 for _ in module.parameters())
    cfg.optim.pose_decoder_lr_scale = 0.0
    import pytest

    with pytest.raises(ValueError, match="pose_decoder_lr_scale"):
        validate_config(cfg)


def test_a_packaged_config_loads_by_name_and_by_file_name():
    by_name = load_config("kitti_eigen_zhou")
    assert by_name == load_config("kitti_eigen_zhou.yaml") == load_config(CONFIGS / "kitti_eigen_zhou.yaml")
    assert by_name.name == "kitti_eigen_zhou"


def test_an_unknown_config_lists_the_packaged_names(tmp_path):
    with pytest.raises(FileNotFoundError, match="packaged configs: .*kitti_eigen_zhou"):
        load_config("no_such_config")
    with pytest.raises(FileNotFoundError, match="neither a file nor a packaged config"):
        load_config(tmp_path / "missing.yaml")
