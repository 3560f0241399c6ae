"""On-disk cache of the frozen encoder's level taps, one entry per keyframe (docs/paper.md choice 7):
how it is made (its reader is `cached_taps`).

The stage-2 encoder is frozen and in eval mode and its input is deterministic
(`InputPipeline.place_input`: no random grid rotation, a point cap seeded per key), so its taps
are a fixed function of the keyframe.
They are computed once and an epoch then costs only the head.

Layout (`<root>/<fingerprint>/`):

    chunk_00000.json           keys of the chunk and, per key and level, offset and row count
    chunk_00000_level2.npy     rows of level 2 of every key of the chunk, concatenated (memory-mapped)
    ...
    index.json                 written last: format, fingerprint, levels, dtype, every chunk

`fingerprint` hashes every encoder tensor, the KPConv and input configs, the cached levels, the
dtype and the dataset's identity (the manifest's bytes), so a cache made with another stage-1
checkpoint, transform or build is never read. Every file is written atomically (temp file in the
same folder, then `os.replace`); a chunk counts as done only once its JSON exists, so a killed
build resumes chunk by chunk. float16 halves the disk; the descriptor error it causes is measured
by the tests (stated in `FP16_DESCRIPTOR_TOLERANCE`).

What the cache saves is reading, preparing, the pyramid and the encoder; the head (projections and
NetVLAD over every point, forward and backward) remains, so an epoch speeds up by at most
(input + encoder + head) / head: on one CPU thread 3.0× with the small demo encoder and 1.7× at
the paper's widths, where the head costs 0.63 s per cloud against 0.30 s for input + encoder
(`benchmarks/bench_place_cache.py`). Disk: ~2.4 MB per keyframe at the paper's widths in
float16 (levels 0–4, 9,000 points), 0.12 MB with the demo preset.
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader
from tqdm import tqdm

from cgisnet.data.batch import Collate
from cgisnet.data.clouds import PlaceInputs, variant_key
from cgisnet.data.inputs import InputPipeline
from cgisnet.io.atomic import atomic_save_npy
from cgisnet.io.hashing import stable_hash
from cgisnet.io.jsonio import read_json, write_json
from cgisnet.methods.cgisnet.network import CGiSNet
from cgisnet.models.checkpoint import config_dict

log = logging.getLogger(__name__)

CACHE_FORMAT = "cgisnet.feature_cache/1"
CACHE_DTYPES = ("float16", "float32")
FP16_MAX = float(np.finfo(np.float16).max)
FP16_DESCRIPTOR_TOLERANCE = 1e-4
"""Stated bound on max |Δ| per descriptor component between a float16-cached and the uncached
path (the tests hold it). Measured on the synthetic world: 5.8e-7 (small encoder from the stage-1
demo, head after one epoch), 1.6e-7 (paper-width encoder), 4.5e-7 (tests); float32 caches: ≤ 1e-6."""


def cache_fingerprint(
    net: CGiSNet,
    pipeline: InputPipeline,
    levels: Sequence[int],
    dtype: str,
    dataset_id: str,
    keys: Sequence[str],
) -> str:
    """20 hex digits identifying what the cache holds (see the module docstring)."""
    h = hashlib.sha256()
    meta = {
        "format": CACHE_FORMAT,
        "kpconv_config": config_dict(net.kpconv_cfg),
        "input_config": pipeline.to_dict(),
        "levels": [int(v) for v in levels],
        "dtype": dtype,
        "dataset": dataset_id,
        "inputs": stable_hash(list(keys)),  # which keyframes, which training draws
    }
    h.update(json.dumps(meta, sort_keys=True).encode())
    for name, tensor in sorted(net.encoder.state_dict().items()):
        h.update(name.encode())
        h.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()[:20]


def _chunk_batches(chunks: list[list[int]], batch_clouds: int) -> list[list[int]]:
    """Loader batches that never straddle two chunks."""
    return [c[s : s + batch_clouds] for c in chunks for s in range(0, len(c), batch_clouds)]


def build_feature_cache(
    root: str | Path,
    net: CGiSNet,
    pipeline: InputPipeline,
    items: Sequence[tuple[str, Path, int | None]],
    levels: Sequence[int],
    dataset_id: str,
    dtype: str = "float16",
    chunk_keyframes: int = 256,
    batch_clouds: int = 8,
    num_workers: int = 0,
    rank: int = 0,
    world_size: int = 1,
    progress: bool = True,
) -> Path:
    """Compute (the missing chunks of) the cache of `items` = [(key, cloud path, draw)] (draw
    None: the evaluation input, stored under `key`; d: training draw d, under `key@d`); its folder.

    Under DDP every rank computes the chunks `i % world_size == rank`; call `write_cache_index`
    on one rank after a barrier. With one process the index is written here.
    """
    if dtype not in CACHE_DTYPES:
        raise ValueError(f"cache dtype must be one of {CACHE_DTYPES}, got {dtype!r}")
    levels = sorted({int(v) for v in levels})
    keys = [variant_key(k, d) for k, _, d in items]
    folder = Path(root) / cache_fingerprint(net, pipeline, levels, dtype, dataset_id, keys)
    folder.mkdir(parents=True, exist_ok=True)
    if len(set(keys)) != len(keys):
        raise ValueError("feature cache: duplicate keyframe keys")
    chunks = [
        list(range(s, min(s + chunk_keyframes, len(items))))
        for s in range(0, len(items), chunk_keyframes)
    ]
    todo = [
        c
        for c in range(len(chunks))
        if c % world_size == rank and not _chunk_done(folder, c, [keys[i] for i in chunks[c]])
    ]
    if todo:
        inputs = PlaceInputs(items, pipeline)
        _compute_chunks(
            folder, net, inputs, chunks, todo, levels, dtype, batch_clouds, num_workers, progress
        )
    if world_size == 1:
        write_cache_index(folder, keys, chunk_keyframes, levels, dtype, net, pipeline)
    return folder


def _chunk_done(folder: Path, chunk: int, keys: list[str]) -> bool:
    path = folder / f"chunk_{chunk:05d}.json"
    try:
        return read_json(path).get("keys") == keys
    except (OSError, ValueError, AttributeError):
        return False


def _compute_chunks(
    folder,
    net,
    inputs: PlaceInputs,
    chunks,
    todo,
    levels,
    dtype,
    batch_clouds,
    num_workers,
    progress,
):
    device = next(net.head.parameters()).device
    loader = DataLoader(
        inputs,
        batch_sampler=_chunk_batches([chunks[c] for c in todo], batch_clouds),
        collate_fn=Collate(net.kpconv_cfg.pyramid(random_grid_rotation=True)),  # draws only
        num_workers=num_workers,
    )
    pending = {
        c: {"rows": {lvl: [] for lvl in levels}, "lengths": [], "left": len(chunks[c])}
        for c in todo
    }
    owner = {i: c for c in todo for i in chunks[c]}
    names = inputs.keys
    batches = iter(_chunk_batches([chunks[c] for c in todo], batch_clouds))
    total = sum(len(chunks[c]) for c in todo)
    net.eval()
    with (
        torch.no_grad(),
        tqdm(total=total, unit="cloud", desc="encoder cache", disable=not progress) as bar,
    ):
        for batch in loader:
            index = next(batches)
            taps = net.encode(batch.to(device))
            c = owner[index[0]]
            entry = pending[c]
            lengths = np.stack([batch.lengths[lvl].numpy() for lvl in levels], axis=1)
            entry["lengths"].extend(lengths.tolist())
            for lvl in levels:
                rows = taps[lvl].float().cpu().numpy()
                if dtype == "float16" and rows.size and np.abs(rows).max() > FP16_MAX:
                    raise ValueError(
                        f"level {lvl} features reach {np.abs(rows).max():.3g}, beyond float16; "
                        "use cache_dtype='float32'"
                    )
                entry["rows"][lvl].append(rows.astype(dtype))
            entry["left"] -= len(index)
            bar.update(len(index))
            if entry["left"] == 0:
                _write_chunk(folder, c, [names[i] for i in chunks[c]], levels, entry)
                del pending[c]


def _write_chunk(folder: Path, chunk: int, keys: list[str], levels, entry) -> None:
    lengths = np.asarray(entry["lengths"], np.int64).reshape(len(keys), len(levels))
    for j, lvl in enumerate(levels):
        rows = np.concatenate(entry["rows"][lvl]) if entry["rows"][lvl] else np.zeros((0, 0))
        if len(rows) != lengths[:, j].sum():
            raise RuntimeError(
                f"chunk {chunk}: level {lvl} has {len(rows)} rows, expected {lengths[:, j].sum()}"
            )
        atomic_save_npy(folder / f"chunk_{chunk:05d}_level{lvl}.npy", rows)
    write_json(
        folder / f"chunk_{chunk:05d}.json",
        {"keys": keys, "levels": list(levels), "lengths": lengths.tolist()},
    )


def write_cache_index(
    folder: Path,
    keys: list[str],
    chunk_keyframes: int,
    levels,
    dtype: str,
    net: CGiSNet,
    pipeline: InputPipeline,
) -> Path:
    """Check every chunk is there and write `index.json` (the cache's 'complete' mark)."""
    chunks = []
    for c, start in enumerate(range(0, len(keys), chunk_keyframes)):
        expected = keys[start : start + chunk_keyframes]
        if not _chunk_done(folder, c, expected):
            raise RuntimeError(f"{folder}: chunk {c} is missing or stale")
        chunks.append(f"chunk_{c:05d}")
    doc = {
        "format": CACHE_FORMAT,
        "fingerprint": folder.name,
        "levels": list(levels),
        "level_dims": [int(net.encoder.level_dims[lvl]) for lvl in levels],
        "dtype": dtype,
        "chunks": chunks,
        "num_keyframes": len(keys),
        "kpconv_config": config_dict(net.kpconv_cfg),
        "input_config": pipeline.to_dict(),
    }
    write_json(folder / "index.json", doc)
    return folder / "index.json"
