"""`cgisnet import-checkpoint` on the authors' files: the converted networks compute what the
authors' KPFCNN and PRNet computed on the golden batch (both stages, with and without colour),
a single perturbed parameter shows, and a checkpoint that would run code is refused.

Errors are max |ours − theirs| / max |theirs| per output. The reference is the authors' network
on the golden batch computed exactly (their float64 run): ours in float32 within 1e-5 of it, ours
in float64 within 1e-11 of it (measured ~1e-13: the same arithmetic on the same weights). Their own
float32 run is up to 7e-6 from it too (rounding, amplified through 14 blocks), so float32 against
float32 is printed, not asserted at 1e-5 (docs/authors-files.md).
"""

from __future__ import annotations

import importlib.util
import os
import shutil
from pathlib import Path

import pytest
import torch

from cgisnet.cli import main
from cgisnet.io.errors import FormatError, MissingInputError
from cgisnet.methods.cgisnet import authors
from cgisnet.methods.cgisnet.authors_import import import_checkpoint
from cgisnet.methods.cgisnet.checkpoint import load_cgisnet
from cgisnet.models.checkpoint import load_kpfcnn
from cgisnet.models.segmentation import KPFCNN


def _load_helper():
    """tests/models/authors_golden.py, by path (tests have no packages)."""
    path = Path(__file__).with_name("authors_golden.py")
    spec = importlib.util.spec_from_file_location("cgisnet_tests_authors_golden", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


G = _load_helper()
LEVELS, VARIANTS = G.LEVELS, G.VARIANTS
authors_state, expected, golden = G.authors_state, G.expected, G.golden
golden_batch, relative_error, write_authors_logs = (
    G.golden_batch,
    G.relative_error,
    G.write_authors_logs,
)

pytestmark = pytest.mark.usefixtures("one_torch_thread")
FLOAT32_TOL, FLOAT64_TOL = 1e-5, 1e-11


def _outputs(model, net, batch) -> dict[str, torch.Tensor]:
    with torch.no_grad():
        taps = model.encode(batch)
        out = {"logits": model(batch), "descriptor": net(batch)}
    return {**out, **{f"tap{lvl}": taps[lvl] for lvl in range(LEVELS)}}


def _errors(got, want) -> dict[str, float]:
    return {k: relative_error(got[k], want[k]) for k in want}


@pytest.fixture(scope="module", params=VARIANTS)
def converted(request, tmp_path_factory):
    """(variant, stage-1 checkpoint, stage-2 checkpoint), converted by the command."""
    root = tmp_path_factory.mktemp(f"authors_{request.param}")
    s1_log, s2_log = write_authors_logs(root, request.param)
    assert main(["import-checkpoint", str(s1_log), "--out", str(root / "s1.pt")]) == 0
    s2_file = s2_log / "checkpoints" / "current_chkp.tar"
    assert main(["import-checkpoint", str(s2_file), "--out", str(root / "s2.pt")]) == 0
    return request.param, root / "s1.pt", root / "s2.pt"


def test_the_converted_networks_reproduce_the_authors_outputs(converted, capsys):
    variant, s1, s2 = converted
    model, cfg, state = load_kpfcnn(s1)
    net, pipeline, name = load_cgisnet(s2)
    assert cfg.in_features_dim == (4 if variant == "colour" else 1)
    assert pipeline.config.use_colour == (variant == "colour")
    assert pipeline.config.max_points == 9000 and name == "CGiS-Net (authors' weights)"
    assert state["imported_from"]["epoch"] == 500 and state["imported_from"]["stage"] == 1
    exact = expected(variant, True)  # the authors' network and batch, run in float64
    ours32 = _outputs(model, net, golden_batch(variant))
    f32 = _errors(ours32, exact)
    f32_vs_f32 = _errors(ours32, expected(variant))
    theirs_rounding = {k: relative_error(v, exact[k]) for k, v in expected(variant).items()}
    f64 = _errors(_outputs(model.double(), net.double(), golden_batch(variant, True)), exact)
    with capsys.disabled():
        for what, errors in (
            ("ours float32 vs theirs exact", f32),
            ("ours float64 vs theirs float64", f64),
            ("ours float32 vs theirs float32", f32_vs_f32),
            ("theirs float32 vs theirs exact", theirs_rounding),
        ):
            print(f"\n{variant}: {what}: " + ", ".join(f"{k} {v:.1e}" for k, v in errors.items()))
    assert max(f32.values()) <= FLOAT32_TOL, f32
    assert max(f64.values()) <= FLOAT64_TOL, f64


def _perturbed(state: dict[str, torch.Tensor], name: str) -> dict[str, torch.Tensor]:
    """`state` with the tensor `name` moved by noise of ~0.2 of its largest value (every element:
    some of a KPConv's kernel points reach no neighbour of the tiny golden batch's last level,
    so a single element of theirs can be one the batch never reads)."""
    out = dict(state)
    t = state[name]
    gen = torch.Generator().manual_seed(len(name))
    scale = 0.2 * float(t.abs().max()) + 0.02
    out[name] = t + scale * torch.randn(t.shape, generator=gen, dtype=torch.float64).to(t.dtype)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("variant", VARIANTS)
def test_every_single_perturbed_parameter_shows_in_the_outputs(variant, tmp_path):
    """Each tensor of both state dicts in turn (BatchNorm's step counter aside, which eval mode
    never reads): moved, converted again, and some output moves past the tolerance."""
    s1_log, s2_log = write_authors_logs(tmp_path, variant)
    cfg1 = authors.parse_parameters((s1_log / "parameters.txt").read_text())
    state1, state2 = authors_state(variant, 1), authors_state(variant, 2)
    model = KPFCNN(authors.kpconv_config(cfg1, 20)).double().eval()
    batch, want = golden_batch(variant, True), expected(variant, True)
    net = load_cgisnet(_convert(tmp_path, s2_log))[0].double()
    taps = net.encode(batch)
    unseen = []
    for name in (n for n in state1 if not n.endswith("num_batches_tracked")):
        model.load_state_dict(authors.stage1_names(_perturbed(state1, name)))
        with torch.no_grad():
            got = {
                "logits": model(batch),
                **{f"tap{i}": t for i, t in enumerate(model.encode(batch))},
            }
        if max(relative_error(got[k], want[k]) for k in got) <= FLOAT32_TOL:
            unseen.append(name)
    for name in state2:
        net.head.load_state_dict(authors.stage2_names(_perturbed(state2, name)))
        with torch.no_grad():
            desc = net.head(taps, batch.lengths)
        if relative_error(desc, want["descriptor"]) <= FLOAT32_TOL:
            unseen.append(name)
    assert not unseen, f"perturbing these changed no output: {unseen}"
    assert len(state1) > 100 and len(state2) == 13


def _convert(tmp_path, s2_log):
    out = tmp_path / "s2.pt"
    import_checkpoint(s2_log, out)
    return out


class _RunsCode:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


def test_a_checkpoint_that_would_run_code_is_refused_without_running_it(tmp_path):
    s1_log, _ = write_authors_logs(tmp_path, "nocolour")
    marker = tmp_path / "ran"
    path = s1_log / "checkpoints" / "chkp_0500.tar"
    torch.save(
        {"epoch": 1, "model_state_dict": authors_state("nocolour", 1), "x": _RunsCode(marker)},
        path,
    )
    with pytest.raises(FormatError, match=r"chkp_0500\.tar: pickle: .*(posix|os)\.system.*refused"):
        import_checkpoint(path, tmp_path / "out.pt")
    assert not marker.exists() and not (tmp_path / "out.pt").exists()


def test_a_stage2_log_without_its_stage1_says_what_and_how(tmp_path):
    s1_log, s2_log = write_authors_logs(tmp_path / "a", "colour")
    moved = tmp_path / "elsewhere" / s1_log.name
    shutil.move(s1_log, moved)
    with pytest.raises(MissingInputError, match=r"KPlog = results/Log_golden_colour.*--stage1"):
        import_checkpoint(s2_log, tmp_path / "s2.pt")
    done = import_checkpoint(s2_log, tmp_path / "s2.pt", stage1=moved)
    assert done["stage"] == 2 and done["stage1"].parent.parent == moved
    (moved / "parameters.txt").unlink()
    with pytest.raises(MissingInputError, match=r"no parameters\.txt beside it"):
        import_checkpoint(moved, tmp_path / "s1.pt")


def test_what_cgisnet_cannot_compute_is_refused_by_name(tmp_path):
    text = str(golden()["colour/parameters_s1"])
    with pytest.raises(FormatError, match="KP_influence: expected 'linear'"):
        authors.kpconv_config(authors.parse_parameters(text.replace("= linear", "= gaussian")), 20)
    arch = text.replace("nearest_upsample unary\n", "nearest_upsample global_average\n")
    with pytest.raises(FormatError, match="global_average"):
        authors.parse_parameters(arch)
    s1_log, _ = write_authors_logs(tmp_path, "colour")
    (s1_log / "parameters.txt").write_text(
        text.replace("first_features_dim = 8", "first_features_dim = 16")
    )
    with pytest.raises(
        FormatError, match=r"model_state_dict: expected the KPFCNN its parameters\.txt"
    ):
        import_checkpoint(s1_log, tmp_path / "s1.pt")


def test_the_release_neighbour_limits_are_taken_from_its_pickle(tmp_path):
    """neighbors_limits.pkl as the official calibration writes it (`pickle.dump` of a dict
    keyed by sampler, max_in_p, dl and radius; NumPy integers as values)."""
    import pickle

    import numpy as np

    _, s2_log = write_authors_logs(tmp_path, "colour")
    radii = {0: 2.5, 1: 2.5, 2: 6.0, 3: 6.0, 4: 6.0}
    table = {
        f"random_9000_{0.04 * 2**i:.3f}_{0.04 * 2**i * r:.3f}": np.int64(20 + i)
        for i, r in radii.items()
    }
    table["random_1.000_0.040_1_9000"] = 12345.0  # a batch limit beside them, ignored
    pkl = tmp_path / "neighbors_limits.pkl"
    pkl.write_bytes(pickle.dumps(table))
    done = import_checkpoint(s2_log, tmp_path / "s2.pt", neighbor_limits=pkl)
    assert done["kpconv_config"].neighbor_limits == (20, 21, 22, 23, 24)
    net = load_cgisnet(tmp_path / "s2.pt")[0]
    assert net.kpconv_cfg.neighbor_limits == (20, 21, 22, 23, 24)
    del table["random_9000_0.640_3.840"]
    pkl.write_bytes(pickle.dumps(table))
    with pytest.raises(FormatError, match=r"random_9000_0\.640_3\.840"):
        import_checkpoint(s2_log, tmp_path / "s3.pt", neighbor_limits=pkl)
