"""What machine a number was measured on: CPU, vector kernels, library versions, threads.

Floating-point results of training depend on the CPU: MKL's reproducibility pin
(`MKL_CBWR=AVX2`, set by `import cgisnet`) holds on Intel CPUs only, and on other vendors MKL
runs its own branch (Intel's oneMKL developer guide, "Getting Started with Conditional
Numerical Reproducibility"). Results files and training summaries therefore record this.
"""

from __future__ import annotations

import os
import platform
from functools import cache
from typing import Any


def _cpuinfo(field: str) -> str | None:
    """The first `field : value` of /proc/cpuinfo (None where there is no such file or field)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                if line.lower().startswith(field):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return None


@cache
def cpu_model() -> str:
    """The CPU's model name (/proc/cpuinfo on Linux; `platform.processor()` elsewhere)."""
    return _cpuinfo("model name") or platform.processor() or platform.machine() or "unknown"


@cache
def cpu_vendor() -> str:
    """The CPU vendor id, e.g. "GenuineIntel", "AuthenticAMD" ("unknown" where not readable)."""
    return _cpuinfo("vendor_id") or "unknown"


def machine_info() -> dict[str, Any]:
    """The facts a float result depends on, JSON-able: CPU model and vendor, torch and its CPU
    kernels (`ATEN_CPU_CAPABILITY`), MKL's reproducibility branch, torch threads, Python."""
    import torch

    return {
        "cpu": cpu_model(),
        "cpu_vendor": cpu_vendor(),
        "cpu_count": os.cpu_count(),
        "torch": torch.__version__,
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "mkl_cbwr": os.environ.get("MKL_CBWR"),
        "torch_threads": torch.get_num_threads(),
        "python": platform.python_version(),
    }
