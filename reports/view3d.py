"""Interactive 3-D views embedded in the HTML report (plotly.js ``scatter3d``, WebGL).

Plotly is a well-kept library whose JavaScript bundle is written inline into the page
(:func:`plotly.offline.get_plotlyjs`), so the report opens offline from the file with nothing
fetched; each view is a decimated cloud (default 60 000 points, coordinates rounded to 1 mm)
so a report with a map view and a distance-coloured view stays a few MB. The PDF cannot run
JavaScript: it keeps the static renders (:mod:`reports.render3d`); the views are hidden when
printing.

Each view's ``<div>`` gets ``data-drawn="1"`` once plotly has drawn it and page errors are
collected into ``data-errors`` of ``<body>``, so a headless browser test can check both.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from reports.render3d import subsample

DEFAULT_POINTS = 60_000
_MM = 3  # decimals kept: millimetres


@dataclass
class CloudTrace:
    """One cloud of a view: points with either per-point scalars or one colour."""

    xyz: np.ndarray
    name: str
    scalars: np.ndarray | None = None
    color: str | None = None
    scalar_label: str = ""
    cmap: str = "Jet"
    clim: tuple[float, float] | None = None


def plotly_script() -> str:
    """The plotly.js bundle as one inline ``<script>`` (plus the error collector), written once
    per page before the first view."""
    from plotly.offline import get_plotlyjs

    collector = ("<script>window.__viewErrors=[];window.addEventListener('error',function(e){"
                 "window.__viewErrors.push(String(e.message));document.body.setAttribute('data-errors',"
                 "window.__viewErrors.join(' | '));});</script>")
    return collector + '<script type="text/javascript">' + get_plotlyjs() + "</script>"


def _trace(tr: CloudTrace, max_points: int, seed: int) -> tuple[dict, int]:
    xyz = np.asarray(tr.xyz, dtype=float)
    keep = np.isfinite(xyz).all(axis=1)
    sc = None if tr.scalars is None else np.asarray(tr.scalars, dtype=float)
    if sc is not None:
        keep &= np.isfinite(sc)
    idx = np.flatnonzero(keep)
    idx = idx[subsample(idx.size, max_points, seed=seed)]
    p = np.round(xyz[idx], _MM)
    marker: dict = {"size": 1.5}
    if sc is not None:
        v = np.round(sc[idx], 4)
        lo, hi = tr.clim if tr.clim is not None else (float(np.percentile(v, 1)), float(np.percentile(v, 99)))
        marker.update(color=v.tolist(), colorscale=tr.cmap, cmin=lo, cmax=hi if hi > lo else lo + 1e-9,
                      colorbar={"title": {"text": tr.scalar_label}, "thickness": 14})
    else:
        marker["color"] = tr.color or "#1f5fbf"
    trace = {"type": "scatter3d", "mode": "markers", "name": f"{tr.name} ({idx.size:,} points)",
             "x": p[:, 0].tolist(), "y": p[:, 1].tolist(), "z": p[:, 2].tolist(), "marker": marker,
             "hoverinfo": "skip"}
    return trace, int(idx.size)


def view_html(div_id: str, traces: list[CloudTrace], title: str, max_points: int = DEFAULT_POINTS,
              height_px: int = 560) -> tuple[str, int]:
    """HTML (a ``<div>`` and the ``<script>`` that draws it) of one interactive view; returns
    (html, points drawn). `max_points` is shared among the traces in proportion to their size."""
    total = sum(len(t.xyz) for t in traces) or 1
    data, drawn = [], 0
    for i, tr in enumerate(traces):
        share = max(1, int(max_points * len(tr.xyz) / total))
        t, n = _trace(tr, share, seed=i)
        data.append(t)
        drawn += n
    layout = {"title": {"text": title, "font": {"size": 13}}, "height": height_px,
              "margin": {"l": 0, "r": 0, "t": 36, "b": 0}, "legend": {"x": 0, "y": 1},
              "scene": {"aspectmode": "data", "xaxis": {"title": {"text": "x (m)"}},
                        "yaxis": {"title": {"text": "y (m)"}}, "zaxis": {"title": {"text": "z (m)"}}}}
    config = {"displaylogo": False, "responsive": True}
    payload = json.dumps({"data": data, "layout": layout, "config": config}, separators=(",", ":"))
    html = (f'<div class="view3d"><div id="{div_id}" class="plotly-view" style="height:{height_px}px"></div>'
            f"<script>(function(){{var v={payload};var el=document.getElementById('{div_id}');"
            "Plotly.newPlot(el,v.data,v.layout,v.config).then(function(){el.setAttribute('data-drawn','1');});"
            "})();</script></div>")
    return html, drawn
