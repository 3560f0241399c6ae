"""What the place database asks of faiss besides the index itself: the metrics, whether a
factory string builds, the polysemous-training switch, and faiss's reason for an error."""

from __future__ import annotations

import faiss

from cgisnet.io.errors import ConfigError

METRICS = {"l2": faiss.METRIC_L2, "ip": faiss.METRIC_INNER_PRODUCT}


def faiss_reason(exc: BaseException) -> str:
    """The why of a faiss error ("Error in … at file:line: why")."""
    return str(exc).strip().rsplit(":", 1)[-1].strip()[:200]


FACTORY_PROBE_DIMS = (256, 5040)
"""Dimensions a factory string is tried at before the descriptors' own is known (5040 = 7!: most
sub-quantiser counts divide one of them)."""


def check_factory(factory: str, metric: str = "l2", dim: int | None = None) -> None:
    """Refuse a faiss index factory string faiss cannot build (at `dim`, or at any of
    FACTORY_PROBE_DIMS when the dimension is not known yet): a ConfigError naming `factory`."""
    reason = "not a string"
    for d in (dim,) if dim is not None else FACTORY_PROBE_DIMS:
        if not isinstance(factory, str) or not factory.strip():
            break
        try:
            faiss.index_factory(int(d), factory, METRICS.get(metric, faiss.METRIC_L2))
            return
        except (RuntimeError, MemoryError) as exc:  # faiss: "Error in … at …: why"
            reason = faiss_reason(exc)
    where = f" for {dim}-d descriptors" if dim is not None else ""
    raise ConfigError(
        f"factory {factory!r}: expected a faiss index factory string{where}, {reason}"
    )


def set_polysemous_training(index, enabled: bool) -> None:
    """Set `do_polysemous_training` on the PQ index inside `index`, wherever it sits."""
    candidates = [faiss.downcast_index(index)]
    try:
        candidates.append(faiss.extract_index_ivf(index))
    except RuntimeError:  # not an IVF index
        pass
    for candidate in candidates:
        if hasattr(candidate, "do_polysemous_training"):
            candidate.do_polysemous_training = enabled
