"""The one place where a run meets its hardware: device choice, precision, cuDNN/matmul settings, device
counts.

:func:`resolve_device` and :func:`pick_precision` are the applications' policy (``dipe demo``/``ablate``
pick a device and the fastest exact-enough precision for it: bf16 only where the hardware runs it natively).

:func:`device_settings` is a pure function of the config, the accelerator and the GPU's compute
capability (tests fake the capability); :func:`apply_device_settings` sets the process-wide torch
flags; :func:`check_devices` turns impossible device requests into one clear error before Lightning
starts processes (a request for more GPUs than exist, or several nodes without a cluster to start
them, would otherwise fail deep inside Lightning or wait forever for peers).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field

import torch

from dipe.config import TrainerConfig
from dipe.models.coarse_conv import COARSE_MAP_PIXELS, coarse_stage_pixels
from dipe.system import cpu_flags, cpu_isa, cpu_name, usable_cores

__all__ = [
    "CpuLayout",
    "DEVICE_CHOICES",
    "DeviceSettings",
    "apply_device_settings",
    "check_devices",
    "cpu_layout",
    "cuda_capability",
    "device_settings",
    "pick_precision",
    "resolve_channels_last",
    "resolve_coarse_conv",
    "resolve_device",
    "resolve_precision",
]

DEVICE_CHOICES = ("auto", "cpu", "cuda")
NATIVE_BF16_FLAGS = frozenset({"avx512_bf16", "amx_bf16"})

# Environment variables by which Lightning recognises a multi-node launch (SLURM, torchrun/TorchElastic,
# LSF, Kubeflow/MPI), or the manual setup it reads itself (MASTER_ADDR + NODE_RANK on every node).
_CLUSTER_MARKERS = ("SLURM_NTASKS", "TORCHELASTIC_RUN_ID", "LSB_JOBID", "OMPI_COMM_WORLD_SIZE", "KUBERNETES_PORT")


def cuda_capability() -> tuple[int, int] | None:
    """The current CUDA device's compute capability, or None without CUDA."""
    return tuple(torch.cuda.get_device_capability()) if torch.cuda.is_available() else None  # type: ignore[return-value]


def resolve_precision(requested: str, accelerator: str, capability: tuple[int, int] | None) -> str:
    """``auto`` -> ``bf16-mixed`` where bfloat16 is native (compute capability >= 8.0: Ampere and newer),
    ``16-mixed`` (with Lightning's gradient scaler) on older GPUs, ``32`` on CPU; others unchanged.

    Not ``torch.cuda.is_bf16_supported()``: it is also true where bfloat16 is emulated (V100, T4),
    several times slower than float16 there.
    """
    if requested != "auto":
        return requested
    if accelerator == "cpu" or capability is None:
        return "32"
    return "bf16-mixed" if tuple(capability) >= (8, 0) else "16-mixed"


@dataclass(frozen=True)
class DeviceSettings:
    """What :func:`apply_device_settings` sets, and notes worth printing."""

    precision: str
    cudnn_benchmark: bool
    matmul_precision: str | None  # None: leave torch's default (CPU)
    notes: tuple[str, ...] = field(default_factory=tuple)


def device_settings(
    trainer: TrainerConfig, accelerator: str, capability: tuple[int, int] | None
) -> DeviceSettings:
    """The precision and backend flags a training run uses (raises for 16-mixed on CPU)."""
    precision = resolve_precision(trainer.precision, accelerator, capability)
    if precision == "16-mixed" and accelerator == "cpu":
        raise ValueError("config key 'trainer.precision': '16-mixed' needs a GPU; use 'bf16-mixed' or '32' on CPU")
    cuda = accelerator in ("gpu", "cuda") and capability is not None
    notes: list[str] = []
    if precision == "bf16-mixed" and cuda and tuple(capability) < (8, 0):  # type: ignore[arg-type]
        notes.append(
            f"bf16-mixed on compute capability {capability[0]}.{capability[1]} is emulated; "  # type: ignore[index]
            "'16-mixed' (or 'auto') is faster there"
        )
    # cuDNN's autotuner picks kernels per input shape: worth it at a fixed training size; it would
    # also pick non-deterministic kernels, so deterministic mode turns it off.
    benchmark = bool(trainer.cudnn_benchmark and cuda and not trainer.deterministic)
    return DeviceSettings(
        precision=precision,
        cudnn_benchmark=benchmark,
        matmul_precision=trainer.matmul_precision if cuda else None,
        notes=tuple(notes),
    )


def apply_device_settings(settings: DeviceSettings) -> None:
    """Set torch's process-wide flags (cuDNN autotuning, float32 matmul precision)."""
    torch.backends.cudnn.benchmark = settings.cudnn_benchmark
    if settings.matmul_precision is not None:
        torch.set_float32_matmul_precision(settings.matmul_precision)


def _requested_count(devices: int | str, available: int) -> tuple[int, str]:
    """``(processes per node, how it was asked)`` for Lightning's ``devices`` (int, "-1", "0,1", "auto")."""
    if isinstance(devices, int):
        return (available if devices == -1 else devices), str(devices)
    text = str(devices).strip()
    if text in ("auto", "-1"):
        return available, text
    if "," in text:
        ids = [int(x) for x in text.split(",") if x.strip()]
        return (max(ids) + 1 if ids else 0), text
    return int(text), text


def check_devices(
    accelerator: str,
    devices: int | str,
    num_nodes: int,
    env: Mapping[str, str] | None = None,
    gpu_count: int | None = None,
    cpu_count: int | None = None,
) -> None:
    """One clear ``ValueError`` for device requests that cannot run (counts are faked in tests)."""
    env = os.environ if env is None else env
    if accelerator in ("gpu", "cuda"):
        found = torch.cuda.device_count() if gpu_count is None else gpu_count
        what = "CUDA GPU(s)"
    else:
        found = (os.cpu_count() or 1) if cpu_count is None else cpu_count
        what = "CPU core(s) (one process per device)"
    wanted, asked = _requested_count(devices, found)
    if wanted > found:
        raise ValueError(
            f"config key 'trainer.devices': {asked} asks for {wanted} device(s), but this machine has {found} {what}"
        )
    if num_nodes > 1 and not (any(k in env for k in _CLUSTER_MARKERS) or ("MASTER_ADDR" in env and "NODE_RANK" in env)):
        raise ValueError(
            f"config key 'trainer.num_nodes': {num_nodes} nodes need a cluster launcher that starts dipe on "
            "every node (SLURM's srun, torchrun --nnodes, LSF's jsrun), or MASTER_ADDR, MASTER_PORT and "
            "NODE_RANK set on each node; none is set here, so the run would wait for the other nodes forever"
        )


def resolve_device(device: str) -> str:
    """``auto`` -> ``cuda`` when a CUDA device is available, else ``cpu``; an unknown name, or ``cuda``
    where there is none, is an error naming the value."""
    if device not in DEVICE_CHOICES:
        raise ValueError(f"--device must be auto, cpu or cuda, got {device!r}")
    from dipe.inference.checkpoint import resolve_device as torch_device  # the one check of a device name

    return torch_device(device).type


@dataclass(frozen=True)
class CpuLayout:
    """How a CPU run uses the machine, decided from the CPU's features and the config; printed in the run
    summary so that a figure can be traced to the choices behind it.

    Attributes:
        cpu, isa: model name and widest vector ISA (:func:`dipe.system.cpu_isa`).
        threads: intra-op threads (``trainer.cpu_threads``; 0 = the cores this process may use).
        native_bf16: bfloat16 runs natively (AMX or AVX-512 BF16): ``bf16-mixed`` is the fast precision;
            elsewhere oneDNN emulates it, slower than float32.
        channels_last: NHWC activations (``trainer.channels_last``).
        coarse_conv: the encoders' last stage as NCHW matrix products on small maps (``trainer.coarse_conv``).
    """

    cpu: str
    isa: str
    threads: int
    native_bf16: bool
    channels_last: bool
    coarse_conv: bool = False

    def summary(self, precision: str, auto: bool = False, coarse_auto: bool = False) -> str:
        """The run summary's line; ``auto``/``coarse_auto``: the memory format / the last stage's convolution
        was chosen here (``channels_last: auto``, ``coarse_conv: auto``)."""
        auto = f": auto for {self.isa}" if auto else ""
        fast = "bf16-mixed" if self.native_bf16 else "32"
        why = (
            "native bf16" if self.native_bf16 else f"no native bf16 on {self.isa}: bf16-mixed would be emulated, slower"
        )
        hint = "" if precision == fast else f"; the fast precision here is {fast} (trainer.precision)"
        coarse_why = f": auto for {self.isa}" if coarse_auto else ""
        coarse = f", encoder stage 4 as NCHW im2col (trainer.coarse_conv{coarse_why})" if self.coarse_conv else ""
        return (
            f"cpu: {self.cpu} ({self.isa}), {self.threads} threads (trainer.cpu_threads), "
            f"{'channels_last' if self.channels_last else 'NCHW'} (trainer.channels_last{auto}){coarse}, "
            f"precision {precision} [{why}{hint}]"
        )


# On AVX2 (no AVX-512) oneDNN's NHWC convolutions win only on small maps: the step at 160x64 batch 8 took
# 1.22 s channels_last against 1.32-1.36 s NCHW, at 320x96 batch 8 3.28 against 3.07 s, at 640x192 batch 4
# 8.51 against 7.25 s (AMD EPYC Zen 3, fp32, docs/decisions.md). Below this many pixels per image: NHWC.
AVX2_CHANNELS_LAST_MAX_PIXELS = 160 * 96
AVX512_ISAS = ("AMX", "AVX-512 BF16", "AVX-512")  # dipe.system.cpu_isa's names for the Xeon-class CPUs


def resolve_channels_last(setting: bool | str, isa: str, height: int, width: int, accelerator: str = "cpu") -> bool:
    """``trainer.channels_last``: a bool is kept; ``auto`` is True on a GPU and on CPUs with AVX-512 or AMX
    (measured faster at every size on the Xeon), and on other CPUs only for images of at most
    :data:`AVX2_CHANNELS_LAST_MAX_PIXELS` pixels."""
    if isinstance(setting, bool):
        return setting
    if accelerator != "cpu" or isa in AVX512_ISAS:
        return True
    return height * width <= AVX2_CHANNELS_LAST_MAX_PIXELS


def resolve_coarse_conv(setting: str, isa: str, height: int, width: int, accelerator: str = "cpu") -> bool:
    """``trainer.coarse_conv``: ``im2col``/``native`` are kept; ``auto`` is im2col on a CPU without AVX-512 or
    AMX when the encoders' stride-32 map has at most :data:`COARSE_MAP_PIXELS`
    pixels. Measured on AVX2 only (the demo's step 0.85 -> 0.75 s, docs/decisions.md); the Xeon keeps oneDNN's."""
    if setting != "auto":
        return setting == "im2col"
    if accelerator != "cpu" or isa in AVX512_ISAS:
        return False
    return coarse_stage_pixels(height, width) <= COARSE_MAP_PIXELS


LOADER_WORKERS = 4  # data.num_workers: auto anywhere but a CPU run on 2 cores or fewer


def resolve_loader_workers(setting: int | str, accelerator: str = "cpu", cores: int | None = None) -> int:
    """``data.num_workers``: an integer is kept; ``auto`` is 0 for a CPU run on at most 2 usable cores and
    :data:`LOADER_WORKERS` otherwise. On 2 cores a loader process has no core of its own: it takes its
    time from the two compute threads and adds the hand-over, so the demo's step ran 4-8% slower with one
    worker than with the loading done between steps (docs/decisions.md). More cores were not measured."""
    if not isinstance(setting, str):
        return int(setting)
    cores = usable_cores() if cores is None else int(cores)
    return 0 if accelerator == "cpu" and cores <= 2 else LOADER_WORKERS


def cpu_layout(
    trainer: TrainerConfig,
    flags: set[str] | None = None,
    cores: int | None = None,
    size: tuple[int, int] = (64, 160),
) -> CpuLayout:
    """The :class:`CpuLayout` of a CPU run training at ``size`` (height, width); ``flags`` and ``cores`` are
    read from the machine unless given (tests pass them). Threads default to the usable cores: torch's own
    default counts the machine's cores, which oversubscribes a process that a container or ``taskset``
    limits to fewer."""
    flags = cpu_flags() if flags is None else set(flags)
    cores = usable_cores() if cores is None else int(cores)
    threads = trainer.cpu_threads if trainer.cpu_threads > 0 else cores
    isa = cpu_isa(flags)
    return CpuLayout(
        cpu=cpu_name(),
        isa=isa,
        threads=threads,
        native_bf16=bool(NATIVE_BF16_FLAGS & flags),
        channels_last=resolve_channels_last(trainer.channels_last, isa, *size),
        coarse_conv=resolve_coarse_conv(trainer.coarse_conv, isa, *size),
    )


def pick_precision(device: str) -> str:
    """The applications' precision for ``device``: on CUDA :func:`resolve_precision`'s ``auto`` (bf16 where
    native, else 16-mixed); on a CPU ``bf16-mixed`` with AVX512-BF16 or AMX (oneDNN runs convolutions
    several times faster there, docs/decisions.md), else ``32``.

    oneDNN also "supports" bf16 by emulation on plain AVX512, which is slower than float32: only the
    native flags count. Where the flags cannot be read (no /proc/cpuinfo), oneDNN's answer is trusted.
    """
    if device == "cuda":
        return resolve_precision("auto", "cuda", cuda_capability())
    if not torch.backends.mkldnn.is_available():
        return "32"
    try:
        if bool(torch.ops.mkldnn._is_mkldnn_bf16_supported()):
            flags = cpu_flags()
            if not flags or NATIVE_BF16_FLAGS & flags:
                return "bf16-mixed"
    except (AttributeError, RuntimeError):
        pass
    return "32"
