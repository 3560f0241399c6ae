"""Which MKL branch does this CPU run, and what does the vendor-independent one cost?

    .venv/bin/python benchmarks/bench_mkl_branch.py

For each `MKL_CBWR` value (AVX2, the one `import cgisnet` sets; AVX512; AUTO; COMPATIBLE) a fresh
process times a float32 GEMM (4,096 × 131) · (131 × 1,021) on one thread, best of 10, and
hashes its result and that of a conv1d. Equal hashes = the same branch (same bits). On Intel
CPUs each pin selects its branch; on other vendors MKL ignores the pin and runs its own (Intel's
oneMKL guide), so only COMPATIBLE promises the same bits on every CPU (README, "Reproducible
numbers"). Prints one line per mode and the COMPATIBLE / AVX2 time ratio.
"""

from __future__ import annotations

import os
import subprocess
import sys

CHILD = r"""
import hashlib, time, cgisnet, torch
from cgisnet.io.machine import machine_info
torch.set_num_threads(1)
g = torch.Generator().manual_seed(0)
a, b = torch.randn(4096, 131, generator=g), torch.randn(131, 1021, generator=g)
c = a @ b
times = []
for _ in range(10):
    t = time.perf_counter(); c = a @ b; times.append(time.perf_counter() - t)
x, w = torch.randn(8, 67, 4099, generator=g), torch.randn(129, 67, 1, generator=g)
y = torch.nn.functional.conv1d(x, w)
h = lambda t: hashlib.sha1(t.numpy().tobytes()).hexdigest()[:12]
m = machine_info()
print(min(times), h(c), h(y), m["cpu"], m["cpu_vendor"], sep="\t")
"""


def main() -> None:
    seconds = {}
    for mode in ("AVX2", "AVX512", "AUTO", "COMPATIBLE"):
        env = {**os.environ, "MKL_CBWR": mode}
        line = subprocess.run([sys.executable, "-c", CHILD], env=env, check=True,
                              capture_output=True, text=True).stdout.strip()  # fmt: skip
        t, gemm, conv, cpu, vendor = line.split("\t")
        seconds[mode] = float(t)
        print(f"MKL_CBWR={mode:10s} GEMM {1e3 * float(t):7.1f} ms  GEMM bits {gemm}  conv1d bits "
              f"{conv}  ({cpu}, {vendor})")  # fmt: skip
    print(f"COMPATIBLE / AVX2 GEMM time: {seconds['COMPATIBLE'] / seconds['AVX2']:.2f}x")


if __name__ == "__main__":
    main()
