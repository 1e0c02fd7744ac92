"""The CPU-dependent choices of a run, decided from the CPU's feature flags (forced here) and printed."""

from __future__ import annotations

import pytest

from dipe.config import TrainerConfig, load_config
from dipe.system import cpu_isa
from dipe.training.device import cpu_layout

AVX2 = {"sse4_2", "avx", "avx2", "fma"}  # an AMD EPYC (Zen) or an older Intel Core
AVX512 = AVX2 | {"avx512f", "avx512bw", "avx512vl"}
AMX = AVX512 | {"avx512_bf16", "amx_bf16", "amx_tile"}


def test_isa_names_the_widest_vector_instructions():
    assert cpu_isa(AVX2) == "AVX2"
    assert cpu_isa(AVX512) == "AVX-512"
    assert cpu_isa(AVX512 | {"avx512_bf16"}) == "AVX-512 BF16"
    assert cpu_isa(AMX) == "AMX"
    assert cpu_isa({"sse2", "sse4_1"}) == "no AVX2"


def test_layout_follows_the_flags_and_says_why_in_the_summary():
    avx2 = cpu_layout(TrainerConfig(), flags=AVX2, cores=2)
    assert (avx2.isa, avx2.threads, avx2.native_bf16) == ("AVX2", 2, False)
    line = avx2.summary("32")
    assert "(AVX2), 2 threads" in line and "no native bf16 on AVX2" in line and "the fast precision" not in line
    # Asking for bf16 where it is only emulated: the summary says which precision is the fast one here.
    assert "the fast precision here is 32" in avx2.summary("bf16-mixed")

    amx = cpu_layout(TrainerConfig(), flags=AMX, cores=2)
    assert amx.isa == "AMX" and amx.native_bf16
    assert "the fast precision here is bf16-mixed" in amx.summary("32")
    assert "[native bf16]" in amx.summary("bf16-mixed")


def test_config_keys_override_the_automatic_choice():
    layout = cpu_layout(TrainerConfig(cpu_threads=1, channels_last=False), flags=AVX2, cores=16)
    assert layout.threads == 1 and not layout.channels_last and "NCHW" in layout.summary("32")
    assert cpu_layout(TrainerConfig(), flags=AVX2, cores=16).threads == 16


def test_negative_thread_count_is_refused_by_name():
    with pytest.raises(ValueError, match="trainer.cpu_threads"):
        load_config(None, {"trainer.cpu_threads": -1})


def test_memory_format_auto_follows_the_isa_and_the_size():
    """channels_last wins on AVX-512/AMX and at 160x64 on AVX2; it loses on AVX2 from 320x96 up (measured)."""
    from dipe.training.device import resolve_channels_last

    assert resolve_channels_last("auto", "AVX2", 64, 160)  # the demo: 1.22 s NHWC against 1.32-1.36 s NCHW
    assert not resolve_channels_last("auto", "AVX2", 96, 320)  # 3.28 s against 3.07 s
    assert not resolve_channels_last("auto", "AVX2", 192, 640)  # 8.51 s against 7.25 s
    assert resolve_channels_last("auto", "AMX", 192, 640) and resolve_channels_last("auto", "AVX-512", 192, 640)
    assert resolve_channels_last("auto", "AVX2", 192, 640, accelerator="gpu")
    assert resolve_channels_last(True, "AVX2", 192, 640) and not resolve_channels_last(False, "AMX", 64, 160)
    kitti = cpu_layout(TrainerConfig(), flags=AVX2, cores=2, size=(192, 640))
    assert not kitti.channels_last and "NCHW (trainer.channels_last: auto for AVX2)" in kitti.summary("32", auto=True)
    assert cpu_layout(TrainerConfig(), flags=AMX, cores=2, size=(192, 640)).channels_last


def test_memory_format_takes_true_false_or_auto_only():
    assert load_config(None, {"trainer.channels_last": False}).trainer.channels_last is False
    assert load_config(None, {}).trainer.channels_last == "auto"
    with pytest.raises(ValueError, match="trainer.channels_last"):
        load_config(None, {"trainer.channels_last": "nhwc"})


def test_loader_workers_auto_follows_the_cores_and_an_integer_is_kept():
    """auto: no loader process on a 2-core CPU run (measured slower there), the old default elsewhere."""
    from dipe.training.device import LOADER_WORKERS, resolve_loader_workers

    assert resolve_loader_workers("auto", "cpu", cores=2) == 0
    assert resolve_loader_workers("auto", "cpu", cores=1) == 0
    assert resolve_loader_workers("auto", "cpu", cores=8) == LOADER_WORKERS == 4
    assert resolve_loader_workers("auto", "gpu", cores=2) == 4  # a GPU step leaves the cores to the loader
    assert resolve_loader_workers(1, "cpu", cores=2) == 1 and resolve_loader_workers(0, "gpu", cores=64) == 0
    demo = load_config("demo", {})
    assert demo.data.num_workers == "auto"


@pytest.mark.parametrize("value", [-1, "two", "Auto"])
def test_loader_workers_take_a_count_or_auto_only(value):
    with pytest.raises(ValueError, match="data.num_workers"):
        load_config(None, {"data.num_workers": value})


@pytest.mark.slow
def test_the_loader_worker_count_does_not_change_training(tmp_path):
    """The choice auto makes depends on the machine, so the result must not: three steps with the loading
    in the training process and with two loader processes end at the same weights, bit for bit, and the
    summary names the resolved count."""
    import torch
    from test_train_fixtures import make_tiny_dataset, tiny_overrides

    from dipe.config import load_config as load
    from dipe.training.device import resolve_loader_workers
    from dipe.training.run import train

    root = make_tiny_dataset(tmp_path / "data", {"train": 6, "val": 3})
    weights = []
    for workers in ("auto", 2):
        lines: list[str] = []
        extra = {"data.num_workers": workers, "trainer.max_steps": 3, "trainer.max_epochs": 10, "trainer.seed": 3}
        config = load(None, tiny_overrides(root, tmp_path / f"run{workers}", **extra))
        result = train(config, printer=lines.append)
        ckpt = torch.load(result.last_checkpoint, map_location="cpu", weights_only=True)
        weights.append(ckpt["state_dict"])
        summary = next(line for line in lines if "loader workers" in line)
        if workers == "auto":
            expected = resolve_loader_workers("auto", "cpu")  # 0 on a 2-core machine like CI's
            assert f"; {expected} loader workers (data.num_workers: auto," in summary
        else:
            assert "; 2 loader workers;" in summary and "data.num_workers: auto" not in summary
    assert weights[0].keys() == weights[1].keys()
    assert all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])


def test_coarse_conv_auto_is_im2col_on_avx2_at_small_sizes_only():
    """The encoders' last stage as NCHW matrix products: measured faster on AVX2 at 160x64 (2x5 maps), not
    measured on AVX-512/AMX or GPUs, and left to oneDNN on the larger maps of 320x96 and up."""
    from dipe.training.device import resolve_coarse_conv

    assert resolve_coarse_conv("auto", "AVX2", 64, 160)  # 2x5 = 10 pixels
    assert resolve_coarse_conv("auto", "AVX2", 96, 160)  # 3x5 = 15
    assert not resolve_coarse_conv("auto", "AVX2", 96, 320)  # 3x10 = 30
    assert not resolve_coarse_conv("auto", "AVX2", 192, 640)
    assert not resolve_coarse_conv("auto", "AMX", 64, 160) and not resolve_coarse_conv("auto", "AVX-512", 64, 160)
    assert not resolve_coarse_conv("auto", "AVX2", 64, 160, accelerator="gpu")
    assert resolve_coarse_conv("im2col", "AMX", 192, 640) and not resolve_coarse_conv("native", "AVX2", 64, 160)

    demo = cpu_layout(TrainerConfig(), flags=AVX2, cores=2, size=(64, 160))
    assert demo.coarse_conv and "encoder stage 4 as NCHW im2col (trainer.coarse_conv)" in demo.summary("32")
    assert "(trainer.coarse_conv: auto for AVX2)" in demo.summary("32", coarse_auto=True)
    assert not cpu_layout(TrainerConfig(), flags=AMX, cores=2, size=(64, 160)).coarse_conv
    forced = cpu_layout(TrainerConfig(coarse_conv="native"), flags=AVX2, cores=2, size=(64, 160))
    assert not forced.coarse_conv and "im2col" not in forced.summary("32")


def test_coarse_conv_takes_auto_native_or_im2col_only():
    assert load_config(None, {}).trainer.coarse_conv == "auto"
    assert load_config(None, {"trainer.coarse_conv": "native"}).trainer.coarse_conv == "native"
    with pytest.raises(ValueError, match="trainer.coarse_conv"):
        load_config(None, {"trainer.coarse_conv": "unfold"})
