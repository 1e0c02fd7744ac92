"""The early checks of ``dipe demo`` and ``dipe ablate``: each bad value is one error naming it,
before anything is imported, generated or trained."""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path

__all__ = [
    "MAX_SEED",
    "check_budget",
    "check_cap",
    "check_data_folder",
    "check_max_images",
    "check_seed",
    "check_steps",
    "check_writable_folder",
    "parse_seeds",
]


def check_budget(minutes: float) -> float:
    """Minutes -> seconds; zero, negative or non-finite budgets are an error naming the value."""
    try:
        value = float(minutes)
    except (TypeError, ValueError):
        raise ValueError(f"--minutes must be a number of minutes, got {minutes!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"--minutes must be a positive number of minutes, got {minutes!r}")
    return value * 60.0


def check_cap(minutes: float | None) -> float | None:
    """An optional time cap: None -> None (no cap), else :func:`check_budget` (minutes -> seconds)."""
    return None if minutes is None else check_budget(minutes)


def check_steps(steps: int | str) -> int:
    """A positive whole number of optimiser steps (``"300"`` from a command line too)."""
    value = steps
    if isinstance(steps, str):
        try:
            value = int(steps.strip(), 10)
        except ValueError:
            value = None
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"--steps must be a positive number of optimiser steps, got {steps!r}")
    return value


def check_max_images(n: int) -> int:
    """``--eval-max-images``: 0 (every test frame) or a positive count; a negative count is an error, not "all"."""
    if isinstance(n, bool) or not isinstance(n, int) or n < 0:
        raise ValueError(f"--eval-max-images must be 0 (every test frame) or a positive count, got {n!r}")
    return n


MAX_SEED = 2**32 - 1  # numpy's generators take seeds in [0, 2^32 - 1]


def check_seed(seed: int, option: str = "--seed") -> int:
    """A training seed numpy and torch both accept; said before any data is generated, not by numpy after."""
    if not 0 <= seed <= MAX_SEED:
        raise ValueError(f"{option}: {seed} is out of range; seeds are integers from 0 to {MAX_SEED}")
    return seed


def check_data_folder(data: Path | None) -> None:
    """An explicit benchmark folder that is a file is refused before the output folder is made."""
    if data is not None and data.exists() and not data.is_dir():
        raise NotADirectoryError(f"--data {data} is not a folder")


def parse_seeds(text: str | Sequence[int]) -> list[int]:
    """``"0,1,2"`` -> ``[0, 1, 2]``; empty, repeated or non-integer seeds are an error."""
    items = [s.strip() for s in text.split(",")] if isinstance(text, str) else list(text)
    if not items or all(s == "" for s in items):
        raise ValueError("--seeds names no seed; write e.g. --seeds 0,1,2")
    seeds: list[int] = []
    for s in items:
        try:
            if isinstance(s, bool) or (isinstance(s, float) and not s.is_integer()):
                raise ValueError
            seed = int(s) if not isinstance(s, str) else int(s, 10)
        except (TypeError, ValueError):
            raise ValueError(f"--seeds: {s!r} is not an integer seed") from None
        seeds.append(check_seed(seed, "--seeds"))
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"--seeds: {','.join(map(str, seeds))} names a seed twice")
    return seeds


def check_writable_folder(path: str | Path, what: str = "output folder") -> Path:
    """Create ``path`` if needed and prove it is writable by creating and removing a file in it."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise NotADirectoryError(f"{what} {path} exists and is not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".dipe-write-test-", dir=path)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise ValueError(f"{what} {path} is not writable: {exc.strerror or exc}") from None
    return path
