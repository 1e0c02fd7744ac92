"""What machine this is, in the words reports and benchmark tables use (the one reader of /proc/cpuinfo)."""

from __future__ import annotations

import os
import platform
from pathlib import Path

__all__ = ["cpu_flags", "cpu_isa", "cpu_name", "describe_machine", "physical_memory_bytes", "usable_cores"]

CPUINFO = Path("/proc/cpuinfo")


def _cpuinfo_field(name: str) -> str | None:
    try:
        for line in CPUINFO.read_text().splitlines():
            if line.startswith(name):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return None


def cpu_name() -> str:
    """The CPU's model name (from /proc/cpuinfo where there is one)."""
    return _cpuinfo_field("model name") or platform.processor() or platform.machine()


def cpu_flags() -> set[str]:
    """The CPU's feature flags (``avx512_bf16``, ``amx_bf16``, ...); empty where /proc/cpuinfo is absent."""
    flags = _cpuinfo_field("flags")
    return set(flags.split()) if flags else set()


def cpu_isa(flags: set[str] | None = None) -> str:
    """The CPU's widest vector instructions, as figures must name them: ``AMX``, ``AVX-512 BF16``,
    ``AVX-512``, ``AVX2`` or ``no AVX2``; the machine's architecture where no flags can be read (not x86
    Linux). Why it matters: oneDNN's float32 convolutions and its bfloat16 path (native only with AMX or
    AVX-512 BF16) differ several-fold between these, so a speed is meaningless without it."""
    flags = cpu_flags() if flags is None else flags
    if not flags:
        return platform.machine() or "unknown"
    if flags & {"amx_bf16", "amx_tile"}:
        return "AMX"
    if "avx512_bf16" in flags:
        return "AVX-512 BF16"
    if "avx512f" in flags:
        return "AVX-512"
    if "avx2" in flags:
        return "AVX2"
    return "no AVX2"


def usable_cores() -> int:
    """Cores this process may run on (its CPU affinity, which containers and ``taskset`` narrow), not the
    machine's count."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def physical_memory_bytes() -> int | None:
    """The machine's RAM in bytes (None where the platform does not say)."""
    try:
        return int(os.sysconf("SC_PHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, OSError, ValueError):
        return None


def describe_machine() -> str:
    """``"<cpu> (<ISA>), <n> cores, no GPU; torch <version>"`` (or the GPU's name)."""
    import torch

    gpu = f", GPU {torch.cuda.get_device_name(0)}" if torch.cuda.is_available() else ", no GPU"
    return f"{cpu_name()} ({cpu_isa()}), {os.cpu_count()} cores{gpu}; torch {torch.__version__}"
