"""What a bit-for-bit record depends on: the machine, the CPU's vendor, PyTorch's CPU capability and PyTorch's
version. Floating-point kernels (oneDNN, MKL) take different paths on different vendors' CPUs, so the same
code gives different bits there, and tests that compare with a recording keep one recording per platform."""

from __future__ import annotations

import platform
from pathlib import Path

import torch

INTEL_AVX512 = ("x86_64", "GenuineIntel", "AVX512", "2.13.0+cpu")
AMD_AVX512 = ("x86_64", "AuthenticAMD", "AVX512", "2.13.0+cpu")
AMD_AVX2 = ("x86_64", "AuthenticAMD", "AVX2", "2.13.0+cpu")


def cpu_vendor() -> str:
    """The CPU's vendor string (``GenuineIntel``, ``AuthenticAMD``), or ``platform.processor()`` where
    /proc/cpuinfo does not exist."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("vendor_id"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def current_platform() -> tuple[str, str, str, str]:
    """(machine, CPU vendor, PyTorch's CPU capability, PyTorch version)."""
    return platform.machine(), cpu_vendor(), torch.backends.cpu.get_cpu_capability(), torch.__version__
