"""The runs of an ablation: each (variant, seed) run's config, its settings fingerprint, and whether an
earlier run in its folder can be reused (same settings) or must be redone (other settings)."""

from __future__ import annotations

import hashlib
import json
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from dipe.apps.pipeline.checks import check_budget
from dipe.apps.pipeline.data import prepare_data
from dipe.apps.pipeline.presets import Variant, demo_config, time_cap
from dipe.apps.pipeline.train import settings_fingerprint
from dipe.atomic import make_folder
from dipe.evaluation.report import write_json

if TYPE_CHECKING:
    from dipe.config import RunConfig

__all__ = ["SETTINGS_FILE", "data_root_of", "reuse_or_reset", "run_fingerprint", "run_settings"]

SETTINGS_FILE = "settings.json"
Printer = Callable[[str], None]


def run_settings(options: Any, data_root: Path, device: str, variant: Variant, seed: int, run_dir: Path) -> Any:
    """The checked config of one (variant, seed) run: the demo preset (or ``--config``), the variant's
    objective switches, the seed, exactly ``steps`` steps with ``minutes`` as the bound, ``init``."""
    from dipe.config import load_config

    fixed: dict[str, Any] = {
        "trainer.max_steps": options.steps,
        "trainer.max_epochs": 1_000_000,  # the steps decide, not the epochs
        "trainer.seed": seed,
        **({"model.init_from": str(options.init)} if options.init is not None else {}),
    }
    name = f"ablate_{variant.name}"
    if options.config is None:
        # The demo's recipe pools the pose network's frames (demo.yaml); the study keeps the paper's full-resolution
        # pose input, as docs/results.md measured it. A --model.pose_downsample override still wins.
        study = {"model.pose_downsample": 1}
        return demo_config(
            data_root,
            run_dir,
            check_budget(options.minutes),
            device,
            seed,
            options.steps,
            options.progress,
            {**study, **options.overrides, **fixed, **variant.overrides()},
            name=name,
            preset=options.preset,
        )
    overrides = {
        "name": name,
        "out": str(run_dir),
        "data.root": str(data_root),
        "trainer.max_time": time_cap(check_budget(options.minutes)),
        "trainer.accelerator": device,
        "trainer.devices": 1,
        **options.overrides,
        **fixed,
        **variant.overrides(),
    }
    config = load_config(options.config, overrides)
    if config.data.dataset != "synth":
        raise ValueError(
            f"{options.config}: data.dataset is {config.data.dataset!r}; dipe ablate evaluates on the synthetic "
            "benchmark's test sequences, so the config must use dataset 'synth'"
        )
    return config


def data_root_of(options: Any, printer: Printer) -> Path:
    """The benchmark of the ablation: ``--data``, else the config's ``data.root``, else ``OUT/data`` generated."""
    from dipe.synth import SynthConfig

    synth = options.synth if options.synth is not None else SynthConfig.preset(options.preset)
    if options.data is not None:
        root, _ = prepare_data(options.data, synth, True, options.progress, printer)
        return root
    if options.config is not None:
        from dipe.config import load_config

        root = Path(load_config(options.config).data.root)
        if (root / "dataset.json").is_file():
            printer(f"data: the config's dataset {root}")
            return root
    root, _ = prepare_data(options.out / "data", synth, False, options.progress, printer)
    return root


def run_fingerprint(config: RunConfig, data_root: Path, options: Any) -> str:
    """The run's settings: its config, the data's description, the init file's identity, the evaluation."""
    parts = [settings_fingerprint(config), (data_root / "dataset.json").read_text(), str(options.eval_max_images)]
    if options.init is not None:
        st = options.init.stat()
        parts.append(f"{options.init.resolve()}:{st.st_size}:{st.st_mtime_ns}")
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:16]


def reuse_or_reset(run_root: Path, fingerprint: str, printer: Printer) -> dict[str, Any] | None:
    """The run's earlier record if it was made with these settings; a run of other settings is removed."""
    settings = run_root / SETTINGS_FILE
    if settings.is_file():
        try:
            saved = json.loads(settings.read_text()).get("fingerprint")
        except (OSError, json.JSONDecodeError):
            saved = None
        if saved != fingerprint:
            printer(f"    {run_root} holds a run of other settings; redoing it")
            shutil.rmtree(run_root)
    elif run_root.exists():
        shutil.rmtree(run_root)  # no settings file: not a run this command can vouch for
    make_folder(run_root)
    write_json(settings, {"fingerprint": fingerprint})
    result = run_root / "result.json"
    if result.is_file():
        try:
            data = json.loads(result.read_text())
            if data.get("fingerprint") == fingerprint:
                return data
        except (OSError, json.JSONDecodeError):
            pass
    return None
