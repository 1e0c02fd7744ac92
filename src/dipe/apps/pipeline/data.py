"""The data stage: the synthetic benchmark, reused when complete, else generated."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from dipe.atomic import make_folder

if TYPE_CHECKING:
    from dipe.synth import SynthConfig

__all__ = ["dataset_size", "prepare_data"]

Printer = Callable[[str], None]


def prepare_data(
    data_dir: Path,
    synth_config: SynthConfig | None = None,
    explicit: bool = False,
    progress: bool = True,
    printer: Printer = print,
) -> tuple[Path, bool]:
    """The benchmark at ``data_dir``: reused when complete, else generated; returns (path, generated).

    A complete dataset with other parameters is reused when the folder was named by the user
    (``explicit``) and regenerated when it is the command's own default folder. Processes that ask for
    the same folder at once (several ``dipe ablate`` runs of a study) take turns under a lock file beside
    it: the first generates, the others then find the dataset complete and reuse it. A complete dataset
    is reused without the lock, so a read-only folder works.
    """
    from filelock import FileLock

    from dipe.synth import SynthConfig

    config = synth_config or SynthConfig.preset("demo")
    data_dir = Path(data_dir)
    if data_dir.exists() and not data_dir.is_dir():
        raise NotADirectoryError(f"data folder {data_dir} exists and is not a folder")
    if _reusable(data_dir, config, explicit):
        printer(f"data: reusing the synthetic benchmark in {data_dir}")
        return data_dir, False
    make_folder(data_dir.parent)
    with FileLock(str(data_dir.parent / f".{data_dir.name}.lock")):
        if _reusable(data_dir, config, explicit):  # another process generated it while this one waited
            printer(f"data: reusing the synthetic benchmark in {data_dir}")
            return data_dir, False
        return _generate(data_dir, config, progress, printer), True


def _reusable(data_dir: Path, config: SynthConfig, explicit: bool) -> bool:
    """A complete dataset (its ``dataset.json`` is written last) that this command may use."""
    meta = data_dir / "dataset.json"
    if not meta.is_file():
        return False
    try:
        params = json.loads(meta.read_text()).get("parameters", {})
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{meta}: not a readable dataset description: {exc}") from None
    return explicit or _same_parameters(params, config)


def _generate(data_dir: Path, config: SynthConfig, progress: bool, printer: Printer) -> Path:
    from dipe.synth import generate

    if (data_dir / "dataset.json").is_file():
        printer(f"data: {data_dir} holds a benchmark with other parameters; regenerating it")
    elif data_dir.is_dir() and any(data_dir.iterdir()):
        printer(f"data: {data_dir} holds an unfinished generation; starting it again")
    else:
        printer(
            f"data: generating the synthetic benchmark ({config.total_frames} frames at "
            f"{config.width}x{config.height}) in {data_dir}"
        )
    generate(data_dir, config, overwrite=data_dir.is_dir() and any(data_dir.iterdir()), progress=progress, workers=0)
    return data_dir


def _same_parameters(params: dict, config: SynthConfig) -> bool:
    """Whether a ``dataset.json``'s parameters are ``config``'s (keys added since, e.g. ``traffic``, at
    their defaults: a dataset written before them is the same benchmark)."""
    from dipe.synth import SynthConfig

    try:
        return SynthConfig.from_dict(params) == config
    except (TypeError, ValueError):
        return False


def dataset_size(data_root: Path) -> tuple[int, int]:
    """(width, height) of the benchmark's frames, from its ``dataset.json``."""
    meta = Path(data_root) / "dataset.json"
    try:
        info = json.loads(meta.read_text())
        return int(info["width"]), int(info["height"])
    except (OSError, json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{meta}: not a readable dataset description: {exc}") from None
