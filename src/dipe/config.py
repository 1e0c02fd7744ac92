"""One run, one YAML file: the configuration dataclasses, their YAML form and command-line overrides.

The defaults are the paper's (docs/method.md#training-recipe): KITTI at 640x192, batch 16, Adam 1e-4 divided by 5
after epochs 15 and 18, 20 epochs, frames ``(0, -1, 1)``, pose in pairs. A YAML file only names what it
changes; ``base: other.yaml`` includes another file first (so ablations share one base). Every key is
checked: an unknown key or an impossible value is an error naming the dotted key, before any work starts.

Why this file is long: the dataclasses are the schema, and the YAML reading, type coercion, overrides and
per-key validation all walk the same fields; kept together, a new key is added and checked in one file.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import re
import types
import typing
from dataclasses import dataclass, field
from datetime import timedelta
from pathlib import Path
from typing import Any

import yaml

from dipe.atomic import atomic_write_text
from dipe.mapping_file import read_mapping
from dipe.objective import ObjectiveConfig

__all__ = [
    "DataConfig",
    "KeepCheckpoints",
    "LogConfig",
    "ModelConfig",
    "ObjectiveConfig",
    "OptimConfig",
    "PRECISIONS",
    "RunConfig",
    "TrainerConfig",
    "apply_overrides",
    "config_from_dict",
    "config_to_dict",
    "config_to_yaml",
    "load_config",
    "parse_keep_checkpoints",
    "parse_max_time",
    "parse_overrides",
    "read_config_tree",
    "save_config",
    "validate_config",
]

PRECISIONS = ("32", "16-mixed", "bf16-mixed", "64", "auto")
MATMUL_PRECISIONS = ("highest", "high", "medium")
COMPILE_MODES = ("off", "objective", "all")
COARSE_CONV_CHOICES = ("auto", "native", "im2col")
ACCELERATORS = ("auto", "cpu", "gpu", "cuda", "mps")


@dataclass
class DataConfig:
    """Where the frames come from and how they are batched (``batch_size`` is per process)."""

    dataset: str = "kitti"  # a registry name (synth, kitti, kitti_odom, folder, cityscapes) or "module:Class"
    root: str = ""
    train_split: str = "train"
    val_split: str = "val"
    offsets: tuple[int, ...] = (0, -1, 1)
    height: int = 192
    width: int = 640
    batch_size: int = 16
    val_batch_size: int = 16
    # Loader processes; "auto" (dipe.training.device.resolve_loader_workers): none for a CPU run with at most
    # 2 usable cores, where they compete with the compute threads (the demo's step was 4-8% slower with one,
    # docs/decisions.md), else 4. Augmentation is keyed per sample, so the count never changes the result.
    num_workers: int | str = 4
    # Hold the decoded, resized samples in memory after their first read: "auto"
    # (dipe.training.data.resolve_memory_cache) when the loading runs in the training process and the split
    # fits in min(2 GiB, RAM / 8); true/false force it. Bit for bit the same training either way.
    memory_cache: bool | str = "auto"
    pin_memory: bool = True
    augment: bool = True
    jitter_prob: float = 0.5
    flip_prob: float = 0.5
    # Zoom (dipe.data.augment.crop_sample): the share of samples cut to a random window of 1/s of the image,
    # s uniform in [1, crop_scale], and resized back with the intrinsics it implies; 0 turns it off
    crop_prob: float = 0.0
    crop_scale: float = 1.25
    val_max_samples: int = 0  # 0: the whole val split; else a fixed, evenly spaced subset
    eval_max_depth: float = 80.0  # validation depth metrics count ground truth in (1e-3, eval_max_depth)
    options: dict[str, Any] = field(default_factory=dict)  # dataset-specific constructor arguments


@dataclass
class ModelConfig:
    """The depth and pose networks (ResNet encoders)."""

    num_layers: int = 18
    pose_num_layers: int = 18
    # "auto"/"imagenet": ImageNet weights (local file, torch cache, else torchvision download; offline: an
    # error); "if-available": local or cached weights, else scratch; "scratch"; or a path (dipe.models.weights)
    pretrained: str = "auto"
    pose_mode: str = "pairs"  # "pairs" or "all" (all frames in one pass, odometry 3-/5-frame)
    # The pose network sees its frames average-pooled by this factor (1: full resolution, the paper's). Its
    # encoder was half of the demo step's convolutions; 2 makes that part 4x cheaper (docs/decisions.md).
    pose_downsample: int = 1
    # The pose decoder's factor on the translation (0.01, the paper's, as on the rotation; any other value is
    # not the paper): how large the first steps are against the depth range (docs/results.md).
    pose_translation_scale: float = 0.01
    # A step's length where a pose prior holds, at inference (evaluation, prediction): "network" (the pose
    # network's) or "depth" (the depth network's at the pair's triangulated tracks, dipe.teacher.
    # step_length_from_depth). Training always uses the network's; so a trained model may be scored either way.
    pose_length: str = "network"
    # A dipe checkpoint whose network weights start the run, with a fresh optimiser, schedule and step
    # counter (fine-tuning, warm-started ablations); empty: ImageNet or scratch per ``pretrained``.
    init_from: str = ""


@dataclass
class OptimConfig:
    """Adam with a step schedule stepped at the END of each epoch (15 epochs at lr, 3 at lr/5, 2 at lr/25)."""

    lr: float = 1e-4
    beta1: float = 0.9
    beta2: float = 0.999
    weight_decay: float = 0.0
    milestones: tuple[int, ...] = (15, 18)
    gamma: float = 0.2
    # Linear learning-rate warm-up over the first N optimiser steps (0: none, the paper's). From scratch at
    # a high lr the depth decoder's sigmoid can saturate in the first ten steps, a constant depth that some
    # seeds never leave (docs/faq.md, "My depth network predicts one constant depth"); a warm-up keeps
    # the first updates small.
    warmup_steps: int = 0
    # Linear learning-rate decay over the last fraction of trainer.max_steps, to 1/N of the lr on the last of
    # those N steps (0: none, the paper's, which decays by epochs through the milestones). A fraction, so that
    # `dipe demo --steps N` keeps the schedule's shape. A short run that stops at a high lr ends wherever its
    # last updates threw it; a cool-down lets it settle (docs/results.md#the-demo-recipe-and-its-candidates).
    cooldown_fraction: float = 0.0
    pose_decoder_lr_scale: float = 1.0  # the pose decoder's lr is lr * this (1: the paper's single lr)
    # torch's fused Adam: the same update as the per-parameter loop in one kernel over all parameters
    # (several times faster on CPU: docs/decisions.md, "SSIM box filter, decoder padding, fused Adam"). False: the loop.
    fused: bool = True


@dataclass
class TrainerConfig:
    """The loop: Lightning's devices, precision, limits and checkpoints."""

    max_epochs: int = 20
    max_steps: int = -1  # -1: no step limit
    max_time: str = ""  # a time cap, "DD:HH:MM:SS" or seconds, counted from the set-up on; empty: no cap
    accelerator: str = "auto"
    devices: int | str = "auto"
    strategy: str = "auto"
    num_nodes: int = 1
    # "auto": bf16-mixed on a GPU that runs bfloat16 natively (compute capability >= 8.0), 16-mixed
    # with a gradient scaler on older GPUs, 32 on CPU (dipe.training.device.resolve_precision).
    # A config that says 16-mixed loads anywhere (inference, export); only TRAINING it on CPU is an error.
    precision: str = "32"
    seed: int = 42
    # True: bit-exact repeats and resumes on CPU. On CUDA, grid_sample, reflection padding and
    # interpolate have no deterministic backward (atomic adds): same data order and seeds, but float
    # sums may differ in the last bits. docs/gpu.md.
    deterministic: bool = False
    checkpoint_every_n_steps: int = 1000  # 0: only at the end of each epoch
    # Which checkpoints stay on disk, one mechanism for every save: "last" (always kept: what
    # --resume last reads), "best" (lowest validation AbsRel), "every=N" (the end of every N-th epoch),
    # "all" (nothing removed). Comma-separated, e.g. "last,best,every=5" (dipe.training.retention).
    keep_checkpoints: str = "last,best"
    # The loss is checked for NaN/inf on the device every step, but read on the host (a sync) only
    # every N steps and before each checkpoint: a NaN stops training at most N steps late, on every
    # process at once, and no checkpoint with NaN weights is written.
    finite_check_every_n_steps: int = 10
    val_every_n_epochs: int = 1
    progress_bar: bool = True
    progress_every_n_steps: int = 10  # progress bar refresh (each refresh reads the shown values: a sync)
    # torch.set_float32_matmul_precision for training on CUDA: "high" lets float32 matmuls and
    # convolutions use TF32 on Ampere and newer (10 mantissa bits, ~1e-3 relative); "highest": full fp32.
    matmul_precision: str = "high"
    cudnn_benchmark: bool = True  # cuDNN picks the fastest kernels for the fixed training size (CUDA only)
    # NHWC activations (same loss): true, false, or "auto": decided from the CPU's ISA and the training size
    # (dipe.training.device.resolve_channels_last; it wins on AVX-512/AMX and at small sizes on AVX2, and
    # loses 6-17% on AVX2 from 320x96 up: docs/decisions.md); channels_last on a GPU.
    channels_last: bool | str = "auto"
    # The encoders' last stage on maps of at most 16 pixels (2x5 at 160x64): "im2col" runs it in NCHW as one
    # matrix product per convolution, "native" leaves it to the framework's convolution, "auto" picks im2col on
    # CPUs without AVX-512/AMX when the training size gives such maps (dipe.training.device.resolve_coarse_conv;
    # the demo's step 0.85 -> 0.75 s on AVX2, docs/decisions.md). Same weights either way.
    coarse_conv: str = "auto"
    # Intra-op threads of a CPU run; 0: the cores this process may use (its affinity). Printed in the
    # run summary with the CPU's ISA (dipe.training.device.cpu_layout).
    cpu_threads: int = 0
    compile: str = "off"  # torch.compile: "off", "objective" (fuses the loss's elementwise work), "all"
    # The first N optimiser steps train without the auto-mask (0: the paper, auto-mask from the start).
    # From scratch, the auto-mask can trap the pose network: docs/results.md#training-from-scratch-the-auto-mask-trap.
    auto_mask_warmup_steps: int = 0
    # The first N optimiser steps train without the outlier mask (0: the paper). From scratch the mask
    # made depth worse at equal steps (docs/results.md, "Table II: the ablation at equal steps"); this tests
    # whether it helps later.
    outlier_warmup_steps: int = 0


@dataclass
class LogConfig:
    """TensorBoard scalars every ``every_n_steps``; images and masks every ``images_every_n_steps``."""

    every_n_steps: int = 50
    images_every_n_steps: int = 500  # 0: no images
    num_images: int = 2
    histogram_samples: int = 4  # fixed validation samples whose photometric errors are tracked (Fig. 3)
    histogram_bins: int = 50
    histogram_max_error: float = 0.5
    tensorboard: bool = True


@dataclass
class RunConfig:
    """Everything that defines a run; saved as ``config.yaml`` in the run folder."""

    name: str = "dipe"
    out: str = ""  # run folder; empty: runs/<name>
    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    objective: ObjectiveConfig = field(default_factory=ObjectiveConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    trainer: TrainerConfig = field(default_factory=TrainerConfig)
    log: LogConfig = field(default_factory=LogConfig)

    @property
    def run_dir(self) -> Path:
        return Path(self.out) if self.out else Path("runs") / self.name

    @property
    def source_offsets(self) -> tuple[int, ...]:
        return tuple(o for o in self.data.offsets if o != 0)


# --------------------------------------------------------------------------------------------------
# dict <-> dataclass with checked types
# --------------------------------------------------------------------------------------------------


def _type_name(hint: Any) -> str:
    return getattr(hint, "__name__", None) or str(hint).replace("typing.", "")


def _coerce(value: Any, hint: Any, key: str) -> Any:
    """Convert a YAML value to the field's type, or raise ValueError naming the key."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        members = typing.get_args(hint)
        if value is None and type(None) in members:
            return None
        for member in members:  # an exact type match first, so 2 stays an int in ``int | str``
            if (
                member is not type(None)
                and isinstance(value, member)
                and not (member is int and isinstance(value, bool))
            ):
                return value
        errors = []
        for member in members:
            if member is type(None):
                continue
            try:
                return _coerce(value, member, key)
            except ValueError as exc:
                errors.append(str(exc))
        raise ValueError(f"config key {key!r}: {value!r} is not a {_type_name(hint)}")
    if origin is typing.Literal:
        if value not in typing.get_args(hint):
            raise ValueError(f"config key {key!r}: {value!r} is not one of {typing.get_args(hint)}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"config key {key!r}: expected a list, got {value!r}")
        args = typing.get_args(hint)
        item = args[0] if args else Any
        return tuple(_coerce(v, item, f"{key}[{i}]") for i, v in enumerate(value))
    if origin is dict or hint is dict:
        if not isinstance(value, dict):
            raise ValueError(f"config key {key!r}: expected a mapping, got {value!r}")
        return dict(value)
    if hint is Any:
        return value
    if hint is bool:
        if isinstance(value, bool):
            return value
        raise ValueError(f"config key {key!r}: expected true or false, got {value!r}")
    if hint is int:
        if isinstance(value, bool):
            raise ValueError(f"config key {key!r}: expected an integer, got {value!r}")
        if isinstance(value, int):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
        if isinstance(value, str) and re.fullmatch(r"[+-]?\d+", value.strip()):
            return int(value)
        raise ValueError(f"config key {key!r}: expected an integer, got {value!r}")
    if hint is float:
        if isinstance(value, bool):
            raise ValueError(f"config key {key!r}: expected a number, got {value!r}")
        if isinstance(value, (int, float)):
            return float(value)
        if isinstance(value, str):  # YAML 1.1 reads "1e-4" (no dot) as a string
            try:
                return float(value)
            except ValueError:
                pass
        raise ValueError(f"config key {key!r}: expected a number, got {value!r}")
    if hint is str:
        if isinstance(value, str):
            return value
        if isinstance(value, (int, float)) and not isinstance(value, bool):  # precision: 32
            return str(value)
        raise ValueError(f"config key {key!r}: expected a string, got {value!r}")
    return value


def _from_dict(cls: type, data: Any, prefix: str) -> Any:
    where = prefix.rstrip(".") or "the top level"
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ValueError(f"config section {where!r} must be a mapping, got {data!r}")
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    kwargs = {}
    for key, value in data.items():
        key = str(key)
        if key not in names:
            close = difflib.get_close_matches(key, names, n=1)
            hint = f" (did you mean '{prefix}{close[0]}'?)" if close else ""
            raise ValueError(
                f"unknown config key {prefix + key!r}{hint}; valid keys in {where}: {', '.join(names)}"
            )
        hint = hints[key]
        if dataclasses.is_dataclass(hint):
            kwargs[key] = _from_dict(hint, value, f"{prefix}{key}.")
        else:
            kwargs[key] = _coerce(value, hint, prefix + key)
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"config section {where!r}: {exc}") from exc


def config_from_dict(data: dict[str, Any]) -> RunConfig:
    """A checked :class:`RunConfig` from a plain dict (YAML tree); unknown keys and bad values raise."""
    config = _from_dict(RunConfig, data, "")
    validate_config(config)
    return config


def config_to_dict(config: RunConfig) -> dict[str, Any]:
    """Plain dict of builtins (tuples as lists), safe for YAML and for ``torch.save``."""

    def plain(x: Any) -> Any:
        if isinstance(x, (list, tuple)):
            return [plain(v) for v in x]
        if isinstance(x, dict):
            return {str(k): plain(v) for k, v in x.items()}
        return x

    return plain(dataclasses.asdict(config))


def config_to_yaml(config: RunConfig) -> str:
    return yaml.safe_dump(config_to_dict(config), sort_keys=False, default_flow_style=False)


def save_config(config: RunConfig, path: str | Path) -> Path:
    """Write ``config`` as YAML atomically (temporary file in the same folder, then rename)."""
    path = Path(path)
    atomic_write_text(path, config_to_yaml(config))
    return path


# --------------------------------------------------------------------------------------------------
# YAML files with includes, and overrides
# --------------------------------------------------------------------------------------------------


def _merge(base: dict, update: dict) -> dict:
    out = dict(base)
    for key, value in update.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict) and key != "options":
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def _read_tree(path: Path, seen: tuple[Path, ...] = ()) -> dict:
    path = path.resolve()
    if path in seen:
        raise ValueError(f"config include cycle: {' -> '.join(str(p) for p in (*seen, path))}")
    tree = read_mapping(path, "config file", allow_empty=True)
    base = tree.pop("base", None)
    if base is None:
        return tree
    bases = [base] if isinstance(base, str) else base
    merged: dict = {}
    for b in bases:
        merged = _merge(merged, _read_tree((path.parent / str(b)), (*seen, path)))
    return _merge(merged, tree)


def read_config_tree(path: str | Path) -> dict[str, Any]:
    """The keys a config file (a path or packaged name) sets, with its ``base:`` includes merged; no
    defaults filled in and nothing checked (what an ablation variant switches, for example)."""
    return _read_tree(resolve_config_path(path))


def parse_overrides(args: list[str]) -> dict[str, Any]:
    """``["--data.root", "X", "--objective.outlier_mask=false"]`` -> ``{"data.root": "X", ...}``.

    Values are read as YAML (``false``, ``10``, ``[0, -1, 1]``); dashes in key names become underscores.
    """
    out: dict[str, Any] = {}
    i = 0
    while i < len(args):
        arg = args[i]
        if not arg.startswith("--") or len(arg) <= 2:
            raise ValueError(f"expected an override '--section.key value', got {arg!r}")
        key = arg[2:]
        if "=" in key:
            key, text = key.split("=", 1)
            i += 1
        else:
            if i + 1 >= len(args):
                raise ValueError(f"override {arg!r} has no value")
            text = args[i + 1]
            i += 2
        if re.fullmatch(r"[+-]?0\d+", text):
            value = text  # "07" is a sequence name, not the number 7
        else:
            try:
                value = yaml.safe_load(text) if text != "" else ""
            except yaml.YAMLError:
                value = text
        out[key.replace("-", "_")] = value
    return out


def apply_overrides(tree: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
    """Set dotted keys in a config tree (a copy); the keys are checked later by :func:`config_from_dict`."""
    tree = _merge({}, tree)
    for dotted, value in overrides.items():
        parts = dotted.split(".")
        node = tree
        for part in parts[:-1]:
            child = node.get(part)
            if child is None:
                child = node[part] = {}
            elif not isinstance(child, dict):
                raise ValueError(f"override {dotted!r}: {part!r} is not a section")
            else:
                child = node[part] = dict(child)
            node = child
        node[parts[-1]] = value
    return tree


PACKAGED_CONFIGS = Path(__file__).resolve().parent / "configs"


def packaged_config_names() -> list[str]:
    """Names of the configs shipped inside the package (``kitti_eigen_zhou``, ...)."""
    return sorted(p.stem for p in PACKAGED_CONFIGS.glob("*.yaml"))


def resolve_config_path(name_or_path: str | Path) -> Path:
    """A local YAML file, or the name of a packaged config (``kitti_eigen_zhou`` or ``kitti_eigen_zhou.yaml``).

    A local file wins over a packaged config of the same name, so a user's copy is never shadowed.
    """
    path = Path(name_or_path)
    if path.is_file():
        return path
    if path.parent == Path("."):
        packaged = PACKAGED_CONFIGS / (path.name if path.suffix in (".yaml", ".yml") else f"{path.name}.yaml")
        if packaged.is_file():
            return packaged
    raise FileNotFoundError(
        f"config {str(name_or_path)!r} is neither a file nor a packaged config; "
        f"packaged configs: {', '.join(packaged_config_names())}"
    )


def load_config(path: str | Path | None = None, overrides: dict[str, Any] | None = None) -> RunConfig:
    """Defaults <- YAML file (with its ``base:`` includes) <- overrides; checked and validated.

    ``path`` is a file or the name of a packaged config (:func:`resolve_config_path`). The run name
    defaults to the file's stem.
    """
    tree: dict[str, Any] = {}
    if path is not None:
        path = resolve_config_path(path)
        tree = _read_tree(path)
        tree.setdefault("name", path.stem)
    if overrides:
        tree = apply_overrides(tree, overrides)
    return config_from_dict(tree)


# --------------------------------------------------------------------------------------------------
# Validation of values that have the right type but are impossible
# --------------------------------------------------------------------------------------------------


def parse_max_time(text: str) -> timedelta | None:
    """``"DD:HH:MM:SS"``, ``"HH:MM:SS"``, ``"MM:SS"`` or plain seconds -> timedelta; empty -> None."""
    text = str(text).strip()
    if not text:
        return None
    try:
        if ":" not in text:
            seconds = float(text)
        else:
            parts = [float(p) for p in text.split(":")]
            if len(parts) > 4:
                raise ValueError
            seconds = 0.0
            for p, unit in zip(reversed(parts), (1, 60, 3600, 86400), strict=False):
                seconds += p * unit
    except ValueError:
        raise ValueError(f"config key 'trainer.max_time': {text!r} is not DD:HH:MM:SS or seconds") from None
    if seconds <= 0:
        raise ValueError(f"config key 'trainer.max_time' must be positive, got {text!r}")
    return timedelta(seconds=seconds)


@dataclass(frozen=True)
class KeepCheckpoints:
    """What ``trainer.keep_checkpoints`` keeps besides ``last.ckpt`` (the newest, always kept)."""

    best: bool = True  # the checkpoint with the lowest validation AbsRel (val/abs_rel)
    every_n_epochs: int = 0  # > 0: the end-of-epoch checkpoint of every N-th epoch
    everything: bool = False  # "all": nothing is removed


def parse_keep_checkpoints(text: str) -> KeepCheckpoints:
    """``"last,best,every=5"`` -> :class:`KeepCheckpoints`; ``last`` is implied (a resume needs it)."""
    key = "config key 'trainer.keep_checkpoints'"
    best, every, everything = False, 0, False
    tokens = [t.strip() for t in str(text).split(",") if t.strip()]
    if not tokens:
        raise ValueError(f"{key}: empty; use e.g. 'last', 'last,best' or 'last,best,every=5'")
    for token in tokens:
        if token == "last":
            continue
        if token == "best":
            best = True
        elif token == "all":
            everything = True
        elif re.fullmatch(r"every=\d+", token) and int(token[6:]) >= 1:
            every = int(token[6:])
        else:
            raise ValueError(
                f"{key}: {token!r} in {text!r} is not one of last, best, all, every=N (N >= 1)"
            )
    return KeepCheckpoints(best=best, every_n_epochs=every, everything=everything)


def _first_non_finite(value: Any, key: str) -> tuple[str, float] | None:
    """The key and value of the first NaN or inf number under ``value`` (a section, a list, a dict of options)."""
    if isinstance(value, float):
        return None if math.isfinite(value) else (key, value)
    if dataclasses.is_dataclass(value):
        items = [(f"{key}.{f.name}" if key else f.name, getattr(value, f.name)) for f in dataclasses.fields(value)]
    elif isinstance(value, dict):
        items = [(f"{key}.{k}", v) for k, v in value.items()]
    elif isinstance(value, (list, tuple)):
        items = [(f"{key}[{i}]", v) for i, v in enumerate(value)]
    else:
        return None
    return next((bad for k, v in items if (bad := _first_non_finite(v, k))), None)


def validate_config(config: RunConfig) -> None:
    """Raise ValueError naming the key and value of the first impossible setting."""
    # NaN passes every "< 0" and ">= 1" check below, and no setting means inf: refused here, once for all keys.
    if bad := _first_non_finite(config, ""):
        raise ValueError(f"config key '{bad[0]}' must be a finite number, got {bad[1]!r}")
    d, m, o, t, lg = config.data, config.model, config.optim, config.trainer, config.log
    if not config.name or "/" in config.name:
        raise ValueError(f"config key 'name' must be a non-empty name without '/', got {config.name!r}")
    offsets = d.offsets
    if offsets.count(0) != 1:
        raise ValueError(
            f"config key 'data.offsets': {list(offsets)} must contain the target frame 0 exactly once"
        )
    if len(set(offsets)) != len(offsets) or len(offsets) < 2:
        raise ValueError(
            f"config key 'data.offsets': {list(offsets)} needs distinct offsets and at least one source"
        )
    levels = 1 << (config.objective.num_scales - 1)
    for key in ("height", "width"):
        v = getattr(d, key)
        if v < 64 or v % 32:
            raise ValueError(
                f"config key 'data.{key}': {v} must be a multiple of 32 (the encoder's stride), >= 64"
            )
        if v % levels:
            raise ValueError(f"config key 'data.{key}': {v} must be divisible by {levels} for the pyramid")
    for key in ("batch_size", "val_batch_size"):
        if getattr(d, key) < 1:
            raise ValueError(f"config key 'data.{key}' must be >= 1, got {getattr(d, key)}")
    workers = d.num_workers
    if (isinstance(workers, str) and workers != "auto") or (isinstance(workers, int) and workers < 0):
        raise ValueError(f"config key 'data.num_workers' must be an integer >= 0 or auto, got {d.num_workers!r}")
    if not isinstance(d.memory_cache, bool) and d.memory_cache != "auto":
        raise ValueError(f"config key 'data.memory_cache' must be true, false or auto, got {d.memory_cache!r}")
    for key in ("jitter_prob", "flip_prob", "crop_prob"):
        if not 0.0 <= getattr(d, key) <= 1.0:
            raise ValueError(f"config key 'data.{key}' must be in [0, 1], got {getattr(d, key)}")
    if not 1.0 <= d.crop_scale <= 4.0:
        raise ValueError(f"config key 'data.crop_scale' must be in [1, 4], got {d.crop_scale}")
    if not d.eval_max_depth > 1e-3:
        raise ValueError(f"config key 'data.eval_max_depth' must be > 0.001, got {d.eval_max_depth}")
    if d.val_max_samples < 0:
        raise ValueError(f"config key 'data.val_max_samples' must be >= 0, got {d.val_max_samples}")
    from dipe.data.registry import check_dataset_name

    check_dataset_name(d.dataset)

    from dipe.models.pose import POSE_MODES  # one definition, beside the network that reads it

    if m.pose_length not in ("network", "depth"):
        raise ValueError(f"config key 'model.pose_length': {m.pose_length!r} is not one of ('network', 'depth')")
    if m.pose_mode not in POSE_MODES:
        raise ValueError(f"config key 'model.pose_mode': {m.pose_mode!r} is not one of {POSE_MODES}")
    if isinstance(m.pose_downsample, bool) or not isinstance(m.pose_downsample, int) or m.pose_downsample < 1:
        raise ValueError(f"config key 'model.pose_downsample' must be an integer >= 1, got {m.pose_downsample!r}")
    if isinstance(m.pose_translation_scale, bool) or not isinstance(m.pose_translation_scale, int | float) or not (
        m.pose_translation_scale > 0 and math.isfinite(m.pose_translation_scale)
    ):
        raise ValueError(
            f"config key 'model.pose_translation_scale' must be a finite number > 0, got {m.pose_translation_scale!r}"
        )
    from dipe.models.weights import is_pretrained_value

    if not is_pretrained_value(m.pretrained):
        raise ValueError(
            f"config key 'model.pretrained': {m.pretrained!r} is neither one of auto, imagenet, if-available, "
            "scratch nor a weight file path (.pth, .pt, or a path with a folder)"
        )
    if d.dataset in ("kitti", "kitti_odom") and str(m.pretrained).strip().lower() in ("if-available", "if_available"):
        raise ValueError(
            f"config key 'model.pretrained': {m.pretrained!r} could silently train {d.dataset} from scratch, "
            "and its published numbers assume ImageNet weights; use 'auto' (local file, torch cache or "
            "download) or ask for 'scratch' explicitly"
        )
    for key in ("num_layers", "pose_num_layers"):
        if getattr(m, key) not in (18, 34, 50, 101, 152):
            raise ValueError(
                f"config key 'model.{key}': {getattr(m, key)} is not a ResNet depth (18, 34, 50, ...)"
            )

    if not o.lr > 0:
        raise ValueError(f"config key 'optim.lr' must be positive, got {o.lr}")
    if isinstance(o.warmup_steps, bool) or not isinstance(o.warmup_steps, int) or o.warmup_steps < 0:
        raise ValueError(f"config key 'optim.warmup_steps' must be an integer >= 0, got {o.warmup_steps!r}")
    if not 0 <= o.cooldown_fraction <= 1:  # also refuses NaN
        raise ValueError(f"config key 'optim.cooldown_fraction' must be in [0, 1], got {o.cooldown_fraction}")
    if o.cooldown_fraction and t.max_steps < 1:
        raise ValueError(
            f"config key 'optim.cooldown_fraction': {o.cooldown_fraction} is a fraction of trainer.max_steps, "
            "which is -1 (the run is limited by epochs); set trainer.max_steps"
        )
    if not 0 < o.gamma <= 1:
        raise ValueError(f"config key 'optim.gamma' must be in (0, 1], got {o.gamma}")
    if list(o.milestones) != sorted(set(o.milestones)) or any(x < 1 for x in o.milestones):
        raise ValueError(
            f"config key 'optim.milestones': {list(o.milestones)} must be increasing positive epochs"
        )
    if o.pose_decoder_lr_scale <= 0:
        raise ValueError(f"config key 'optim.pose_decoder_lr_scale' must be > 0, got {o.pose_decoder_lr_scale}")
    if o.weight_decay < 0:
        raise ValueError(f"config key 'optim.weight_decay' must be >= 0, got {o.weight_decay}")

    if t.precision not in PRECISIONS:
        raise ValueError(f"config key 'trainer.precision': {t.precision!r} is not one of {PRECISIONS}")
    if t.compile not in COMPILE_MODES:
        raise ValueError(f"config key 'trainer.compile': {t.compile!r} is not one of {COMPILE_MODES}")
    if t.accelerator not in ACCELERATORS:
        raise ValueError(f"config key 'trainer.accelerator': {t.accelerator!r} is not one of {ACCELERATORS}")
    # '16-mixed' on a CPU machine is checked where training starts (dipe.training.run), not here:
    # a GPU-trained checkpoint's config is read by inference, evaluation and export on any machine.
    if t.matmul_precision not in MATMUL_PRECISIONS:
        raise ValueError(
            f"config key 'trainer.matmul_precision': {t.matmul_precision!r} is not one of {MATMUL_PRECISIONS}"
        )
    parse_keep_checkpoints(t.keep_checkpoints)
    for key in ("finite_check_every_n_steps", "progress_every_n_steps"):
        if getattr(t, key) < 1:
            raise ValueError(f"config key 'trainer.{key}' must be >= 1, got {getattr(t, key)}")
    if t.max_epochs < 1 and t.max_steps < 1:
        raise ValueError(
            f"config keys 'trainer.max_epochs'/'max_steps': {t.max_epochs}/{t.max_steps} never train"
        )
    if t.max_steps < -1 or t.max_steps == 0:
        raise ValueError(
            f"config key 'trainer.max_steps' must be -1 (no limit) or positive, got {t.max_steps}"
        )
    parse_max_time(t.max_time)
    if (
        isinstance(t.devices, str)
        and t.devices != "auto"
        and not re.fullmatch(r"-?\d+|(\d+,)*\d+,?", t.devices)
    ):
        raise ValueError(
            f"config key 'trainer.devices': {t.devices!r} is not 'auto', a count or a list like '0,1'"
        )
    if isinstance(t.devices, int) and (t.devices == 0 or t.devices < -1):
        raise ValueError(f"config key 'trainer.devices' must be -1, 'auto' or >= 1, got {t.devices}")
    if t.strategy not in ("auto", "ddp", "ddp_spawn", "ddp_find_unused_parameters_true", "single_device"):
        raise ValueError(
            f"config key 'trainer.strategy': {t.strategy!r} is not auto, ddp, ddp_spawn or single_device"
        )
    if t.num_nodes < 1:
        raise ValueError(f"config key 'trainer.num_nodes' must be >= 1, got {t.num_nodes}")
    if t.checkpoint_every_n_steps < 0:
        raise ValueError(
            f"config key 'trainer.checkpoint_every_n_steps' must be >= 0, got {t.checkpoint_every_n_steps}"
        )
    if not isinstance(t.channels_last, bool) and t.channels_last != "auto":
        raise ValueError(f"config key 'trainer.channels_last' must be true, false or auto, got {t.channels_last!r}")
    if t.coarse_conv not in COARSE_CONV_CHOICES:
        raise ValueError(
            f"config key 'trainer.coarse_conv' must be one of {', '.join(COARSE_CONV_CHOICES)}, got {t.coarse_conv!r}"
        )
    if t.cpu_threads < 0:
        raise ValueError(f"config key 'trainer.cpu_threads' must be >= 0 (0: every usable core), got {t.cpu_threads}")
    if t.auto_mask_warmup_steps < 0:
        raise ValueError(
            f"config key 'trainer.auto_mask_warmup_steps' must be >= 0, got {t.auto_mask_warmup_steps}"
        )
    if t.outlier_warmup_steps < 0:
        raise ValueError(f"config key 'trainer.outlier_warmup_steps' must be >= 0, got {t.outlier_warmup_steps}")
    if t.val_every_n_epochs < 1:
        raise ValueError(f"config key 'trainer.val_every_n_epochs' must be >= 1, got {t.val_every_n_epochs}")
    if lg.every_n_steps < 1:
        raise ValueError(f"config key 'log.every_n_steps' must be >= 1, got {lg.every_n_steps}")
    if lg.images_every_n_steps < 0 or lg.num_images < 0 or lg.histogram_samples < 0:
        raise ValueError(
            "config keys 'log.images_every_n_steps', 'log.num_images', 'log.histogram_samples' must be >= 0"
        )
    if lg.histogram_bins < 2 or not lg.histogram_max_error > 0:
        raise ValueError(
            f"config keys 'log.histogram_bins'/'histogram_max_error': need >= 2 bins and a positive range, "
            f"got {lg.histogram_bins}/{lg.histogram_max_error}"
        )
