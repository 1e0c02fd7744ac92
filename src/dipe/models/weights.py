"""Finding ImageNet weights for the ResNet encoders, without ever downloading.

The machines this runs on may have no internet, so weights come from a file the user names, the
``DIPE_IMAGENET_WEIGHTS`` environment variable, or torchvision's own hub cache; when none is there the
networks start from scratch and say so once per process (not once per network, which would be noise).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Mapping
from pathlib import Path

import torch
from torch import Tensor

__all__ = ["ENV_VAR", "IMAGENET_FILENAMES", "SUPPORTED_ARCHS", "find_imagenet_file", "load_imagenet_weights"]

logger = logging.getLogger("dipe")

ENV_VAR = "DIPE_IMAGENET_WEIGHTS"

# torchvision's file names for its ImageNet checkpoints (IMAGENET1K_V1 first, then any other version).
IMAGENET_FILENAMES: dict[str, str] = {
    "resnet18": "resnet18-f37072fd.pth",
    "resnet34": "resnet34-b627a593.pth",
    "resnet50": "resnet50-0676ba61.pth",
    "resnet101": "resnet101-63fe2227.pth",
    "resnet152": "resnet152-394f9c45.pth",
}
SUPPORTED_ARCHS = tuple(IMAGENET_FILENAMES)

_AUTO = {"auto", "true", "imagenet"}
_SCRATCH = {"scratch", "none", "false", ""}
_logged: set[str] = set()


def _log_once(message: str) -> None:
    if message not in _logged:
        _logged.add(message)
        logger.info(message)


def _reset_log_once() -> None:
    """Forget what was logged (for tests of the log-once behaviour)."""
    _logged.clear()


def _check_arch(arch: str) -> None:
    if arch not in IMAGENET_FILENAMES:
        raise ValueError(
            f"unknown encoder architecture {arch!r}; expected one of {', '.join(SUPPORTED_ARCHS)}"
        )


def _search_folder(folder: Path, arch: str) -> Path | None:
    preferred = folder / IMAGENET_FILENAMES[arch]
    if preferred.is_file():
        return preferred
    others = sorted(p for p in folder.glob(f"{arch}-*.pth") if p.is_file())
    return others[0] if others else None


def find_imagenet_file(arch: str) -> tuple[Path, str] | None:
    """The file ``"auto"`` would use for ``arch`` and its kind (``"file"``/``"torch-cache"``), or None.

    ``DIPE_IMAGENET_WEIGHTS`` (a file, used for every arch, or a folder searched like the cache) comes
    first because the user set it; a path there that does not exist is an error, not a silent fallback.
    """
    _check_arch(arch)
    env = os.environ.get(ENV_VAR)
    if env:
        path = Path(env).expanduser()
        if path.is_file():
            return path, "file"
        if path.is_dir():
            found = _search_folder(path, arch)
            if found is not None:
                return found, "file"
        else:
            raise FileNotFoundError(f"{ENV_VAR}={env!r}: no such file or folder")
    cache = Path(torch.hub.get_dir()) / "checkpoints"
    if cache.is_dir():
        found = _search_folder(cache, arch)
        if found is not None:
            return found, "torch-cache"
    return None


def _read_state_dict(path: Path) -> dict[str, Tensor]:
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many kinds (pickle, zip, EOF): all mean "not a weight file"
        raise ValueError(f"cannot read ImageNet weights from {path}: {type(exc).__name__}: {exc}") from exc
    if isinstance(obj, Mapping) and "state_dict" in obj and isinstance(obj["state_dict"], Mapping):
        obj = obj["state_dict"]
    if not isinstance(obj, Mapping) or not obj or not all(isinstance(v, Tensor) for v in obj.values()):
        raise ValueError(f"{path} is not a state dict of tensors (got {type(obj).__name__})")
    return {str(k): v for k, v in obj.items()}


def load_imagenet_weights(arch: str, pretrained: bool | str | os.PathLike | None) -> tuple[dict | None, str]:
    """Resolve ``pretrained`` to ``(state_dict or None, source)``; never downloads.

    Args:
        arch: ``"resnet18"``, ``"resnet50"``, ... (torchvision names).
        pretrained: a path -> that file (``FileNotFoundError`` naming it when absent); ``"auto"``/``True``
            -> ``DIPE_IMAGENET_WEIGHTS``, then the torch hub cache (``torch.hub.get_dir()/checkpoints``),
            else scratch; ``None``/``False``/``"scratch"`` -> scratch.

    Returns:
        The torchvision-layout state dict (``fc.*`` included, as saved) and ``"file:<path>"``,
        ``"torch-cache:<path>"`` or ``"scratch"``.
    """
    _check_arch(arch)
    if pretrained is None or pretrained is False:
        _log_once(f"ImageNet weights for {arch}: not requested, training from scratch")
        return None, "scratch"
    if isinstance(pretrained, str) and pretrained.strip().lower() in _SCRATCH:
        _log_once(f"ImageNet weights for {arch}: not requested, training from scratch")
        return None, "scratch"
    if pretrained is True or (isinstance(pretrained, str) and pretrained.strip().lower() in _AUTO):
        found = find_imagenet_file(arch)
        if found is None:
            _log_once(f"ImageNet weights for {arch}: none found, training from scratch")
            return None, "scratch"
        path, kind = found
    elif isinstance(pretrained, (str, os.PathLike)):
        path, kind = Path(pretrained).expanduser(), "file"
        if not path.is_file():
            raise FileNotFoundError(f"ImageNet weights file not found: {path}")
    else:
        raise ValueError(f"pretrained must be a path, 'auto', True, False or None, got {pretrained!r}")
    state = _read_state_dict(path)
    source = f"{kind}:{path}"
    _log_once(f"ImageNet weights for {arch}: loaded from {source}")
    return state, source
