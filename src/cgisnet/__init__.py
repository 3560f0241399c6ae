"""cgisnet: indoor place recognition from RGB point clouds (CGiS-Net, ScanNetPR).

Reproducible numerics: torch's CPU kernels and MKL pick their vector instructions at run time,
and two x86-64 machines with different instruction sets sum in different orders, so the same
command trains to different weights (measured: stage-1 val mIoU 0.2117 with AVX-512 kernels,
0.2071 with AVX2 ones, same data and seeds). Unless the user chose otherwise, both are pinned to
AVX2, which every x86-64 CPU of the last decade has, before torch runs its first operation.
MKL honours its pin on Intel CPUs only (other vendors get MKL's own branch), so results are
reproducible within a CPU vendor; `MKL_CBWR=COMPATIBLE` is MKL's portable branch, at 1.4–2×
the GEMM time (benchmarks/bench_mkl_branch.py) and 1.9× the demo's time (README). Results
record the machine (`cgisnet.io.machine`).
"""

import os
import platform

if platform.machine().lower() in ("x86_64", "amd64"):
    os.environ.setdefault("ATEN_CPU_CAPABILITY", "avx2")
    os.environ.setdefault("MKL_CBWR", "AVX2")

__version__ = "0.1.0"
