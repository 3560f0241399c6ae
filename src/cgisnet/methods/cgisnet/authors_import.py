"""`cgisnet import-checkpoint`: an official CGiS-Net checkpoint → a cgisnet checkpoint.

- stage 1 (a KPFCNN log, e.g. `Log_2021-06-16_02-42-30`) → a stage-1 checkpoint (`model`,
  `kpconv_config`: what `train-place --stage1` and `models.checkpoint.load_kpfcnn` read);
- stage 2 (a PRNet log, e.g. `Recog_Log_2021-07-29_17-53-02`) → a stage-2 checkpoint
  (`cgisnet.place/1`: what `evaluate --method` reads), its encoder from the stage-1 log the
  stage-2 `parameters.txt` names as `KPlog` (or `stage1`).

The file is read with `torch.load(weights_only=True)`: tensors and plain containers only; a
checkpoint that needs anything else is refused, naming what it asked for. Names and configs:
`methods.cgisnet.authors`. `imported_from` records the source file, its sha256, its epoch.
"""

from __future__ import annotations

import hashlib
import re
from pathlib import Path
from typing import Any

import torch

from cgisnet.data.inputs import InputConfig, InputPipeline
from cgisnet.io.errors import FormatError, MissingInputError
from cgisnet.io.safe_pickle import load_pickle
from cgisnet.methods.cgisnet import authors
from cgisnet.methods.cgisnet.checkpoint import place_checkpoint_fields
from cgisnet.methods.cgisnet.network import CGiSNet, make_head
from cgisnet.models.checkpoint import config_dict, load_weights, save_checkpoint, short_error
from cgisnet.models.segmentation import KPFCNN

METHOD_NAME = "CGiS-Net (authors' weights)"


def checkpoint_file(path: str | Path) -> Path:
    """A log folder's checkpoint (`checkpoints/current_chkp.tar`, else its last `chkp_*.tar`)
    or the file itself."""
    path = Path(path)
    if not path.exists():
        raise MissingInputError(f"{path} does not exist")
    if path.is_file():
        return path
    folder = path / "checkpoints"
    if (folder / "current_chkp.tar").is_file():
        return folder / "current_chkp.tar"
    found = sorted(folder.glob("chkp_*.tar")) if folder.is_dir() else []
    if not found:
        raise MissingInputError(
            f"{path}: no checkpoints/current_chkp.tar or checkpoints/chkp_*.tar (an official "
            "training log holds them there); name the .tar file itself"
        )
    return found[-1]


def parameters_of(checkpoint: Path) -> authors.AuthorsConfig:
    """The `parameters.txt` of a checkpoint's log (beside it, or one folder up as in a log)."""
    for folder in (checkpoint.parent, checkpoint.parent.parent):
        candidate = folder / authors.PARAMETERS
        if candidate.is_file():
            return authors.parse_parameters(candidate.read_text(errors="replace"), candidate)
    raise MissingInputError(
        f"{checkpoint}: no {authors.PARAMETERS} beside it or in {checkpoint.parent.parent}: the "
        "official training writes the network's configuration there; copy it from the log "
        "folder the checkpoint came from"
    )


def read_authors_checkpoint(path: Path) -> dict[str, Any]:
    """An official checkpoint's dict, read with `weights_only=True`."""
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for a refused or damaged pickle
        asked = re.search(r"GLOBAL ([\w.]+)", str(exc))
        if asked:
            raise FormatError(
                path,
                "pickle",
                "tensors and plain containers only (a weights-only load)",
                f"a request for {asked.group(1)}, refused without running it",
            ) from None
        raise FormatError(path, "file", "a PyTorch checkpoint", short_error(exc)) from None
    model = state.get("model_state_dict") if isinstance(state, dict) else None
    if not isinstance(model, dict) or not all(torch.is_tensor(v) for v in model.values()):
        raise FormatError(
            path, "model_state_dict", "the network's tensors (an official checkpoint)", "missing"
        )
    return state


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _provenance(path: Path, state: dict[str, Any], stage: int) -> dict[str, Any]:
    epoch = state.get("epoch")
    return {
        "file": path.resolve().as_posix(),
        "sha256": _sha256(path),
        "stage": stage,
        "epoch": epoch if isinstance(epoch, int) else None,
        "code": "official CGiS-Net (KPConv-PyTorch KPFCNN, PRNet)",
    }


def load_stage1(path: Path, neighbor_limits: tuple[int, ...] | None) -> tuple[KPFCNN, dict]:
    """Our KPFCNN holding an official stage-1 checkpoint's weights, and its provenance."""
    state = read_authors_checkpoint(path)
    weights = authors.strip_data_parallel(state["model_state_dict"])
    if authors.stage_of(weights) != 1:
        raise FormatError(path, "model_state_dict", "a stage-1 KPFCNN (encoder_blocks.*)")
    cfg = parameters_of(path)
    head = weights.get("head_softmax.mlp.weight")
    if head is None:
        raise FormatError(path, "model_state_dict", "head_softmax.mlp.weight", "missing")
    kcfg = authors.kpconv_config(cfg, int(head.shape[0]), neighbor_limits)
    model = KPFCNN(kcfg)
    load_weights(
        model,
        authors.stage1_names(weights),
        path,
        "model_state_dict",
        "the KPFCNN its parameters.txt describes",
    )
    return model.eval(), _provenance(path, state, 1)


def stage1_of(stage2: Path, cfg: authors.AuthorsConfig, given: str | Path | None) -> Path:
    """The stage-1 checkpoint of a stage-2 log: `given`, else its `KPlog` (relative to the
    folder the official scripts ran in: the one holding `results/`)."""
    if given is not None:
        return checkpoint_file(given)
    kplog = cfg.get("KPlog") or ""
    log_dir = stage2.parent.parent if stage2.parent.name == "checkpoints" else stage2.parent
    parts = Path(kplog).parts
    tried = [log_dir.parent.parent / kplog, log_dir.parent / kplog, Path(kplog)] if kplog else []
    if len(parts) >= 3:  # results/<log>/checkpoints/<file>: the log beside this one
        tried.append(log_dir.parent.joinpath(*parts[-3:]))
    for candidate in tried:
        if candidate.is_file():
            return candidate
    raise MissingInputError(
        f"{stage2}: a stage-2 checkpoint holds the place head only; its encoder is the stage-1 "
        f"checkpoint its parameters.txt names (KPlog = {kplog or '(none)'}), not found "
        f"(looked at {', '.join(str(t) for t in tried) or 'nothing'}); pass --stage1 with that "
        "log folder or .tar file (e.g. Log_2021-06-16_02-42-30 with colour)"
    )


def import_checkpoint(
    source: str | Path,
    out: str | Path,
    stage1: str | Path | None = None,
    neighbor_limits: str | Path | None = None,
) -> dict[str, Any]:
    """Convert `source` (an official log folder or .tar) into `out`; returns what was written.

    `neighbor_limits`: the release's `neighbors_limits.pkl`, whose calibrated limits the
    official test batches were cut to (read by `io.safe_pickle`); without it every neighbour
    within the radius is kept."""
    path = checkpoint_file(source)
    state = read_authors_checkpoint(path)
    weights = authors.strip_data_parallel(state["model_state_dict"])
    stage = authors.stage_of(weights)
    out = Path(out)
    if neighbor_limits is not None:
        table = load_pickle(neighbor_limits)
        neighbor_limits = authors.neighbor_limits_from(table, parameters_of(path), neighbor_limits)
    if stage == 1:
        model, origin = load_stage1(path, neighbor_limits)
        fields = {"model": model.state_dict(), "kpconv_config": config_dict(model.cfg)}
        save_checkpoint(out, {**fields, "imported_from": origin})
        return {"stage": 1, "source": path, "out": out, "kpconv_config": model.cfg}
    if stage != 2:
        raise FormatError(
            path, "model_state_dict", "KPFCNN (encoder_blocks.*) or PRNet (vlad_layer.*) weights"
        )
    cfg = parameters_of(path)
    s1_path = stage1_of(path, cfg, stage1)
    model, s1_origin = load_stage1(s1_path, neighbor_limits)
    encoder = model.encoder
    head_cfg = authors.head_config(cfg, weights, tuple(encoder.level_dims))
    head = make_head(head_cfg, 0)
    load_weights(
        head,
        authors.stage2_names(weights),
        path,
        "model_state_dict",
        f"the PRNet of num_feat = {cfg.get('num_feat')} on this encoder",
    )
    net = CGiSNet(encoder, head)
    cap = cfg.get("max_val_points")
    colour = encoder.cfg.in_features_dim == 4
    pipeline = InputPipeline(
        InputConfig(max_points=cap if cap > 0 else None, use_colour=colour),
        encoder.cfg.first_subsampling_dl_m,
        encoder.cfg.first_subsampling_dl_m,
    )
    fields = place_checkpoint_fields(net, pipeline, METHOD_NAME)
    origin = {**_provenance(path, state, 2), "stage1": s1_origin}
    save_checkpoint(out, {**fields, "imported_from": origin})
    return {"stage": 2, "source": path, "stage1": s1_path, "out": out, "kpconv_config": model.cfg}


def summary_line(done: dict[str, Any]) -> str:
    """One line saying what `import_checkpoint` wrote."""
    cfg = done["kpconv_config"]
    what = "stage-1 KP-FCNN" if done["stage"] == 1 else "stage-2 CGiS-Net (encoder + place head)"
    colour = "[1, r, g, b]" if cfg.in_features_dim == 4 else "[1]"
    extra = f", encoder from {done['stage1']}" if done["stage"] == 2 else ""
    limits = list(cfg.neighbor_limits) if cfg.neighbor_limits else "uncapped"
    return (
        f"{done['out']}: {what} from {done['source']}{extra}; features {colour}, first width "
        f"{cfg.first_features_dim}, neighbour limits {limits}"
    )
