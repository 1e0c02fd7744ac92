"""Split files: plain lists of frames, one ``folder frame [side]`` per line.

The project does not ship KITTI's split lists (they belong to their publishers). :func:`fetch_splits`
downloads them from the public DiPE release and checks each file against a SHA-256 recorded here, and
any local folder with the same layout works just as well (``splits_dir``).
"""

from __future__ import annotations

import hashlib
import os
import urllib.error
import urllib.request
from dataclasses import dataclass
from pathlib import Path

from dipe.atomic import atomic_write_bytes

__all__ = [
    "SPLIT_FILES",
    "SPLIT_NAMES",
    "SPLITS_URL",
    "SplitEntry",
    "SplitsUnavailableError",
    "default_splits_dir",
    "fetch_splits",
    "how_to_get_splits",
    "read_split",
    "resolve_split",
    "sha256_of",
    "write_split",
]

# Where the DiPE release publishes its split lists (the same files as Monodepth2's, renamed folders).
SPLITS_URL = "https://raw.githubusercontent.com/HalleyJiang/DiPE/master/splits"
SPLITS_PAGE = "https://github.com/HalleyJiang/DiPE/tree/master/splits"

# Relative path -> (SHA-256, number of lines): lets a download be verified byte for byte.
SPLIT_FILES: dict[str, tuple[str, int]] = {
    "kitti_benchmark/test_files.txt": (
        "2ab1756f6d85984fab00ca7f3dd6acbc275a4ad9df0f44864e29bb9f00095af5",
        500,
    ),
    "kitti_eigen/test_files.txt": ("e226d4ca16e0e6e9695435014347dcf973588531330536fd8a68d298ef091a6b", 697),
    "kitti_eigen_zhou/train_files.txt": (
        "00173a231642151c4693274e701ddd4cae7916520a757c7a94eae8e1173f7b0c",
        39810,
    ),
    "kitti_eigen_zhou/val_files.txt": (
        "7e124b4d7f2aafdd2bc0e7a9f7e77c3ab9bd692c5e53521f199256e0d7a96b68",
        432,
    ),
    "kitti_eigen_zhou/val_files_full.txt": (
        "64a868b8d2c66c3979a2d74c22ea2e9146850d5b9f5786ed8e5f92201ba1ad04",
        4424,
    ),
    "kitti_odom/test_files_all3_09.txt": (
        "23ac0fcd11557850f3395d7bea9e29597a7bdca039de0bba1383cd94f358a481",
        1589,
    ),
    "kitti_odom/test_files_all3_10.txt": (
        "90f771c31191ea9f8b0366589d1b74ed6103eea7524f029754192db2a98d9868",
        1199,
    ),
    "kitti_odom/test_files_all5_09.txt": (
        "9baeb7eaf5e249250d395b887976567c9ed10949577d88b152418d4bcb993ff8",
        1587,
    ),
    "kitti_odom/test_files_all5_10.txt": (
        "068b7751df111db7101fdedbca32076f9a6ae584e2b9561b702f97e9e49262c8",
        1197,
    ),
    "kitti_odom/test_files_pairs_09.txt": (
        "8b999b6f974041663ba2f8aa6456ea338089a272119b7edd702f352278f43d26",
        1590,
    ),
    "kitti_odom/test_files_pairs_10.txt": (
        "f39c47e0c21f65d4503476375f2a786def34f54bd5d1cabf28c7e68f002986a1",
        1200,
    ),
    "kitti_odom/train_files.txt": ("ced6c5fd1b0b76e2a28d68e046421c1f0df08de8fb713ca305684d263af6d0e2", 36671),
    "kitti_odom/val_files.txt": ("9cf46e1b873d6f9883015b1f77fcace51db424a1f0a765324957f46399b6db99", 4075),
}

# Short names accepted wherever a split is asked for.
SPLIT_NAMES: dict[str, str] = {
    "eigen": "kitti_eigen/test_files.txt",
    "eigen_test": "kitti_eigen/test_files.txt",
    "eigen_zhou": "kitti_eigen_zhou/train_files.txt",
    "eigen_zhou_train": "kitti_eigen_zhou/train_files.txt",
    "eigen_zhou_val": "kitti_eigen_zhou/val_files.txt",
    "eigen_zhou_val_full": "kitti_eigen_zhou/val_files_full.txt",
    "benchmark": "kitti_benchmark/test_files.txt",
    "odom_train": "kitti_odom/train_files.txt",
    "odom_val": "kitti_odom/val_files.txt",
}


@dataclass(frozen=True)
class SplitEntry:
    """One line of a split file: ``folder`` (a drive folder or a sequence number), frame index, side."""

    folder: str
    frame: int
    side: str | None = None


class SplitsUnavailableError(FileNotFoundError):
    """The split lists are neither on disk nor downloadable; the message says how to get them."""


def default_splits_dir() -> Path:
    """``$DIPE_SPLITS_DIR`` or ``~/.cache/dipe/splits`` (where ``dipe kitti splits`` puts them)."""
    env = os.environ.get("DIPE_SPLITS_DIR")
    return Path(env) if env else Path.home() / ".cache" / "dipe" / "splits"


def how_to_get_splits(splits_dir: str | Path | None = None) -> str:
    where = Path(splits_dir) if splits_dir is not None else default_splits_dir()
    return (
        f"get the KITTI split lists with `dipe kitti splits --out {where}` (needs internet), or download the "
        f"'splits' folder of the DiPE release ({SPLITS_PAGE}) "
        "or of Monodepth2 by hand; any local folder of split files works: pass it as --splits-dir DIR, "
        "set DIPE_SPLITS_DIR, or give the split file's path directly"
    )


def read_split(path: str | Path) -> list[SplitEntry]:
    """Parse a split file: one entry per non-empty line, ``folder frame`` or ``folder frame side``.

    A line that does not parse raises ``ValueError`` naming ``file:line``.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"split file not found: {path}")
    entries: list[SplitEntry] = []
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) not in (2, 3):
            raise ValueError(f"{path}:{lineno}: expected 'folder frame [side]', got {line[:80]!r}")
        try:
            frame = int(parts[1])
        except ValueError:
            raise ValueError(
                f"{path}:{lineno}: frame {parts[1]!r} is not an integer in {line[:80]!r}"
            ) from None
        if frame < 0:
            raise ValueError(f"{path}:{lineno}: negative frame index {frame}")
        side = parts[2] if len(parts) == 3 else None
        if side is not None and side not in ("l", "r"):
            raise ValueError(f"{path}:{lineno}: side must be 'l' or 'r', got {side!r}")
        entries.append(SplitEntry(parts[0], frame, side))
    return entries


def write_split(path: str | Path, entries: list[SplitEntry]) -> None:
    """Write entries in the same format (atomically), e.g. a subset for a quick evaluation."""
    lines = [" ".join([e.folder, str(e.frame)] + ([e.side] if e.side else [])) for e in entries]
    atomic_write_bytes(Path(path), ("\n".join(lines) + "\n").encode())


def resolve_split(split: str | Path, splits_dir: str | Path | None = None) -> Path:
    """A split given as a file path, or a name (``eigen``, ``kitti_eigen/test_files``) in ``splits_dir``."""
    path = Path(split)
    if path.is_file():
        return path
    base = Path(splits_dir) if splits_dir is not None else default_splits_dir()
    name = str(split)
    candidates = [SPLIT_NAMES[name]] if name in SPLIT_NAMES else []
    candidates += [name, name + ".txt", f"{name}/test_files.txt"]
    for rel in candidates:
        if (base / rel).is_file():
            return base / rel
    raise SplitsUnavailableError(
        f"split {name!r} not found in {base} (looked for {', '.join(candidates)}); "
        f"{how_to_get_splits(splits_dir)}"
    )


def sha256_of(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def fetch_splits(
    out_dir: str | Path,
    base_url: str = SPLITS_URL,
    files: list[str] | None = None,
    timeout: float = 20.0,
) -> list[Path]:
    """Download the split lists into ``out_dir``, verifying each against its SHA-256.

    Files already present with the right checksum are kept. Each file is written to a temporary name
    and renamed only after it verified, so an interrupted download leaves nothing half-written. Raises
    :class:`SplitsUnavailableError` (offline, moved, or a checksum mismatch) with instructions.
    """
    out = Path(out_dir)
    wanted = files if files is not None else sorted(SPLIT_FILES)
    written: list[Path] = []
    for rel in wanted:
        if rel not in SPLIT_FILES:
            raise ValueError(f"unknown split file {rel!r}; known: {', '.join(sorted(SPLIT_FILES))}")
        digest, _ = SPLIT_FILES[rel]
        target = out / rel
        if target.is_file() and sha256_of(target) == digest:
            written.append(target)
            continue
        url = f"{base_url.rstrip('/')}/{rel}"
        try:
            with urllib.request.urlopen(url, timeout=timeout) as response:
                data = response.read()
        except (urllib.error.URLError, OSError, ValueError) as exc:
            raise SplitsUnavailableError(
                f"could not download {url} ({exc}); you seem to be offline or the release moved. "
                f"To fix: {how_to_get_splits(out)}"
            ) from None
        got = hashlib.sha256(data).hexdigest()
        if got != digest:
            raise SplitsUnavailableError(
                f"{url}: checksum mismatch (sha256 {got}, expected {digest}); not written. "
                f"{how_to_get_splits(out)}"
            )
        atomic_write_bytes(target, data)
        written.append(target)
    return written
