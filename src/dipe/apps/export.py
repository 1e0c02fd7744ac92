"""Shipping a trained model: a safetensors model folder, or the depth network (and on request the pose
network) as ONNX or TorchScript.

:func:`export_model_folder` writes the folder of :mod:`dipe.models.model_folder` (``model.safetensors``,
``config.yaml``, ``README.md``), which ``dipe.DepthEstimator.from_pretrained`` and every ``--checkpoint``
option load without unpickling anything.

The exported depth graph takes ``images [B, 3, H, W]`` in [0, 1] at the network's size (dynamic ``B``)
and returns ``depth [B, 1, H, W]`` and ``disparity = 1/depth`` at scale 0: the conversion from the
sigmoid output (``min_depth``/``max_depth`` of the run) is inside, so a consumer needs no dipe code.
The pose graph takes ``frames [B, F, 3, H, W]`` in the order of the run's offsets and returns
``T_target_to_source [B, S, 4, 4]``.

Every export is written into a temporary folder beside ``out`` and checked against PyTorch on random input
(onnxruntime for ONNX, a reload for TorchScript; batch 1 and 2 so the dynamic axis is exercised); the depth
and pose graphs are renamed into place together, once both pass.
:class:`dipe.inference.onnx.OnnxDepthEstimator` runs an exported depth graph with onnxruntime behind the
same ``height``/``width``/``predict_batch`` interface as :class:`dipe.inference.DepthEstimator`.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from dipe.geometry import disp_to_depth

# The runner of an exported graph belongs to the library; re-exported so `dipe.apps.export.OnnxDepthEstimator` works.
from dipe.inference.onnx import CHECK_RTOL, OnnxDepthEstimator, onnx_session, relative_error

__all__ = [
    "FORMATS",
    "DepthGraph",
    "ExportResult",
    "OnnxDepthEstimator",
    "PoseGraph",
    "export_depth",
    "export_model_folder",
]

FORMATS = ("onnx", "torchscript")
OPSET = 17


class DepthGraph(nn.Module):
    """``images [B, 3, H, W]`` in [0, 1] -> ``(depth, disparity)`` ``[B, 1, H, W]`` at scale 0."""

    def __init__(self, depth_net: nn.Module, min_depth: float, max_depth: float) -> None:
        super().__init__()
        self.depth_net = depth_net
        self.min_depth = float(min_depth)
        self.max_depth = float(max_depth)

    def forward(self, images: Tensor) -> tuple[Tensor, Tensor]:
        disp, depth = disp_to_depth(self.depth_net(images)[0], self.min_depth, self.max_depth)
        return depth, disp


class PoseGraph(nn.Module):
    """``frames [B, F, 3, H, W]`` in the order of ``offsets`` -> ``T_target_to_source [B, S, 4, 4]``."""

    def __init__(self, pose_net: nn.Module, offsets: tuple[int, ...]) -> None:
        super().__init__()
        self.pose_net = pose_net
        self.offsets = tuple(int(o) for o in offsets)

    def forward(self, frames: Tensor) -> Tensor:
        return self.pose_net(frames, self.offsets).T_target_to_source


@dataclass
class ExportResult:
    """Written files and the worst relative difference to PyTorch seen in the check."""

    depth: Path
    depth_error: float
    pose: Path | None = None
    pose_error: float | None = None


def _parts(
    source: Any, pose_source: Any | None, pose: bool, overrides: dict[str, Any] | None = None
) -> tuple[Any, Any | None]:
    """A checkpoint path or estimators -> ``(DepthEstimator, PoseEstimator | None)`` on the CPU."""
    from dipe.inference import DepthEstimator, PoseEstimator, load_checkpoint

    if overrides and not isinstance(source, (str, os.PathLike)):
        raise ValueError("config overrides need a checkpoint path (an estimator has its size already)")
    if isinstance(source, (str, os.PathLike)):
        config, depth_net, pose_net = load_checkpoint(source, overrides)  # read once for both networks
        depth = DepthEstimator(depth_net, config, device="cpu")
        if pose and pose_source is None:
            pose_source = PoseEstimator(pose_net, config, device="cpu")
    else:
        depth = source
    if pose and pose_source is None:
        raise ValueError("exporting the pose network needs a checkpoint path or a PoseEstimator")
    for name, obj, attrs in (
        ("depth model", depth, ("depth_net", "height", "width", "min_depth", "max_depth")),
        ("pose model", pose_source if pose else None, ("pose_net", "height", "width", "offsets")),
    ):
        if obj is not None and not all(hasattr(obj, a) for a in attrs):
            raise ValueError(f"{name} must be a checkpoint path or an estimator with {', '.join(attrs)}")
    return depth, pose_source if pose else None


def _export_one(
    graph: nn.Module,
    example: Tensor,
    fmt: str,
    out: Path,
    input_name: str,
    output_names: list[str],
    meta: dict[str, Any],
) -> float:
    """Write ``graph`` traced at ``example`` to ``out`` and return its error against PyTorch; a graph off by more
    than the tolerance raises. ``out`` is in :func:`export_depth`'s staging folder, which makes it atomic."""
    graph = graph.eval()
    for p in graph.parameters():
        p.requires_grad_(False)
    checks = [torch.rand(1, *example.shape[1:]), torch.rand(2, *example.shape[1:])]
    with torch.no_grad():
        expected = [graph(x) for x in checks]
    expected = [[t.numpy() for t in (e if isinstance(e, tuple) else (e,))] for e in expected]

    def write(tmp: Path) -> None:
        nonlocal error
        with warnings.catch_warnings(), torch.no_grad():
            warnings.simplefilter("ignore")  # tracer warnings about the networks' own shape checks
            if fmt == "onnx":
                torch.onnx.export(
                    graph,
                    (example,),
                    str(tmp),
                    dynamo=False,
                    opset_version=OPSET,
                    input_names=[input_name],
                    output_names=output_names,
                    dynamic_axes={n: {0: "batch"} for n in [input_name, *output_names]},
                )
                _add_onnx_metadata(tmp, meta)
                got = _run_onnx(tmp, input_name, checks)
            else:
                traced = torch.jit.trace(graph, (example,), check_trace=False)
                torch.jit.save(traced, str(tmp), _extra_files={"dipe.json": json.dumps(meta)})
                loaded = torch.jit.load(str(tmp))
                got = []
                for x in checks:
                    y = loaded(x)
                    got.append([t.numpy() for t in (y if isinstance(y, tuple) else (y,))])
        error = max(
            relative_error(g, e)
            for gs, es in zip(got, expected, strict=True)
            for g, e in zip(gs, es, strict=True)
        )
        if not error <= CHECK_RTOL:
            raise RuntimeError(
                f"exported {fmt} graph differs from PyTorch by {error:.2e} (relative), above {CHECK_RTOL}"
            )

    error = float("nan")
    write(out)
    return error


def _add_onnx_metadata(path: Path, meta: dict[str, Any]) -> None:
    try:
        import onnx
    except ImportError:
        return  # metadata is a convenience; onnxruntime runs the graph without it
    model = onnx.load(str(path))
    for key, value in meta.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = f"dipe.{key}", str(value)
    onnx.save(model, str(path))


def _run_onnx(path: Path, input_name: str, inputs: list[Tensor]) -> list[list[np.ndarray]]:
    session = onnx_session(path)
    return [session.run(None, {input_name: x.numpy()}) for x in inputs]


def export_depth(
    checkpoint_or_estimator: str | os.PathLike | Any,
    fmt: str = "onnx",
    out: str | os.PathLike = "depth.onnx",
    pose: bool = False,
    pose_estimator: Any | None = None,
    overrides: dict[str, Any] | None = None,
) -> ExportResult:
    """Export the depth network (and with ``pose=True`` the pose network) of a run.

    Args:
        checkpoint_or_estimator: a ``dipe train`` checkpoint, or a ``DepthEstimator``.
        fmt: ``"onnx"`` (opset 17, onnxruntime-checked) or ``"torchscript"`` (traced).
        out: the depth graph's file; the pose graph goes beside it as ``<stem>_pose<suffix>``.
        pose: also export the pose network (needs a checkpoint path or ``pose_estimator``).
        overrides: with a checkpoint path, :data:`dipe.inference.INFERENCE_OVERRIDES` such as
            ``{"data.height": 320, "data.width": 1024}`` to export the graphs at another input size.

    Returns:
        :class:`ExportResult` with the paths and the checked relative errors.
    """
    if fmt == "safetensors":
        raise ValueError("a safetensors model is a folder: use export_model_folder (dipe export --format safetensors)")
    if fmt not in FORMATS:
        raise ValueError(f"export format must be one of {FORMATS}, got {fmt!r}")
    out = Path(out)
    if out.is_dir():
        raise ValueError(f"--out must be a file name, got the folder {out}")
    if not out.parent.is_dir():
        raise FileNotFoundError(f"output folder does not exist: {out.parent}")
    depth_model, pose_model = _parts(checkpoint_or_estimator, pose_estimator, pose, overrides)
    pose_out = out.with_name(f"{out.stem}_pose{out.suffix}")
    # Both graphs are written into a staging folder and renamed into place only when both passed their
    # check: a failed pose export must not leave a new depth file beside an old (or no) pose file.
    with tempfile.TemporaryDirectory(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent) as stage:
        staged = Path(stage)
        depth_net = _cpu_copy(depth_model.depth_net)
        H, W = int(depth_model.height), int(depth_model.width)
        meta = _metadata("depth", H, W, min_depth=depth_model.min_depth, max_depth=depth_model.max_depth)
        graph = DepthGraph(depth_net, depth_model.min_depth, depth_model.max_depth)
        error = _export_one(graph, torch.rand(1, 3, H, W), fmt, staged / "depth", "images", ["depth", "disparity"],
                            meta)
        result = ExportResult(depth=out, depth_error=error)
        if pose_model is not None:
            offsets = tuple(pose_model.offsets)
            ph, pw = int(pose_model.height), int(pose_model.width)
            meta = _metadata(
                "pose", ph, pw, offsets=list(offsets), pose_mode=getattr(pose_model, "pose_mode", "pairs")
            )
            graph = PoseGraph(_cpu_copy(pose_model.pose_net), offsets)
            example = torch.rand(1, len(offsets), 3, ph, pw)
            result.pose = pose_out
            result.pose_error = _export_one(graph, example, fmt, staged / "pose", "frames", ["T_target_to_source"],
                                            meta)
            os.replace(staged / "pose", pose_out)
        os.replace(staged / "depth", out)
    return result


def export_model_folder(
    checkpoint: str | os.PathLike,
    out: str | os.PathLike,
    metrics: str | os.PathLike | dict[str, Any] | None = None,
    overwrite: bool = False,
    overrides: dict[str, Any] | None = None,
) -> Path:
    """A training checkpoint (or model folder) -> a model folder at ``out`` (see the module docstring).

    ``metrics``: a ``dipe evaluate`` ``metrics.json`` (or its dict) to put on the model card.
    ``overrides``: :data:`dipe.inference.INFERENCE_OVERRIDES` to record in the folder's config (another
    input size or depth range).
    """
    from dipe.inference import load_checkpoint
    from dipe.mapping_file import read_mapping
    from dipe.models.model_folder import save_model_folder

    if isinstance(metrics, (str, os.PathLike)):
        source = str(metrics)
        metrics = read_mapping(metrics, "metrics file")
        for key, value in metrics.items():  # a card is what others quote: no NaN figure on it
            if isinstance(value, float) and not math.isfinite(value):
                raise ValueError(f"{source}: metric {key!r} is {value}, not a figure to put on a model card")
    config, depth_net, pose_net = load_checkpoint(checkpoint, overrides)
    notes = ""
    if Path(checkpoint).is_file():
        from dipe.models.checkpoint import read_training_checkpoint

        ckpt = read_training_checkpoint(checkpoint)
        notes = f"Saved at step {ckpt.global_step} (epoch {ckpt.epoch}) by dipe {ckpt.dipe_version}."
    return save_model_folder(
        out, config, depth_net, pose_net, metrics=metrics, source=str(checkpoint), notes=notes, overwrite=overwrite
    )


def _metadata(kind: str, height: int, width: int, **extra: Any) -> dict[str, Any]:
    """What an exported graph records about itself (ONNX metadata, TorchScript extra file)."""
    from dipe import __version__

    return {"kind": kind, "height": height, "width": width, **extra, "dipe_version": __version__}


def _cpu_copy(net: nn.Module) -> nn.Module:
    """The network on the CPU in eval mode, without moving the caller's copy off its device."""
    import copy

    return copy.deepcopy(net).cpu().eval()
