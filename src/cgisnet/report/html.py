"""A static HTML page to browse a run's queries: each with its top-k results, thumbnails, marks.

Queries whose top-1 is wrong are listed first (then the rest, each group in query order), and a
checkbox hides the successes. Thumbnails are PNGs in `thumbs/` beside the page, rendered once
per cloud; a cloud that cannot be read gets a placeholder and is counted in the log.
"""

from __future__ import annotations

import html
import logging
import re
from pathlib import Path

from tqdm import tqdm

from cgisnet.io.atomic import atomic_write_bytes
from cgisnet.io.errors import FormatError
from cgisnet.io.layout import confined
from cgisnet.report.figures import write_thumbnail
from cgisnet.report.registration_view import registration_section

log = logging.getLogger(__name__)

_STYLE = """
body { font-family: sans-serif; margin: 1em; }
table { border-collapse: collapse; }
td { padding: 4px; vertical-align: top; text-align: center; font-size: 11px; }
tr.query { border-top: 1px solid #ccc; }
.thumb { border: 4px solid #999; display: block; margin: auto; }
.ok .thumb { border-color: #1a9933; }
.bad .thumb { border-color: #d91a1a; }
.qid { font-weight: bold; }
.missing { width: 96px; height: 96px; background: #eee; line-height: 96px; margin: auto; }
body.failures-only tr.success { display: none; }
"""

_SCRIPT = """
document.getElementById('failures').addEventListener('change', function (e) {
  document.body.classList.toggle('failures-only', e.target.checked);
});
"""


def cloud_path(results: dict, keyframe_id: str, data_root: str | Path | None = None) -> Path | None:
    """Where the cloud PLY of a keyframe is: `keyframes[id].cloud`, relative to the data root
    and confined to it (None, with a warning, for a path that leads out of it)."""
    entry = results.get("keyframes", {}).get(keyframe_id) or {}
    cloud = entry.get("cloud")
    root = data_root if data_root is not None else results.get("dataset", {}).get("root")
    if not cloud or not isinstance(cloud, str) or not isinstance(root, str | Path):
        return None
    try:
        return confined(Path(root), cloud, Path(root))
    except FormatError as exc:
        log.warning("keyframe %s: no figure of its cloud: %s", keyframe_id, exc)
        return None


def thumbnail_name(keyframe_id: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "__", keyframe_id) + ".png"


def _cell(kid: str, thumbs: set[str], cls: str, caption: str) -> str:
    img = (
        f'<img class="thumb" src="thumbs/{html.escape(thumbnail_name(kid))}" alt="">'
        if kid in thumbs
        else '<div class="missing">no cloud</div>'
    )
    return f'<td class="{cls}">{img}{caption}</td>'


def _render_thumbnails(results, wanted, out_dir: Path, data_root, thumb_px: int) -> set[str]:
    """The keyframes of `wanted` whose thumbnail could be rendered (the others get placeholders)."""
    thumbs: set[str] = set()
    failed = 0
    for kid in tqdm(wanted, desc="thumbnails", unit="cloud", leave=False):
        png = out_dir / "thumbs" / thumbnail_name(kid)
        ply = cloud_path(results, kid, data_root)
        try:
            if ply is None:
                raise FileNotFoundError(f"no cloud path recorded for {kid}")
            write_thumbnail(ply, png, thumb_px)
            thumbs.add(kid)
        except (OSError, ValueError) as exc:
            failed += 1
            log.debug("thumbnail of %s: %s", kid, exc)
    if failed:
        log.warning(
            "%d of %d clouds could not be rendered (placeholders shown)", failed, len(wanted)
        )
    return thumbs


def write_query_page(
    results: dict,
    out_dir: str | Path,
    data_root: str | Path | None = None,
    thumb_px: int = 96,
    thumbnail_limit: int | None = None,
) -> Path:
    """Write `out_dir/index.html` (+ `out_dir/thumbs/`) for one results document.

    Every query is listed; thumbnails are made for the clouds of the first `thumbnail_limit`
    listed queries and their results (all when None). Returns the page's path.
    """
    out_dir = Path(out_dir)
    queries = results["queries"]
    order = sorted(
        range(len(queries)), key=lambda i: (bool(queries[i]["success"][:1] == [True]), i)
    )
    wanted: list[str] = []
    for rank, i in enumerate(order):
        if thumbnail_limit is not None and rank >= thumbnail_limit:
            break
        wanted += [queries[i]["id"], *queries[i]["retrieved"]]
    thumbs = _render_thumbnails(results, list(dict.fromkeys(wanted)), out_dir, data_root, thumb_px)

    n_fail = sum(1 for q in queries if q["success"][:1] != [True])
    title = f"{results['method']} — {results['dataset'].get('name')} / {results['dataset'].get('split')}"
    rows = []
    for i in order:
        q = queries[i]
        top_ok = q["success"][:1] == [True]
        cells = [
            _cell(
                q["id"],
                thumbs,
                "query",
                f'<div class="qid">{html.escape(q["id"])}</div>'
                f"first correct rank: {q.get('first_correct_rank') or '—'}",
            )
        ]
        dists = q.get("centroid_m") or [None] * len(q["retrieved"])
        for rank, (kid, ok, dl2, cm) in enumerate(
            zip(q["retrieved"], q["success"], q["descriptor_l2"], dists, strict=True), 1
        ):
            where = "other scan" if cm is None else f"{cm:.2f} m"
            mark = "&#10003;" if ok else "&#10007;"
            caption = (
                f"<div>{rank}. {mark} {html.escape(kid)}</div><div>desc {dl2:.3f} · {where}</div>"
            )
            cells.append(_cell(kid, thumbs, "ok" if ok else "bad", caption))
        cls = "query success" if top_ok else "query failure"
        rows.append(f'<tr class="{cls}" id="q{i}">{"".join(cells)}</tr>')
    recall = " · ".join(
        f"R@{k} {100 * v:.2f} %"
        for k, v in sorted(results["recall_at_k"].items(), key=lambda kv: int(kv[0]))
    )
    page = (
        "<!DOCTYPE html>\n<html><head><meta charset='utf-8'>"
        f"<title>{html.escape(title)}</title><style>{_STYLE}</style></head><body>\n"
        f"<h1>{html.escape(title)}</h1>\n"
        f"<p>{len(queries)} queries, {results['dataset'].get('database')} database clouds; "
        f"{n_fail} top-1 failures listed first. {recall}</p>\n"
        + registration_section(results, out_dir, lambda kid: cloud_path(results, kid, data_root))
        + "<p><label><input type='checkbox' id='failures'> show failures only</label></p>\n"
        f"<table>\n{chr(10).join(rows)}\n</table>\n<script>{_SCRIPT}</script></body></html>\n"
    )
    path = out_dir / "index.html"
    atomic_write_bytes(path, page.encode("utf-8"))
    return path
