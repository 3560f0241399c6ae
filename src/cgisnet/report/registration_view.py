"""The registration of a query, drawn: the query cloud (orange) over the database cloud (blue),
seen from above (the camera frame's x–z plane), before (each cloud in its own frame) and after
the registration re-ranking found; what the HTML failure browser shows for a failure and a
success."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from cgisnet.io.cloud import read_cloud_ply

log = logging.getLogger(__name__)


def _top_down(ax, query: np.ndarray, target: np.ndarray, title: str) -> None:
    ax.scatter(target[:, 0], target[:, 2], s=1, c="#1f5fbf", alpha=0.5, linewidths=0)
    ax.scatter(query[:, 0], query[:, 2], s=1, c="#f28e1c", alpha=0.5, linewidths=0)
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=8)
    ax.set_xticks([])
    ax.set_yticks([])


def write_registration_view(
    query_ply: Path, target_ply: Path, transform: list | None, png: Path, caption: str
) -> Path:
    """A PNG of the two clouds before and after `transform` (query cloud → database cloud;
    None: no pose, drawn before only)."""
    q = read_cloud_ply(query_ply).xyz.astype(np.float64)
    t = read_cloud_ply(target_ply).xyz.astype(np.float64)
    step_q, step_t = max(1, len(q) // 4000), max(1, len(t) // 4000)
    q, t = q[::step_q], t[::step_t]
    fig = Figure(figsize=(6, 3), dpi=100)
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 2)
    _top_down(axes[0], q, t, "before (own frames)")
    if transform is None:
        axes[1].text(0.5, 0.5, "no pose", ha="center", va="center")
        axes[1].set_axis_off()
    else:
        m = np.asarray(transform, np.float64)
        _top_down(axes[1], q @ m[:3, :3].T + m[:3, 3], t, "after registration")
    fig.suptitle(caption, fontsize=8)
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    tmp = png.with_name(f".{png.name}.tmp")
    fig.savefig(tmp, format="png")
    tmp.replace(png)
    return png


def registration_section(results: dict, out_dir: Path, cloud_of) -> str:
    """HTML of one re-ranked failure and one success with their registration views (empty when
    the run was not re-ranked); `cloud_of(id)` is a keyframe's cloud path or None."""
    import html

    rr = results.get("rerank")
    if not rr:
        return ""
    picks: dict = {}
    for q in rr.get("queries", []):  # the first of each kind, one with a pose if there is one
        kind = "success" if q["top1"]["correct"] else "failure"
        if kind not in picks or (
            picks[kind]["top1"].get("registration") is None
            and q["top1"].get("registration") is not None
        ):
            picks[kind] = q
    parts = [f"<h2>Registration (re-ranking the top {rr.get('k')})</h2>"]
    for kind in ("failure", "success"):
        q = picks.get(kind)
        if q is None or not q["top1"].get("key"):
            continue
        top = q["top1"]
        qp, tp = cloud_of(q["id"]), cloud_of(top["key"])
        if qp is None or tp is None:
            continue
        name = f"registration_{kind}.png"
        err = (
            ""
            if top.get("t_err_m") is None
            else (f", error {top['t_err_m']:.3f} m / {top['r_err_deg']:.2f}°")
        )
        caption = (
            f"{kind}: {q['id']} → {top['key']} (score {top['score']:g}, "
            f"{'trusted' if top['trusted'] else 'not trusted'}{err})"
        )
        try:
            write_registration_view(qp, tp, top.get("registration"), out_dir / name, caption)
        except (OSError, ValueError) as exc:
            log.warning("registration view of %s: %s", q["id"], exc)
            continue
        parts.append(
            f"<figure><img src='{name}' alt=''><figcaption>{html.escape(caption)}"
            "</figcaption></figure>"
        )
    return "\n".join(parts) + "\n"
