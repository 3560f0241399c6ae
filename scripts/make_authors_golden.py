"""Golden data from the authors' code (CGiS-Net's KPFCNN + PRNet, KPConv's C++ neighbours).

Not part of cgisnet and never imported by it: it runs inside a checkout of the official
CGiS-Net code, in a separate environment (numpy < 2, the pinned CPU torch, their C++ wrappers
built; docs/authors-files.md gives the recipe), from that checkout's folder:

    cd authors/cgis && ../venv/bin/python PATH/TO/scripts/make_authors_golden.py OUT_DIR

Writes OUT_DIR/authors_golden.npz (numbers only: state dicts, batches, outputs, the
parameters.txt texts) and, for manual runs of `cgisnet import-checkpoint`, the two stages'
logs in the authors' layout under OUT_DIR/results/.
"""

import copy
import os
import sys
from collections import OrderedDict

import numpy as np
import torch

sys.path.insert(0, os.getcwd())

from datasets.common import PointCloudDataset, grid_subsampling
from models.architectures import KPFCNN
from models.blocks import KPConv
from models.PRNet import PRNet
from utils.config import Config

ARCH = [
    "simple",
    "resnetb",
    "resnetb_strided",
    "resnetb",
    "resnetb",
    "resnetb_strided",
    "resnetb_deformable",
    "resnetb_deformable",
    "resnetb_deformable_strided",
    "resnetb_deformable",
    "resnetb_deformable",
    "resnetb_deformable_strided",
    "resnetb_deformable",
    "resnetb_deformable",
    "nearest_upsample",
    "unary",
    "nearest_upsample",
    "unary",
    "nearest_upsample",
    "unary",
    "nearest_upsample",
    "unary",
]
LABELS = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 14, 16, 24, 28, 33, 34, 36, 39]
LIMITS = [
    24,
    24,
    60,
    40,
    30,
]  # neighbour limits per level (truncates some rows, as calibrated ones do)


class GoldenConfig(Config):
    dataset = "ScannetSLAM"
    dataset_task = "slam_segmentation"
    num_classes = 20
    architecture = ARCH
    in_radius = 2.0
    val_radius = 2.0
    max_in_points = 9000
    max_val_points = 9000
    num_kernel_points = 15
    first_subsampling_dl = 0.04
    conv_radius = 2.5
    deform_radius = 6.0
    KP_extent = 1.0
    KP_influence = "linear"
    aggregation_mode = "sum"
    modulated = False
    use_batch_norm = True
    batch_norm_momentum = 0.02
    deform_fitting_mode = "point2point"
    deform_fitting_power = 1.0
    deform_lr_factor = 0.1
    repulse_extent = 1.2
    num_feat = 5
    num_neg_samples = 6
    batch_num = 1
    val_batch_num = 1


def make_cloud(rng, centre, radius, n_raw):
    """A room corner (floor, two walls) and a box, cropped to a sphere, 4 cm grid, zero-meaned."""
    parts = []
    k = n_raw // 4
    parts.append(np.c_[rng.uniform(-2, 2, (k, 2)), np.zeros(k)])  # floor z = 0
    parts.append(np.c_[np.full(k, -1.0), rng.uniform(-2, 2, k), rng.uniform(0, 2.5, k)])
    parts.append(np.c_[rng.uniform(-2, 2, k), np.full(k, -1.2), rng.uniform(0, 2.5, k)])
    lo, size = np.array([0.1, -0.4, 0.0]), np.array([0.6, 0.5, 0.7])
    box = lo + rng.uniform(0, 1, (k, 3)) * size
    face = rng.integers(0, 3, k)
    box[np.arange(k), face] = lo[face] + size[face] * (rng.random(k) < 0.5)
    parts.append(box)
    pts = np.concatenate(parts).astype(np.float32)
    pts = pts[np.linalg.norm(pts - centre, axis=1) < radius]
    rgb = (127 + 100 * np.sin(3 * pts + rng.uniform(0, 6, 3))).astype(np.float32)
    sub, sub_rgb = grid_subsampling(pts, features=rgb, sampleDl=0.04)
    sub = sub - sub.mean(axis=0)
    return sub.astype(np.float32), np.clip(np.round(sub_rgb), 0, 255).astype(np.float32)


def make_batch(cfg, clouds):
    ds = PointCloudDataset("golden")
    ds.config = cfg
    ds.neighborhood_limits = LIMITS
    pts = np.concatenate([c[0] for c in clouds]).astype(np.float32)
    lengths = np.array([len(c[0]) for c in clouds], dtype=np.int32)
    feats = np.ones((len(pts), 1), np.float32)
    if cfg.in_features_dim == 4:
        feats = np.hstack((feats, np.concatenate([c[1] for c in clouds]) / 255.0)).astype(
            np.float32
        )
    labels = np.zeros(len(pts), np.int64)
    li = ds.segmentation_inputs(pts, feats, labels, lengths)
    L = (len(li) - 2) // 5
    names = ["points", "neighbors", "pools", "upsamples", "lengths"]
    arrays = {f"{n}{lv}": li[i * L + lv] for i, n in enumerate(names) for lv in range(L)}
    arrays["features"] = li[-2]

    class Batch:
        pass

    b = Batch()
    for n in names:
        setattr(b, n, [torch.from_numpy(arrays[f"{n}{lv}"]) for lv in range(L)])
    b.features = torch.from_numpy(arrays["features"])
    return arrays, b


def randomise_constants(net, rng):
    """Every parameter that starts at a constant (BN affine, the biases of BN-free unaries,
    the offset biases) gets random values, so that a wrong mapping of any of them shows."""
    with torch.no_grad():
        for name, t in net.state_dict().items():
            if name.endswith("batch_norm.weight"):
                t.copy_(torch.from_numpy(rng.uniform(0.8, 1.2, t.shape)).float())
            elif name.endswith("batch_norm.bias") or name.endswith("offset_bias"):
                t.copy_(torch.from_numpy(rng.normal(0, 0.1, t.shape)).float())


def settle(net, batch, rng):
    """Running statistics = the batch's (one train-mode pass, cumulative), then shifted by ~0.1
    of each channel's spread, so that eval mode (what is compared) stays close to train mode."""
    with torch.no_grad():
        for m in net.modules():
            if isinstance(m, torch.nn.BatchNorm1d):
                m.momentum = None
                m.reset_running_stats()
        net.train()
        net(batch, None)
        state = net.state_dict()
        for name, t in state.items():
            if name.endswith("running_mean"):
                spread = state[name.replace("running_mean", "running_var")].sqrt()
                t.add_(torch.from_numpy(rng.normal(0, 0.1, t.shape)).float() * spread)
            elif name.endswith("running_var"):
                t.mul_(torch.from_numpy(np.exp(rng.normal(0, 0.1, t.shape))).float())
            elif name.endswith("num_batches_tracked"):
                t.fill_(int(rng.integers(1000, 100000)))
        for m in net.modules():
            if isinstance(m, torch.nn.BatchNorm1d):
                m.momentum = 0.02
    net.eval()


def _deformable(net):
    return [m for m in net.modules() if isinstance(m, KPConv) and m.deformable]


def tame_offsets(net, batch, target=0.05, passes=4):
    """Random offset convolutions deform the kernels by many σ on wide inputs, pushing every
    kernel point away from every neighbour (the convolution then outputs 0). Scale each offset
    convolution, in block order, so its offsets have an RMS of `target` σ (train-mode passes)."""
    net.train()
    with torch.no_grad():
        for _ in range(passes):
            for m in _deformable(net):
                net(batch, None)
                rms = float(m.offset_features.pow(2).mean().sqrt())
                m.offset_conv.weights.mul_(target / max(rms, 1e-6))


def report_offsets(net, batch, name):
    """Per deformable KPConv (eval mode): the share of deformed kernel points with a neighbour
    within σ (their influence is not 0) and the offsets' RMS in σ."""
    net.eval()
    with torch.no_grad():
        net(batch, None)
    alive = [
        f"{float((m.min_d2 < m.KP_extent**2).float().mean()):.2f}/"
        f"{float(m.offset_features.pow(2).mean().sqrt()):.2f}"
        for m in _deformable(net)
    ]
    print(name, "deformable KPConvs, kernel points in reach / offset RMS (σ):", alive)


def rel(a, b):
    return float(np.abs(a.numpy() - b.numpy()).max() / np.abs(b.numpy()).max())


def quantise(t):
    """Values on a 15-level grid of a power-of-two step (exact in float32): the codes -7…7 and
    the step. Stored two codes a byte (`pack4`): this 256 × (64·D) weight is most of the file."""
    step = 2.0 ** np.ceil(np.log2(float(t.abs().max()) / 7))
    q = torch.round(t / step).clamp(-7, 7)
    return q.to(torch.int8).numpy(), np.float32(step)


def pack4(q):
    """int8 codes -7…7 (even count) → uint8, high nibble first, each code + 8."""
    u = (q.reshape(-1) + 8).astype(np.uint8)
    return (u[0::2] << 4) | u[1::2]


def variant(name, ffd, in_feat, seed, out_dir, store):
    rng = np.random.default_rng(seed)
    torch.manual_seed(seed)
    np.random.seed(seed)  # noqa: NPY002 - their grid rotations draw from it
    cfg = GoldenConfig()
    cfg.first_features_dim = ffd
    cfg.in_features_dim = in_feat
    clouds = [
        make_cloud(rng, np.array([0.2, 0.3, 0.8]), 0.85, 30000),
        make_cloud(rng, np.array([-0.3, -0.5, 1.0]), 0.7, 24000),
    ]
    arrays, batch = make_batch(cfg, clouds)
    seg = KPFCNN(cfg, LABELS, [0])
    randomise_constants(seg, rng)
    tame_offsets(seg, batch)
    settle(seg, batch, rng)
    report_offsets(seg, batch, name)
    reg = PRNet(cfg)
    with torch.no_grad():
        for n, t in reg.state_dict().items():
            if n.endswith("batch_norm.bias"):
                t.copy_(torch.from_numpy(rng.normal(0, 0.1, t.shape)).float())
        q, step = quantise(reg.vlad_layer.FC_2.weight.data)
        reg.vlad_layer.FC_2.weight.data.copy_(torch.from_numpy(q.astype(np.float32) * step))
    reg.eval()
    with torch.no_grad():
        logits = seg(batch, cfg)
        taps = seg.inter_encoder_features(batch)
        desc = []
        starts = [np.r_[0, np.cumsum(arrays[f"lengths{lv}"])] for lv in range(5)]
        for b in range(2):
            per = [taps[lv][starts[lv][b] : starts[lv][b + 1]] for lv in range(5)]
            desc.append(reg(per))
        desc = torch.cat(desc)
    # The same networks and batch in float64: what float32 rounding alone moves (docs).
    seg64, reg64 = copy.deepcopy(seg).double(), copy.deepcopy(reg).double()
    b64 = copy.copy(batch)
    b64.points = [p.double() for p in batch.points]
    b64.features = batch.features.double()
    with torch.no_grad():
        logits64 = seg64(b64, cfg)
        taps64 = seg64.inter_encoder_features(b64)
        desc64 = []
        for b in range(2):
            per = [taps64[lv][starts[lv][b] : starts[lv][b + 1]] for lv in range(5)]
            desc64.append(reg64(per))
        desc64 = torch.cat(desc64)
    store[f"{name}/out64d/logits"] = (logits64.numpy() - logits.numpy()).astype(np.float32)
    for lv, t in enumerate(taps64):
        store[f"{name}/out64d/tap{lv}"] = (t.numpy() - taps[lv].numpy()).astype(np.float32)
    store[f"{name}/out64d/descriptor"] = (desc64.numpy() - desc.numpy()).astype(np.float32)
    print(
        name,
        "float32 vs float64 (authors' own):",
        f"logits {rel(logits, logits64):.2e}",
        "taps",
        [f"{rel(taps[lv], taps64[lv]):.2e}" for lv in range(5)],
        f"desc {rel(desc, desc64):.2e}",
    )
    print(
        name,
        "points per level",
        [len(arrays[f"points{lv}"]) for lv in range(5)],
        "widths",
        [arrays[f"neighbors{lv}"].shape[1] for lv in range(5)],
        "logits",
        tuple(logits.shape),
        "desc",
        tuple(desc.shape),
    )
    for k, v in seg.state_dict().items():
        store[f"{name}/s1/{k}"] = v.numpy()
    for k, v in reg.state_dict().items():
        if k == "vlad_layer.FC_2.weight":
            store[f"{name}/s2/{k}@int4"] = pack4(q)
            store[f"{name}/s2/{k}@shape"] = np.array(q.shape, np.int64)
            store[f"{name}/s2/{k}@step"] = step
        else:
            store[f"{name}/s2/{k}"] = v.numpy()
    for k, v in arrays.items():
        v = np.asarray(v)
        store[f"{name}/batch/{k}"] = (
            v.astype(np.int16 if v.max(initial=0) < 2**15 else np.int32)
            if v.dtype.kind == "i"
            else v
        )
    store[f"{name}/out/logits"] = logits.numpy()
    for lv, t in enumerate(taps):
        store[f"{name}/out/tap{lv}"] = t.numpy()
    store[f"{name}/out/descriptor"] = desc.numpy()

    # The two logs as the authors' scripts leave them.
    s1_dir = os.path.join(out_dir, "results", f"Log_golden_{name}")
    s2_dir = os.path.join(out_dir, "results", f"Recog_Log_golden_{name}")
    for d in (s1_dir, s2_dir):
        os.makedirs(os.path.join(d, "checkpoints"), exist_ok=True)
    cfg.saving_path = s1_dir
    cfg.KPlog = ""
    cfg.save()
    opt1 = torch.optim.SGD(seg.parameters(), lr=1e-2, momentum=0.98, weight_decay=1e-3)
    torch.save(
        {
            "epoch": 500,
            "model_state_dict": seg.state_dict(),
            "optimizer_state_dict": opt1.state_dict(),
            "saving_path": s1_dir,
        },
        os.path.join(s1_dir, "checkpoints", "chkp_0500.tar"),
    )
    cfg.saving_path = s2_dir
    cfg.KPlog = f"results/Log_golden_{name}/checkpoints/chkp_0500.tar"
    cfg.save()
    opt2 = torch.optim.Adam(reg.parameters(), lr=1e-4, weight_decay=1e-3)
    torch.save(
        {
            "epoch": 60,
            "model_state_dict": reg.state_dict(),
            "optimizer_state_dict": opt2.state_dict(),
            "saving_path": s2_dir,
        },
        os.path.join(s2_dir, "checkpoints", "current_chkp.tar"),
    )
    for tag, d in (("s1", s1_dir), ("s2", s2_dir)):
        with open(os.path.join(d, "parameters.txt")) as f:
            store[f"{name}/parameters_{tag}"] = np.array(f.read())


def main():
    out_dir = os.path.abspath(sys.argv[1])
    os.makedirs(out_dir, exist_ok=True)
    store = OrderedDict()
    variant("colour", 8, 4, 20220526, out_dir, store)
    variant("nocolour", 4, 1, 20220527, out_dir, store)
    store["meta/torch"] = np.array(torch.__version__)
    store["meta/numpy"] = np.array(np.__version__)
    path = os.path.join(out_dir, "authors_golden.npz")
    np.savez_compressed(path, **store)
    print(path, os.path.getsize(path), "bytes")


if __name__ == "__main__":
    main()
