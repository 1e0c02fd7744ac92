"""The run configs of ``dipe demo`` and ``dipe ablate``, read from the packaged YAML presets.

``configs/demo.yaml`` is the demo's training set-up; ``configs/ablation_<name>.yaml`` (and
``monodepth2.yaml``) are the ablation's variants, whose ``objective`` section is the variant and whose
first line ``# variant: ...`` describes it. Nothing here restates what those files say: the code adds
only what a command decides (data folder, network size, time cap, device, seed). The number of steps is
the preset's ``trainer.max_steps`` (the recipe) unless a command is told otherwise.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dipe.apps.pipeline.data import dataset_size

__all__ = [
    "ABLATE_MINUTES",
    "ABLATE_OUT",
    "ABLATE_STEPS",
    "DEFAULT_VARIANTS",
    "DEMO_OUT",
    "DEMO_PRESET",
    "TRAINING_PRESETS",
    "VARIANT_NAMES",
    "Variant",
    "demo_config",
    "load_variant",
    "load_variants",
    "network_size",
    "parse_variants",
    "time_cap",
]

DEMO_PRESET = "demo"
# The commands' defaults live here, beside the presets, because the command line reads them to build its
# help: this module loads no torch, so ``dipe --help`` and every command start without it.
DEMO_OUT = "runs/demo"
ABLATE_OUT = "runs/ablate"
ABLATE_STEPS = 500
ABLATE_MINUTES = 20.0
# ``--preset`` -> the packaged training set-up for that size of synthetic benchmark.
TRAINING_PRESETS = {"tiny": "demo_tiny", "demo": "demo", "full": "demo_full"}
# Variant name -> the packaged config that defines it (its objective section).
VARIANT_FILES = {
    "baseline": "ablation_baseline",
    "outlier": "ablation_outlier",
    "weighted": "ablation_weighted",
    "dipe": "ablation_dipe",
    "monodepth2": "monodepth2",
}
VARIANT_NAMES = tuple(VARIANT_FILES)
DEFAULT_VARIANTS = ("baseline", "outlier", "weighted", "dipe")


def network_size(width: int, height: int) -> tuple[int, int]:
    """The demo trains at half the dataset's resolution (demo preset 320x96 -> 160x64): a step costs about
    a third, so the budget buys three times the updates, which matters more than detail in minutes of
    training. Sizes are multiples of 32 (the encoder's stride) and at least 64 (the decoder's minimum)."""
    return max(64, (width // 2) // 32 * 32), max(64, (height // 2) // 32 * 32)


def time_cap(seconds: float | None) -> str:
    """A time cap in seconds as the value of ``trainer.max_time`` (``""``: no cap)."""
    return "" if seconds is None else f"{float(seconds):.6g}"


def demo_config(
    data_root: Path,
    run_dir: Path,
    train_seconds: float | None,
    device: str,
    seed: int = 0,
    max_steps: int = -1,
    progress: bool = True,
    overrides: dict[str, Any] | None = None,
    name: str = "demo",
    preset: str = "demo",
):
    """The :class:`~dipe.config.RunConfig` of the demo's training: the packaged set-up of ``preset``
    (``configs/demo.yaml``, ``demo_tiny.yaml`` or ``demo_full.yaml``), the network at
    :func:`network_size` of the benchmark, ``train_seconds`` as the time cap ``trainer.max_time`` (None:
    no cap), ``max_steps`` as ``trainer.max_steps`` (-1: the preset's, the recipe); ``overrides`` (dotted
    keys) last."""
    from dipe.config import load_config
    from dipe.training.device import pick_precision

    if preset not in TRAINING_PRESETS:
        raise ValueError(f"--preset: unknown preset {preset!r}; choose from {', '.join(TRAINING_PRESETS)}")
    width, height = network_size(*dataset_size(data_root))
    decided = {
        "name": name,
        "out": str(run_dir),
        "data.root": str(data_root),
        "data.height": height,
        "data.width": width,
        "trainer.max_time": time_cap(train_seconds),
        **({"trainer.max_steps": int(max_steps)} if max_steps > 0 else {}),
        "trainer.accelerator": device,
        # float32 on every CPU: bf16 (native on AMX, 1.26x faster at 160x64) trains like another seed, and the
        # recipe's numbers must not depend on the machine; --trainer.precision bf16-mixed asks for it.
        "trainer.precision": "32" if device == "cpu" else pick_precision(device),
        "trainer.seed": int(seed),
        "trainer.progress_bar": bool(progress),
    }
    return load_config(TRAINING_PRESETS[preset], {**decided, **(overrides or {})})


@dataclass(frozen=True)
class Variant:
    """One row of Table II: a name, what it is, and the objective switches that make it (the
    ``objective`` keys its packaged config sets, with its includes)."""

    name: str
    description: str
    objective: dict[str, Any]
    source: Path

    def overrides(self) -> dict[str, Any]:
        """The variant as dotted config overrides (``{"objective.outlier_mask": False, ...}``)."""
        return {f"objective.{k}": v for k, v in self.objective.items()}


def _description(path: Path) -> str:
    for line in path.read_text().splitlines():
        if line.startswith("# variant:"):
            return line.split(":", 1)[1].strip()
    raise ValueError(f"{path}: an ablation config starts with '# variant: <what it is>'")


def load_variant(name: str) -> Variant:
    """The variant ``name`` as its packaged config defines it."""
    from dipe.config import ObjectiveConfig, read_config_tree, resolve_config_path

    if name not in VARIANT_FILES:
        raise ValueError(f"--variants: unknown variant {name!r}; choose from {', '.join(VARIANT_NAMES)}")
    path = resolve_config_path(VARIANT_FILES[name])
    objective = dict(read_config_tree(path).get("objective") or {})
    try:
        ObjectiveConfig(**objective)
    except TypeError as exc:
        raise ValueError(f"{path}: objective section: {exc}") from None
    return Variant(name, _description(path), objective, path)


def load_variants(names: Sequence[str] = VARIANT_NAMES) -> dict[str, Variant]:
    """Name -> :class:`Variant`, read from the packaged configs now (so an edited YAML is what runs)."""
    return {n: load_variant(n) for n in names}


def parse_variants(text: str | Sequence[str]) -> list[str]:
    """``"baseline,dipe"`` -> ``["baseline", "dipe"]``; unknown or repeated names are an error."""
    names = [n.strip() for n in (text.split(",") if isinstance(text, str) else text) if n.strip()]
    if not names:
        raise ValueError("--variants names no variant; choose from " + ", ".join(VARIANT_NAMES))
    for n in names:
        if n not in VARIANT_FILES:
            raise ValueError(f"--variants: unknown variant {n!r}; choose from {', '.join(VARIANT_NAMES)}")
    if len(set(names)) != len(names):
        raise ValueError(f"--variants: {','.join(names)} names a variant twice")
    return names
