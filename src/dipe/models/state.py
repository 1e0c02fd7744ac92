"""State dicts of the networks: how one differs from what a network expects, and loading one with an
error that names the file. Below every network module and every loader (it imports nothing from dipe),
so the networks, the checkpoint readers and the model folders share it without importing each other."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import torch
from torch import Tensor, nn

__all__ = ["COMPILE_PART", "StateMismatch", "compare_state_dicts", "compile_free_name", "load_state_into",
           "strip_compile_prefix"]

COMPILE_PART = "_orig_mod."  # torch.compile wraps a module; its state dict keys gain this component


def compile_free_name(key: str) -> str:
    """``key`` without any ``_orig_mod.`` component (the name the weight has in the uncompiled network)."""
    return key.replace(COMPILE_PART, "")


def strip_compile_prefix(state: Mapping[str, Tensor]) -> dict[str, Tensor]:
    """Remove every ``_orig_mod.`` component from the keys (state dicts of ``torch.compile``'d modules)."""
    return {compile_free_name(k): v for k, v in state.items()}


@dataclass(frozen=True)
class StateMismatch:
    """How a state dict differs from what a network expects (keys sorted, shapes in the network's order)."""

    missing: list[str]  # the network has them, the state dict does not
    unexpected: list[str]  # the state dict has them, the network does not
    wrong_shape: list[str]  # both have them, with different shapes
    shapes: dict[str, tuple[tuple[int, ...], tuple[int, ...]]]  # wrong_shape key -> (given, expected)

    def __bool__(self) -> bool:
        return bool(self.missing or self.unexpected or self.wrong_shape)

    def describe(self, source: str) -> str:
        """One line naming a few keys of each kind, e.g. ``"2 weights missing from <source> (e.g. a, b)"``."""

        def few(keys: list[str]) -> str:
            return ", ".join(keys[:3])

        parts = []
        if self.missing:
            parts.append(f"{len(self.missing)} weights missing from {source} (e.g. {few(self.missing)})")
        if self.unexpected:
            parts.append(f"{len(self.unexpected)} weights the network has no place for (e.g. {few(self.unexpected)})")
        if self.wrong_shape:
            shown = [f"{k} {self.shapes[k][0]}, expected {self.shapes[k][1]}" for k in self.wrong_shape[:3]]
            parts.append(f"{len(self.wrong_shape)} weights of another shape (e.g. {'; '.join(shown)})")
        return "; ".join(parts)


def compare_state_dicts(expected: Mapping[str, Tensor], given: Mapping[str, Tensor]) -> StateMismatch:
    """Which keys of ``given`` are missing, unexpected or of another shape than in ``expected``; every
    loader of weights (checkpoints, ImageNet weights, ``model.init_from``) words its own error from it."""
    shapes = {
        k: (tuple(given[k].shape), tuple(v.shape))
        for k, v in expected.items()
        if k in given and tuple(given[k].shape) != tuple(v.shape)
    }
    return StateMismatch(
        missing=sorted(set(expected) - set(given)),
        unexpected=sorted(set(given) - set(expected)),
        wrong_shape=list(shapes),
        shapes=shapes,
    )


def load_state_into(net: nn.Module, state: Mapping[str, Tensor], source: str, name: str) -> None:
    """``net.load_state_dict(state)`` (strict) with one error naming ``source`` and the first bad key."""
    expected = net.state_dict()
    mismatch = compare_state_dicts(expected, state)
    missing, unexpected, wrong = mismatch.missing, mismatch.unexpected, mismatch.wrong_shape
    if mismatch:
        if wrong:
            k = wrong[0]
            detail = f"{k} has shape {tuple(state[k].shape)}, expected {tuple(expected[k].shape)}"
        elif missing:
            detail = f"missing {len(missing)} keys, first {missing[0]!r}"
        else:
            detail = f"{len(unexpected)} unexpected keys, first {unexpected[0]!r}"
        raise ValueError(f"{source}: weights of {name} do not fit its config: {detail}")
    for key, tensor in state.items():  # a diverged run's weights would give NaN depth, and a NaN model card
        if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
            raise ValueError(f"{source}: weight {key!r} of {name} holds NaN or inf (saved from a run that diverged?)")
    net.load_state_dict(dict(state))


