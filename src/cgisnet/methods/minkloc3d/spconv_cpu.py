"""spconv 2.3.8 on a CPU-only torch: the one place that imports spconv and patches it.

Why a patch: spconv's `spconv.pytorch.ops.indice_conv_backward` asks for the current CUDA stream
(`get_current_stream()` → `torch.cuda.current_stream()`) *before* its `if not features.is_cuda`
branch, so on a torch built without CUDA every backward through a sparse convolution of more
than one kernel offset raises "Torch not compiled with CUDA enabled" (docs/paper.md K4.5; the same
bug class as `traveller59/spconv#366`, fixed there for the forward). The CPU branch never uses the
stream, so `ensure_spconv_cpu_backward` replaces the module's `get_current_stream` by one that
returns 0 (no stream) when torch has no usable CUDA and defers to spconv's own otherwise — a
no-op on a GPU machine. It is applied once, by `import_spconv`, before any network is built;
`tests/models/test_spconv_cpu.py` checks outputs and gradients against dense `F.conv3d`.

spconv is optional (`pip install 'cgisnet[baselines]'`); it is imported only here and only when a
sparse network is built, so the rest of the package works without it.
"""

from __future__ import annotations

from types import ModuleType

import torch

from cgisnet.io.errors import ConfigError

SPCONV_VERSION = "2.3.8"
"""The spconv release the patch was written against (its backward's stream bug)."""
INSTALL_HINT = f"pip install 'cgisnet[baselines]' (spconv=={SPCONV_VERSION}, CPU build)"

_PATCHED = False


def _stream_or_none(original):
    """spconv's `get_current_stream` where CUDA exists, else 0 (what its CPU path expects)."""

    def get_current_stream():
        return original() if torch.cuda.is_available() else 0

    get_current_stream.__wrapped__ = original
    return get_current_stream


def ensure_spconv_cpu_backward() -> ModuleType:
    """Patch `spconv.pytorch.ops.get_current_stream` once (module docstring); returns
    `spconv.pytorch`. A ConfigError naming the install command when spconv is absent."""
    global _PATCHED
    try:
        import spconv
        import spconv.pytorch as spconv_torch
        from spconv.pytorch import ops
    except ImportError as exc:
        raise ConfigError(f"MinkLoc3D needs spconv ({exc}): {INSTALL_HINT}") from None
    if not _PATCHED:
        version = getattr(spconv, "__version__", "?")
        if not hasattr(ops, "get_current_stream"):
            raise ConfigError(
                f"spconv {version}: no ops.get_current_stream to patch; {INSTALL_HINT}"
            )
        ops.get_current_stream = _stream_or_none(ops.get_current_stream)
        _PATCHED = True
    return spconv_torch


def import_spconv() -> ModuleType:
    """`spconv.pytorch`, patched for CPU backward (the only way this package imports spconv)."""
    return ensure_spconv_cpu_backward()
