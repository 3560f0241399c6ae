"""results.json: the evaluation glue, determinism of the file, validation on read."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

from cgisnet.io.artifacts import EVAL_FORMAT, GroundTruth
from cgisnet.io.errors import FormatError, InputError
from cgisnet.io.manifest import Keyframe
from cgisnet.retrieval.evaluate import ProtocolConfig, evaluate_descriptors
from cgisnet.retrieval.results import (
    VOLATILE_KEYS,
    read_results,
    results_bytes,
    stable_part,
    write_results,
)
from cgisnet.scannetpr.ground_truth import greedy_database, is_correct


def synthetic_split(seed=0, n=240, scans=4):
    """Keyframes walking through a few scans, descriptors that drift with the position."""
    rng = np.random.default_rng(seed)
    scan = np.repeat(np.arange(scans), n // scans)
    centroids = np.concatenate(
        [np.cumsum(rng.normal(0, 0.6, (n // scans, 3)), 0) for _ in range(scans)]
    )
    keyframes = [
        Keyframe(
            id=f"scene{s:04d}_00/{15 * k}",
            split="test",
            scene=f"scene{s:04d}",
            scan=f"scene{s:04d}_00",
            frame=15 * k,
            index=k,
            cloud=f"clouds/scene{s:04d}_00/{15 * k:06d}.ply",
            centroid_world=c,
            camera_centre=c,
            pose=np.eye(4),
            num_points=100,
            recipe="official",
        )
        for k, (s, c) in enumerate(zip(scan, centroids, strict=True))
    ]
    place = np.concatenate([centroids, 5.0 * scan[:, None]], axis=1)  # scans apart in "place"
    x = np.concatenate([place, rng.normal(0, 0.8, (n, 28))], axis=1).astype(np.float32)
    return keyframes, x / np.linalg.norm(x, axis=1, keepdims=True)


def truth_of(keyframes, database_ids=None) -> GroundTruth:
    """The ground truth the builder would write: the greedy database (or the given one) and each
    query's true matches by the builder's rule."""
    scans = [kf.scan for kf in keyframes]
    cent = np.array([kf.centroid_world for kf in keyframes])
    if database_ids is None:
        db = greedy_database(scans, cent, 3.0).tolist()
    else:
        db = [i for i, kf in enumerate(keyframes) if kf.id in set(database_ids)]
    q = [i for i in range(len(keyframes)) if i not in set(db)]
    ok = is_correct([scans[i] for i in q], cent[q], [scans[j] for j in db], cent[db], 3.0)
    queries = [
        {"id": keyframes[i].id, "matches": [keyframes[db[j]].id for j in np.flatnonzero(row)]}
        for i, row in zip(q, ok, strict=True)
    ]
    database = [keyframes[i].id for i in db] if database_ids is None else list(database_ids)
    doc = {"format": EVAL_FORMAT, "split": "test", "database_m": 3.0, "success_m": 3.0,
           "database": database, "queries": queries}  # fmt: skip
    return GroundTruth.from_doc(doc)


def run(x, keyframes, tmp_path, name, database_ids=None, **kw):
    r = evaluate_descriptors(
        x,
        keyframes,
        truth_of(keyframes, database_ids),
        method="cgisnet",
        dataset={"root": str(tmp_path / "data"), "split": "test"},
        descriptor_seconds=1.5,
        config={"model": {"descriptor_dim": 32}, "seed": 0},
        **kw,
    )
    return write_results(tmp_path / name, r)


def test_evaluate_twice_gives_identical_numbers(tmp_path):
    keyframes, x = synthetic_split()
    a = run(x, keyframes, tmp_path, "a.json")
    b = run(x.copy(), keyframes, tmp_path, "b.json")
    ra, rb = read_results(a), read_results(b)
    assert results_bytes(stable_part(ra)) == results_bytes(stable_part(rb))
    for key in VOLATILE_KEYS:
        assert key in ra
    assert ra["machine"]["cpu"] and ra["machine"]["torch_cpu_capability"]
    text = a.read_text()
    assert json.loads(text) == ra and text == results_bytes(ra).decode()  # sorted, fixed format


def test_results_content_follows_the_protocol(tmp_path):
    keyframes, x = synthetic_split()
    r = read_results(run(x, keyframes, tmp_path, "r.json"))
    db = truth_of(keyframes).database
    assert r["dataset"]["database"] == len(db)
    assert r["dataset"]["queries"] == len(keyframes) - len(db) == len(r["queries"])
    assert sorted(r["recall_at_k"], key=int) == ["1", "2", "3", "5", "10", "25"]
    recalls = [r["recall_at_k"][k] for k in ("1", "2", "3", "5", "10", "25")]
    assert recalls == sorted(recalls) and recalls[0] > 0.2  # descriptors carry the place here
    assert set(r["per_scene"]) == {f"scene{s:04d}" for s in range(4)}
    assert r["protocol"]["factory"] == "Flat" and r["protocol"]["metric"] == "l2"
    assert r["config"]["model"]["descriptor_dim"] == 32
    assert r["timing"]["descriptor_s_per_query"] == pytest.approx(1.5 / len(keyframes), abs=1e-6)
    assert r["timing"]["search_s_per_query"] > 0 and r["memory"]["peak_rss_mib"] > 10
    assert r["keyframes"][keyframes[0].id]["database"] is True
    assert r["protocol"]["success_m"] == 3.0 and r["protocol"]["database_m"] == 3.0
    q = r["queries"][0]
    assert len(q["retrieved"]) == 10 and q["success"][0] == (q["first_correct_rank"] == 1)
    hits = [qq["first_correct_rank"] == 1 for qq in r["queries"]]
    assert np.mean(hits) == pytest.approx(r["recall_at_k"]["1"], abs=1e-6)


def test_given_database_ids_and_ivf_factory(tmp_path):
    keyframes, x = synthetic_split()
    ids = [keyframes[i].id for i in range(0, 240, 10)]
    cfg = ProtocolConfig(ks=(1, 3), factory="IVF4,Flat", search_parameters="nprobe=4")
    r = read_results(run(x, keyframes, tmp_path, "r.json", cfg=cfg, database_ids=ids))
    assert r["dataset"]["database"] == 24 and r["protocol"]["search_parameters"] == "nprobe=4"
    flat = read_results(
        run(x, keyframes, tmp_path, "f.json", cfg=ProtocolConfig(ks=(1, 3)), database_ids=ids)
    )
    assert r["recall_at_k"] == flat["recall_at_k"]  # nprobe = all lists: exact
    with pytest.raises(InputError, match="not keyframes"):
        run(x, keyframes, tmp_path, "x.json", database_ids=["nope/1"])


def test_checkpoint_is_hashed(tmp_path):
    keyframes, x = synthetic_split(n=40)
    ckpt = tmp_path / "model.pt"
    ckpt.write_bytes(b"weights")
    r = read_results(run(x, keyframes, tmp_path, "r.json", checkpoint=ckpt))
    assert r["checkpoint"]["path"].endswith("model.pt")
    assert r["checkpoint"]["sha256"] == hashlib.sha256(b"weights").hexdigest()


@pytest.mark.parametrize(
    "edit, field",
    [
        (lambda r: r.pop("recall_at_k"), "recall_at_k"),
        (lambda r: r.update(format="other/1"), "format"),
        (lambda r: r["recall_at_k"].update({"1": 1.5}), "recall_at_k.1"),
        (lambda r: r["queries"].pop(), "queries"),
        (lambda r: r["queries"][0]["success"].pop(), r"queries\[0\]"),
        (lambda r: r["queries"][1].update(retrieved=["ghost/1"] * 10), r"queries\[1\]"),
    ],
)
def test_malformed_results_name_the_field(tmp_path, edit, field):
    keyframes, x = synthetic_split(n=80)
    path = run(x, keyframes, tmp_path, "r.json")
    r = json.loads(path.read_text())
    edit(r)
    path.write_text(json.dumps(r))
    with pytest.raises(FormatError, match=f"r.json: {field}"):
        read_results(path)


def test_truncated_results_file(tmp_path):
    keyframes, x = synthetic_split(n=80)
    path = run(x, keyframes, tmp_path, "r.json")
    path.write_text(path.read_text()[:200])
    with pytest.raises(FormatError, match="valid JSON"):
        read_results(path)


def test_top1_failures_counts_each_kind_once():
    from cgisnet.retrieval.results import top1_failures

    kf = {
        "a/0": {"scan": "a_00", "scene": "a"},
        "a/9": {"scan": "a_00", "scene": "a"},
        "r/0": {"scan": "a_01", "scene": "a"},
        "b/0": {"scan": "b_00", "scene": "b"},
    }

    def q(retrieved, success, answerable=True):
        return {
            "id": "a/0",
            "retrieved": [retrieved],
            "success": [success],
            "answerable": answerable,
        }

    results = {"keyframes": kf, "queries": [
        q("a/9", True), q("a/9", False), q("r/0", False), q("r/0", False),
        q("b/0", False), q("b/0", False, answerable=False),
    ]}  # fmt: skip
    assert top1_failures(results) == {"too_far": 1, "rescan": 2, "other_scene": 1}
