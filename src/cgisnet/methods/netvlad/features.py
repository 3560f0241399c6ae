"""What `cgisnet train-netvlad` reads: the build's images and tuples (`open_image_data`), and an
on-disk cache of the frozen VGG16 part's maps of each keyframe image (conv5_3, 512 × 14 × 14 at
224²), computed once per training run so that an epoch costs only NetVLAD (validation describes
the cached keyframes with `train.cached.CachedDescriber`).

The frozen trunk is in eval mode and its input is deterministic (the image squashed to the
model's size), so its output is a fixed function of the keyframe.

Layout (`<root>/<fingerprint>/`):

    chunk_00000.npy    (n, C, h, w) maps of the chunk's keyframes, memory-mapped when read
    chunk_00000.json   the chunk's keys (written after its .npy: a chunk counts once it exists)
    index.json         written last: format, fingerprint, dtype, shape, every key

`fingerprint` hashes the frozen weights, the image size, the split point, the dtype, the
dataset's identity (the manifest's bytes) and the keys, so a cache of another trunk, size or
build is never read. Files are written atomically; a killed run resumes chunk by chunk.
float16 halves the disk (0.19 MiB per keyframe at 224² instead of 0.38 MiB); conv5_3 values of
the HED trunk stay far below float16's range (|x| < 400 on the synthetic world), and a value that
overflows is refused, never stored as infinity. The float16 descriptors differ from the image
path's by < 1e-4 per component (measured 8e-5; the tests hold 1e-3).
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from cgisnet.io.atomic import atomic_save_npy
from cgisnet.io.errors import FormatError, InputError
from cgisnet.io.hashing import stable_hash
from cgisnet.io.jsonio import read_json, read_json_or_none, write_json
from cgisnet.io.manifest import Keyframe, Manifest
from cgisnet.methods.netvlad.network import ImageNetVLADNet
from cgisnet.methods.netvlad.vgg16 import prepare_images
from cgisnet.models.inference import eval_mode
from cgisnet.retrieval.describe import read_images
from cgisnet.train.cached import CachedDescriber
from cgisnet.train.tuple_data import TrainingData, open_training_data

log = logging.getLogger(__name__)

MAP_CACHE_FORMAT = "cgisnet.image_map_cache/1"
MAP_CACHE_DTYPES = ("float16", "float32")
TRAIN_SPLIT = "train"


def map_cache_fingerprint(
    net: ImageNetVLADNet, dtype: str, dataset_id: str, keys: Sequence[str]
) -> str:
    """20 hex digits identifying what the cache holds (see the module docstring)."""
    h = hashlib.sha256()
    meta = {
        "format": MAP_CACHE_FORMAT,
        "image_size": net.cfg.image_size,
        "split": net.split,
        "dtype": dtype,
        "dataset": dataset_id,
        "keys": stable_hash(list(keys)),
    }
    h.update(json.dumps(meta, sort_keys=True).encode())
    h.update(weights_digest(net.frozen_state()).encode())
    return h.hexdigest()[:20]


def weights_digest(state: dict[str, torch.Tensor]) -> str:
    """sha256 (16 hex digits) of named tensors."""
    h = hashlib.sha256()
    for name, tensor in sorted(state.items()):
        h.update(name.encode())
        h.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


class MapCache:
    """A finished cache folder: `maps(keys)` → (B, C, h, w) float32 tensors."""

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)
        index_path = self.folder / "index.json"
        index = read_json(index_path, "a map-cache index")
        if not isinstance(index, dict) or index.get("format") != MAP_CACHE_FORMAT:
            raise FormatError(index_path, "format", MAP_CACHE_FORMAT)
        try:
            self.keys: list[str] = [str(k) for k in index["keys"]]
            self.shape = tuple(int(v) for v in index["shape"])
            self.dtype = str(index["dtype"])
            self.chunk_size = int(index["chunk_keyframes"])
            self.chunks = [
                np.load(self.folder / f"chunk_{c:05d}.npy", mmap_mode="r", allow_pickle=False)
                for c in range(int(index["chunks"]))
            ]
        except (KeyError, TypeError, ValueError, OSError) as exc:
            raise FormatError(
                index_path,
                "index",
                "a complete map-cache index and its chunks",
                f"{type(exc).__name__}: {exc}"[:200],
            ) from exc
        self.row = {k: i for i, k in enumerate(self.keys)}

    def __len__(self) -> int:
        return len(self.keys)

    def maps(self, keys: Sequence[str], device: str | torch.device = "cpu") -> torch.Tensor:
        rows = [self.row[k] for k in keys]
        parts = [self.chunks[r // self.chunk_size][r % self.chunk_size] for r in rows]
        batch = np.stack(parts).astype(np.float32) if parts else np.zeros((0, *self.shape))
        return torch.from_numpy(batch).to(device)

    def disk_bytes(self) -> int:
        return sum(p.stat().st_size for p in self.folder.glob("chunk_*.npy"))


def build_map_cache(
    root: str | Path,
    net: ImageNetVLADNet,
    manifest: Manifest,
    keyframes: Sequence[Keyframe],
    dtype: str = "float16",
    chunk_keyframes: int = 256,
    batch_images: int = 16,
    progress: bool = True,
) -> MapCache:
    """Compute (the missing chunks of) the cache of `keyframes`' frozen maps; the cache."""
    if dtype not in MAP_CACHE_DTYPES:
        raise ValueError(f"cache dtype must be one of {MAP_CACHE_DTYPES}, got {dtype!r}")
    keys = [kf.id for kf in keyframes]
    if not keys:
        raise ValueError("map cache: no keyframes to cache")
    if len(set(keys)) != len(keys):
        raise ValueError("map cache: duplicate keyframe keys")
    fingerprint = map_cache_fingerprint(net, dtype, manifest.dataset_id, keys)
    folder = Path(root) / fingerprint
    folder.mkdir(parents=True, exist_ok=True)
    chunks = [
        list(keyframes[s : s + chunk_keyframes]) for s in range(0, len(keyframes), chunk_keyframes)
    ]
    todo = [c for c, part in enumerate(chunks) if not _chunk_done(folder, c, part)]
    device = next(net.head.parameters()).device
    bar = tqdm(
        total=sum(len(chunks[c]) for c in todo),
        desc="conv5 cache",
        unit="image",
        disable=not progress,
    )
    with eval_mode(net), bar:
        for c in todo:
            out = []
            for s in range(0, len(chunks[c]), batch_images):
                part = chunks[c][s : s + batch_images]
                with torch.no_grad():
                    x = prepare_images(read_images(manifest, part), net.cfg.image_size, device)
                    out.append(net.frozen_features(x).cpu().numpy())
                bar.update(len(part))
            maps = np.concatenate(out)
            if dtype == "float16" and np.abs(maps).max() > np.finfo(np.float16).max:
                raise InputError(
                    f"map cache: values beyond float16's range in chunk {c}; "
                    "use cache.dtype=float32"
                )
            atomic_save_npy(folder / f"chunk_{c:05d}.npy", maps.astype(dtype))
            write_json(folder / f"chunk_{c:05d}.json", {"keys": [kf.id for kf in chunks[c]]})
    shape = list(np.load(folder / "chunk_00000.npy", mmap_mode="r", allow_pickle=False).shape[1:])
    write_json(
        folder / "index.json",
        {
            "format": MAP_CACHE_FORMAT,
            "fingerprint": fingerprint,
            "dtype": dtype,
            "shape": shape,
            "chunk_keyframes": chunk_keyframes,
            "chunks": len(chunks),
            "keys": keys,
        },
    )
    return MapCache(folder)


def _chunk_done(folder: Path, chunk: int, keyframes: Sequence[Keyframe]) -> bool:
    """The chunk's keys file names exactly these keyframes and its maps hold one row each."""
    doc = read_json_or_none(folder / f"chunk_{chunk:05d}.json")
    if not isinstance(doc, dict) or doc.get("keys") != [kf.id for kf in keyframes]:
        return False
    try:
        maps = np.load(folder / f"chunk_{chunk:05d}.npy", mmap_mode="r", allow_pickle=False)
    except (OSError, ValueError):
        return False
    return maps.ndim == 4 and maps.shape[0] == len(keyframes)


def open_image_data(dataset_dir: str | Path, cfg) -> TrainingData:
    """`train.tuple_data.open_training_data` of the train tuples (`cfg.tuples`, no size quota)
    and `cfg.val_split`; every keyframe used must have an image."""
    data = open_training_data(dataset_dir, cfg, TRAIN_SPLIT, sizes=False)
    without = [kf for kf in (*data.train_keyframes, *data.val_keyframes) if kf.image is None]
    if without:
        raise InputError(
            f"{data.manifest.layout.manifest}: {len(without)} keyframe(s) have no colour image "
            f"(e.g. {without[0].id}): re-run `cgisnet build` with keyframe_images=true"
        )
    return data


def cached_describer(net: ImageNetVLADNet, cache: MapCache, name: str) -> CachedDescriber:
    """The trained part of `net` over the cached maps of the keyframes it is handed."""
    return CachedDescriber(
        net,
        lambda keys, device: net.from_frozen(cache.maps(keys, device)),
        name,
        net.dim,
        cache.folder,
    )
