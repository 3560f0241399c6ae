"""The golden data made once with the authors' code (tests/data/authors_golden.npz; how it was made:
docs/authors-files.md), and the authors' log folders rebuilt from it as their scripts write them.

Per variant ("colour": first_features_dim 8, features [1, r, g, b]; "nocolour": 4, [1]):
`<v>/s1/<name>` the KPFCNN state dict, `<v>/s2/<name>` the PRNet one (`vlad_layer.FC_2.weight`
as 4-bit codes × a power-of-two step, `@int4` / `@step` / `@shape`), `<v>/batch/*` the stacked
two-cloud batch their `segmentation_inputs` made (points, neighbours, pools, upsamples, lengths
per level, features), `<v>/out/*` their outputs (and `<v>/out64d/*` the float64 ones, as differences) (stage-1 logits, the five encoder taps of
`inter_encoder_features`, PRNet's descriptor of each cloud), `<v>/parameters_s{1,2}` the texts of
their `Config.save`.
"""

from __future__ import annotations

from collections import OrderedDict
from functools import cache
from pathlib import Path

import numpy as np
import torch

from cgisnet.data.batch import KPConvBatch

GOLDEN = Path(__file__).resolve().parents[1] / "data" / "authors_golden.npz"
VARIANTS = ("colour", "nocolour")
LEVELS = 5


@cache
def golden() -> dict[str, np.ndarray]:
    with np.load(GOLDEN, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _unpack4(packed: np.ndarray, shape, step) -> np.ndarray:
    codes = np.empty(packed.size * 2, np.int8)
    codes[0::2], codes[1::2] = (packed >> 4).astype(np.int8) - 8, (packed & 15).astype(np.int8) - 8
    return (codes.astype(np.float32) * np.float32(step)).reshape(tuple(shape))


def authors_state(variant: str, stage: int) -> OrderedDict[str, torch.Tensor]:
    """The authors' `model_state_dict` of a stage, in their order and with their names."""
    z, prefix = golden(), f"{variant}/s{stage}/"
    state: OrderedDict[str, torch.Tensor] = OrderedDict()
    for key in z:
        if not key.startswith(prefix) or ("@" in key and not key.endswith("@int4")):
            continue
        name = key[len(prefix) :]
        if name.endswith("@int4"):
            name = name.removesuffix("@int4")
            value = _unpack4(z[key], z[f"{prefix}{name}@shape"], z[f"{prefix}{name}@step"])
        else:
            value = z[key]
        state[name] = torch.from_numpy(np.array(value))
    return state


def _optimizer_state(state, **group) -> dict:
    """What `optimizer.state_dict()` holds for a fresh optimizer: plain containers."""
    return {"state": {}, "param_groups": [{**group, "params": list(range(len(state)))}]}


def write_authors_logs(root: Path, variant: str) -> tuple[Path, Path]:
    """`root/results/Log_golden_<v>` (stage 1) and `root/results/Recog_Log_golden_<v>` (stage 2),
    as the official training leaves them: parameters.txt and checkpoints/*.tar (torch.save)."""
    z = golden()
    s1 = root / "results" / f"Log_golden_{variant}"
    s2 = root / "results" / f"Recog_Log_golden_{variant}"
    sgd = {"lr": 0.01, "momentum": 0.98, "dampening": 0, "weight_decay": 0.001, "nesterov": False}
    adam = {"lr": 1e-4, "betas": (0.9, 0.999), "eps": 1e-8, "weight_decay": 0.001}
    for log, stage, name, epoch, group in (
        (s1, 1, "chkp_0500.tar", 500, sgd),
        (s2, 2, "current_chkp.tar", 60, adam),
    ):
        (log / "checkpoints").mkdir(parents=True, exist_ok=True)
        (log / "parameters.txt").write_text(str(z[f"{variant}/parameters_s{stage}"]))
        state = authors_state(variant, stage)
        torch.save(
            {
                "epoch": epoch,
                "model_state_dict": state,
                "optimizer_state_dict": _optimizer_state(state, **group),
                "saving_path": f"results/{log.name}",
            },
            log / "checkpoints" / name,
        )
    return s1, s2


def golden_batch(variant: str, float64: bool = False) -> KPConvBatch:
    """The authors' batch, as our `KPConvBatch` (the very same neighbour indices)."""
    z, p = golden(), f"{variant}/batch/"
    real = np.float64 if float64 else np.float32

    def level(name, dtype):
        return tuple(torch.from_numpy(z[f"{p}{name}{i}"].astype(dtype)) for i in range(LEVELS))

    return KPConvBatch(
        points=level("points", real),
        neighbors=level("neighbors", np.int64),
        pools=level("pools", np.int64),
        upsamples=level("upsamples", np.int64),
        lengths=level("lengths", np.int64),
        features=torch.from_numpy(z[f"{p}features"].astype(real)),
    )


def expected(variant: str, float64: bool = False) -> dict[str, np.ndarray]:
    """The authors' outputs: `logits`, `tap0` … `tap4`, `descriptor`; with `float64`, those of
    the same network and batch run in float64 (stored as float32 differences to the float32
    outputs: float64 to ~1e-13 of their scale)."""
    z, p = golden(), f"{variant}/out/"
    out = {k[len(p) :]: z[k] for k in z if k.startswith(p)}
    if float64:
        d = f"{variant}/out64d/"
        out = {k: v.astype(np.float64) + z[d + k].astype(np.float64) for k, v in out.items()}
    return out


def relative_error(ours: torch.Tensor | np.ndarray, theirs: np.ndarray) -> float:
    """max |ours − theirs| / max |theirs| (the scale of the output, not of each element)."""
    ours = ours.detach().numpy() if torch.is_tensor(ours) else np.asarray(ours)
    if ours.shape != theirs.shape:
        return float("inf")
    return float(np.abs(ours.astype(np.float64) - theirs).max() / np.abs(theirs).max())
