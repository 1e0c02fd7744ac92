"""Reading a ``dipe train`` checkpoint without running anything that is in it.

A Lightning checkpoint is a pickle; unpickling a file from elsewhere can run any code it names. Every
path that loads a checkpoint for inference, evaluation, export or the run config of a resume reads it
here, with ``torch.load(weights_only=True)``: only tensors and plain containers (dict, list, str,
numbers) come back, and a file that names anything else is refused before it can act. The run config
is stored as plain data (``"dipe_config"``), so nothing needs allow-listing.

Resuming a training run hands the file to Lightning's own loader afterwards (it restores optimiser,
loop and callback state): that is only for files you made. ``dipe train --resume`` still reads the file
here first, so a file that holds code is refused before Lightning sees it.

:func:`load_networks` is the one entry point for "a trained model at this path": a model folder
(:mod:`dipe.models.model_folder`, safetensors) or a training checkpoint.
"""

from __future__ import annotations

import os
import pickle
import re
import warnings
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
from torch import Tensor, nn

from dipe.models.state import StateMismatch, compare_state_dicts, load_state_into, strip_compile_prefix

if TYPE_CHECKING:
    from dipe.config import RunConfig

__all__ = [
    "NETWORK_PREFIXES",
    "StateMismatch",
    "TrainingCheckpoint",
    "compare_state_dicts",
    "load_networks",
    "load_state_into",
    "read_training_checkpoint",
    "safe_torch_load",
    "strip_compile_prefix",
]

NETWORK_PREFIXES = ("depth_net.", "pose_net.")


@dataclass
class TrainingCheckpoint:
    """What inference needs from a training checkpoint: plain data and tensors only.

    Attributes:
        path: the file it was read from.
        config: the run config as a plain dict (the YAML tree), not yet validated.
        depth_state, pose_state: the networks' state dicts, prefixes and ``_orig_mod.`` removed.
        epoch, global_step: where the run was when it was saved (-1 when not recorded).
        dipe_version: the version that wrote it ("" when not recorded).
    """

    path: Path
    config: dict[str, Any]
    depth_state: dict[str, Tensor]
    pose_state: dict[str, Tensor]
    epoch: int = -1
    global_step: int = -1
    dipe_version: str = ""


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _refusal(exc: BaseException) -> str:
    """torch's weights-only error spans many lines; keep the part that says what was refused."""
    text = str(exc)
    m = re.search(r"GLOBAL\s+([\w.]+)", text)
    if m:
        return f"it names {m.group(1)}"
    m = re.search(r"Unsupported operand[^\n]*", text)
    if m:
        return m.group(0).strip().rstrip(".")
    return _first_line(exc)[:200]


# The first bytes of torch's pre-1.6 format: a protocol-2 pickle of its magic number (zip archives start "PK").
_LEGACY_TORCH_HEAD = b"\x80\x02\x8a\nl\xfc\x9cF\xf9 j\xa8P\x19"


def _is_torch_file(path: Path) -> bool:
    """Whether the first bytes are what ``torch.save`` writes: a zip archive's or the legacy pickle's."""
    with open(path, "rb") as f:
        head = f.read(len(_LEGACY_TORCH_HEAD))
    return head.startswith(b"PK\x03\x04") or head == _LEGACY_TORCH_HEAD


def _first_sentence(exc: BaseException) -> str:
    return _first_line(exc).split(". ")[0][:200]


def safe_torch_load(path: Path, what: str) -> Any:
    """``torch.load(weights_only=True)`` with one-line errors naming the file."""
    if not path.is_file():
        raise FileNotFoundError(f"{what} not found: {path}")
    if not _is_torch_file(path):  # the unpickler's own words for these ("KeyError: 101") say nothing
        size = path.stat().st_size
        raise ValueError(
            f"{path}: not a readable {what}: not a file torch saved (neither a zip archive nor torch's legacy "
            f"format; {'empty' if size == 0 else f'{size} bytes'})"
        )
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Detected pickle protocol")  # plain pickles: refused anyway
            return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        if not re.search(r"GLOBAL\s+[\w.]+", str(exc)):  # bytes that are no pickle at all: not a payload
            raise ValueError(f"{path}: not a readable {what} ({_refusal(exc)})") from None
        raise ValueError(
            f"{path}: refused: the file holds Python objects other than tensors and plain data, which "
            f"could run code when loaded ({_refusal(exc)}); only load checkpoints you made"
        ) from None
    except Exception as exc:  # noqa: BLE001 - zip, EOF, runtime errors: all mean "not readable"
        damaged = " (truncated or damaged?)" if not zipfile.is_zipfile(path) or "zip archive" in str(exc) else ""
        raise ValueError(f"{path}: not a readable {what}{damaged}: {_first_sentence(exc)}") from None


def read_training_checkpoint(path: str | os.PathLike) -> TrainingCheckpoint:
    """Read a ``dipe train`` checkpoint safely (see the module docstring); errors are one line naming it."""
    path = Path(path)
    ckpt = safe_torch_load(path, "checkpoint")
    if not isinstance(ckpt, Mapping) or "dipe_config" not in ckpt or "state_dict" not in ckpt:
        raise ValueError(f"{path}: not a dipe training checkpoint (no 'dipe_config'/'state_dict')")
    config = ckpt["dipe_config"]
    if not isinstance(config, Mapping):
        raise ValueError(f"{path}: its 'dipe_config' is not a mapping of config keys")
    state = ckpt["state_dict"]
    if not isinstance(state, Mapping) or not all(isinstance(v, Tensor) for v in state.values()):
        raise ValueError(f"{path}: its 'state_dict' is not a mapping of tensors")
    state = strip_compile_prefix(state)
    parts = []
    for prefix in NETWORK_PREFIXES:
        part = {k[len(prefix) :]: v for k, v in state.items() if k.startswith(prefix)}
        if not part:
            raise ValueError(f"{path}: no weights for {prefix.rstrip('.')} in the checkpoint")
        parts.append(part)
    return TrainingCheckpoint(
        path=path,
        config=dict(config),
        depth_state=parts[0],
        pose_state=parts[1],
        epoch=int(ckpt.get("epoch", -1)),
        global_step=int(ckpt.get("global_step", -1)),
        dipe_version=str(ckpt.get("dipe_version", "")),
    )


def load_networks(path: str | os.PathLike) -> tuple[RunConfig, nn.Module, nn.Module]:
    """A trained model -> ``(config, depth_net, pose_net)`` on the CPU in eval mode, nothing unpickled.

    ``path`` is a model folder (``model.safetensors`` + ``config.yaml``) or a ``dipe train`` checkpoint.
    """
    from dipe.config import config_from_dict
    from dipe.models.factory import build_networks

    path = Path(path)
    if path.is_dir():
        from dipe.models.model_folder import load_model_folder

        return load_model_folder(path)
    ckpt = read_training_checkpoint(path)
    try:
        config = config_from_dict(ckpt.config)
    except ValueError as exc:
        raise ValueError(f"{path}: its config is not valid for this dipe version: {exc}") from None
    depth_net, pose_net = build_networks(config, pretrained="scratch")
    load_state_into(depth_net, ckpt.depth_state, str(path), "depth_net")
    load_state_into(pose_net, ckpt.pose_state, str(path), "pose_net")
    return config, depth_net.eval(), pose_net.eval()
