"""CGiS-Net (frozen encoder + place head) as a describer: invariances, freezing, checkpoints."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from cgisnet.data.inputs import InputConfig, InputPipeline
from cgisnet.io.cloud import Cloud
from cgisnet.io.errors import FormatError
from cgisnet.methods.cgisnet.checkpoint import place_checkpoint_fields
from cgisnet.methods.cgisnet.describer import PlaceDescriber, load_place_describer
from cgisnet.methods.cgisnet.network import CGiSNet, make_head
from cgisnet.methods.cgisnet.place_head import PlaceHeadConfig
from cgisnet.models import KPFCNN, preset
from cgisnet.models.checkpoint import save_checkpoint
from cgisnet.retrieval.describer import Describer


def room_cloud(seed: int, n: int = 900) -> Cloud:
    """Points on a floor and two walls with a box, coloured by height (a 4 cm-ish indoor cloud)."""
    rng = np.random.default_rng(seed)
    parts = [
        np.c_[rng.uniform(-1.5, 1.5, n), np.full(n, 1.0), rng.uniform(0, 3, n)],
        np.c_[rng.uniform(-1.5, 1.5, n // 2), rng.uniform(-1, 1, n // 2), np.full(n // 2, 3.0)],
        np.c_[
            np.full(n // 3, -1.5 + seed % 3 * 0.4),
            rng.uniform(-1, 1, n // 3),
            rng.uniform(0, 3, n // 3),
        ],
    ]
    xyz = np.concatenate(parts).astype(np.float32)
    xyz -= xyz.mean(axis=0)
    rgb = np.clip((xyz[:, 1:2] + 1.5) * 80 + rng.integers(0, 40, (len(xyz), 3)), 0, 255)
    return Cloud(xyz=xyz, rgb=rgb.astype(np.uint8), label=np.zeros(len(xyz), np.int32))


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def describer(one_torch_thread) -> PlaceDescriber:
    cfg = preset("small", neighbor_limits=(20, 20, 20, 20, 20))
    kpfcnn = KPFCNN(cfg)
    head = make_head(PlaceHeadConfig(num_clusters=8).with_level_dims(kpfcnn.encoder.level_dims), 0)
    pipeline = InputPipeline(InputConfig(max_points=800), grid_m=0.08, source_grid_m=0.04)
    return PlaceDescriber(CGiSNet(kpfcnn, head), pipeline, "test")


def test_describer_contract_unit_norm_and_determinism(describer):
    clouds = [room_cloud(s) for s in range(3)]
    x = describer.describe(clouds, ["a/0", "a/15", "b/0"])
    assert isinstance(describer, Describer)
    assert x.shape == (3, describer.dim) and x.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(x, axis=1), 1.0, atol=1e-5)
    np.testing.assert_array_equal(x, describer.describe(clouds, ["a/0", "a/15", "b/0"]))
    assert describer.config()["input_config"]["max_points"] == 800
    assert not np.allclose(x[0], x[1])


def test_order_and_batch_invariance(describer):
    clouds = [room_cloud(s) for s in range(4)]
    keys = [f"s/{i}" for i in range(4)]
    together = describer.describe(clouds, keys)
    alone = np.concatenate(
        [describer.describe([c], [k]) for c, k in zip(clouds, keys, strict=True)]
    )
    np.testing.assert_allclose(together, alone, atol=2e-6)
    rng = np.random.default_rng(0)
    perm = rng.permutation(len(clouds[2].xyz))
    shuffled = Cloud(xyz=clouds[2].xyz[perm], rgb=clouds[2].rgb[perm], label=clouds[2].label[perm])
    np.testing.assert_allclose(describer.describe([shuffled], [keys[2]])[0], together[2], atol=2e-6)
    reordered = describer.describe(clouds[::-1], keys[::-1])[::-1]
    np.testing.assert_allclose(reordered, together, atol=2e-6)


def test_point_cap_seeded_by_key():
    cloud = room_cloud(1)
    pipeline = InputPipeline(InputConfig(max_points=500), 0.04, 0.04)
    a1 = pipeline.place_input(cloud, "k/1")
    assert len(a1.xyz) == 500 and a1.features.shape == (500, 4)
    np.testing.assert_array_equal(a1.xyz, pipeline.place_input(cloud, "k/1").xyz)
    assert not np.array_equal(a1.xyz, pipeline.place_input(cloud, "k/2").xyz)
    no_key = pipeline.place_input(cloud)  # content-seeded: still deterministic
    np.testing.assert_array_equal(no_key.xyz, pipeline.place_input(cloud).xyz)
    grey = InputPipeline(InputConfig(use_colour=False, max_points=None), 0.04, 0.04)
    grey_in = grey.place_input(cloud)
    assert grey_in.features.shape == (len(cloud.xyz), 1) and np.all(grey_in.features == 1)
    coarse = InputPipeline(InputConfig(max_points=None), 0.16, 0.04).place_input(cloud)
    assert len(coarse.xyz) < len(cloud.xyz)


def test_encoder_frozen_in_eval_mode(describer):
    net = describer.net
    net.train()
    assert not net.encoder.training and net.head.training
    assert all(not p.requires_grad for p in net.encoder.parameters())
    batch = describer.batch([room_cloud(0), room_cloud(1)], ["x/0", "x/1"])
    before = {k: v.clone() for k, v in net.encoder.state_dict().items()}
    out = net(batch)
    out.sum().backward()
    assert all(p.grad is None for p in net.encoder.parameters())
    assert any(p.grad is not None for p in net.head.parameters())
    for k, v in net.encoder.state_dict().items():
        assert torch.equal(v, before[k]), k
    net.head.zero_grad(set_to_none=True)
    net.eval()


def test_load_place_describer_round_trip(describer, tmp_path):
    fields = place_checkpoint_fields(describer.net, describer.pipeline, describer.name)
    path = save_checkpoint(tmp_path / "best.pt", {**fields, "epoch": 3})
    loaded = load_place_describer(path, device="cpu")
    clouds = [room_cloud(5), room_cloud(6)]
    np.testing.assert_array_equal(
        loaded.describe(clouds, ["q/0", "q/1"]), describer.describe(clouds, ["q/0", "q/1"])
    )
    assert loaded.name == "test" and loaded.dim == describer.dim
    assert loaded.config() == describer.config()
    save_checkpoint(tmp_path / "stage1.pt", {"model": {}, "kpconv_config": {}})
    with pytest.raises(FormatError, match="stage-2"):
        load_place_describer(tmp_path / "stage1.pt", device="cpu")


def test_mismatched_inputs_are_refused():
    kpfcnn = KPFCNN(preset("small"))
    head = make_head(PlaceHeadConfig().with_level_dims(kpfcnn.encoder.level_dims), 0)
    grey = InputPipeline(InputConfig(use_colour=False), 0.08, 0.04)
    with pytest.raises(ValueError, match="input features"):
        PlaceDescriber(CGiSNet(kpfcnn, head), grey, "x")
    paper = PlaceHeadConfig(level_dims=(64, 128, 256, 512, 1024))
    with pytest.raises(ValueError, match="channels"):
        CGiSNet(kpfcnn, make_head(paper, 0))
    with pytest.raises(ValueError, match="do not exist"):
        PlaceHeadConfig(levels=(0, 7)).with_level_dims(kpfcnn.encoder.level_dims)


def test_every_checkpoint_kind_names_one_method_and_is_the_kind_its_module_writes():
    """`load_describer` dispatches on a checkpoint's kind through the registry: every kind a
    module writes is registered once, by the method whose module writes it."""
    from cgisnet.methods.cgisnet.checkpoint import PLACE_CHECKPOINT_KIND
    from cgisnet.methods.dh3d.network import DH3D_KIND
    from cgisnet.methods.minkloc3d.describer import MINKLOC3D_KIND
    from cgisnet.methods.netvlad.describer import IMAGE_NETVLAD_KIND
    from cgisnet.methods.pointnetvlad.network import POINTNETVLAD_KIND
    from cgisnet.methods.registry import METHODS, method_of_kind
    from cgisnet.methods.sift_bow.files import FORMAT

    written = {
        PLACE_CHECKPOINT_KIND: "cgisnet",
        IMAGE_NETVLAD_KIND: "netvlad",
        POINTNETVLAD_KIND: "pointnetvlad",
        DH3D_KIND: "dh3d",
        MINKLOC3D_KIND: "minkloc3d",
        FORMAT: "sift_bow",
    }
    kinds = [k for m in METHODS.values() for k in m.kinds]
    assert sorted(kinds) == sorted(written)  # each kind once
    for kind, name in written.items():
        assert method_of_kind(kind, "x.pt").name == name
    with pytest.raises(FormatError, match="kind"):
        method_of_kind("cgisnet.other/1", "x.pt")
