"""Coverage section: angular coverage of the field of view against integration time, ranges.

Artefacts: the evaluation's ``coverage.json`` (``sensors``: per-sensor FOV, cells, final
coverage, times to 50/90/99 %, observed extent; ``ranges``: range statistics per source) and its
figures (coverage curve, coverage maps). Other ``coverage*.json`` files are listed as they are.
"""

from __future__ import annotations

import math

from reports import html as H
from reports.paper import CLAIMS
from reports.sections import Context, Section, read_json, stage_figures
from reports.sections.generic import json_summary


def _s(v) -> str:
    return "never" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.3g} s"


def _extent(s: dict) -> str:
    if "observed_apex_deg" in s:
        return f"apex {s['observed_apex_deg']:.1f}°"
    if "observed_el_min_deg" in s:
        return (f"{s['observed_el_min_deg']:.1f}°..{s['observed_el_max_deg']:.1f}° "
                f"({s['observed_el_span_deg']:.1f}°) × {s.get('azimuth_sectors_hit', 0) * 360:.0f}°")
    return "–"


def rig_band() -> str:
    """The rig's nominal elevation band in words (the toolkit's one definition of it,
    toolkit.evaluation.coverage.MIRROR_RIG; DESIGN.md §3)."""
    from toolkit.evaluation.coverage import MIRROR_RIG

    lo, hi = math.degrees(MIRROR_RIG.el_min), math.degrees(MIRROR_RIG.el_max)
    return (f"{hi - lo:.1f}° band from {lo:+.1f}° to {hi:+.1f}° about the plane perpendicular to the mirror's "
            "spin axis, all around it")


def vlp16_band() -> str:
    """The VLP-16's nominal band in words (toolkit.evaluation.coverage.VLP16)."""
    from toolkit.evaluation.coverage import VLP16

    return f"{math.degrees(VLP16.el_min):+.0f}°…{math.degrees(VLP16.el_max):+.0f}° about its vertical axis"


def band_note() -> str:
    """What the rig's field of view is, beside its coverage figures."""
    from toolkit.evaluation.coverage import LIVOX_MID40, MIRROR_RIG

    lo, hi = math.degrees(MIRROR_RIG.el_min), math.degrees(MIRROR_RIG.el_max)
    return H.note(
        f"The rig's elevation band: the Livox's {math.degrees(2 * LIVOX_MID40.half_angle):.1f}° cone leaves the "
        f"mirror (tilted 52.5°) about 105° from the optical axis, so as the mirror spins the rays sweep a "
        f"{rig_band()} (DESIGN.md §3) — not centred on that plane: {abs(lo):.1f}° on one side, {abs(hi):.1f}° on "
        "the other, so where the band looks in the world depends on how the rig is mounted. The paper's "
        f"\"38.4° × 360°\" is this band. The VLP-16's band is {vlp16_band()}, centred.")


def build(ctx: Context) -> Section | None:
    paths = [p for p in ctx.find(suffix=".json") if p.name.startswith("coverage")]
    if not paths:
        return None
    sec = Section("coverage", "", "")
    parts = []
    for p in paths:
        d = read_json(p)
        if not isinstance(d, dict) or "sensors" not in d:
            parts.append(json_summary(ctx, sec, p, caption=f"Coverage ({ctx.this_run})"))
            continue
        sec.artefacts.append(p)
        parts.append(f"<h3>{H.esc(ctx.rel(p))}</h3>")
        rows = [[k, s.get("fov", "–"), s.get("n_rays"), f"{s.get('duration_s', 0):.2f} s",
                 f"{s.get('final_coverage', 0) * 100:.1f} %", _s(s.get("time_to_50pct_s")),
                 _s(s.get("time_to_90pct_s")), _s(s.get("time_to_99pct_s")), _extent(s)]
                for k, s in d["sensors"].items()]
        res = {s.get("resolution_deg") for s in d["sensors"].values()}
        parts.append(H.table(["sensor", "nominal field of view", "rays", "integration", "covered",
                              "50 % after", "90 % after", "99 % after", "observed extent"], rows,
                             caption="Share of equal-area cells ("
                                     + "/".join(f"{r:g}°" for r in sorted(x for x in res if x))
                                     + f") of the nominal field of view hit ({ctx.this_run})"))
        rr = []
        for k, r in (d.get("ranges") or {}).items():
            beyond = r.get("share_beyond") or {}
            rr.append([k, r.get("count"), H.fmt(r.get("median_m")), H.fmt(r.get("p99_m")), H.fmt(r.get("max_m")),
                       *(f"{float(beyond[t]) * 100:.2f} %" if t in beyond else "–" for t in ("50", "100", "150"))])
        if rr:
            parts.append(H.table(["source", "points", "median (m)", "p99 (m)", "max (m)", "> 50 m", "> 100 m",
                                  "> 150 m"], rr, caption=f"Measured ranges ({ctx.this_run})"))
        parts.append(band_note())
        parts.append(stage_figures(ctx, p.parent, sec))
    parts.append(H.reference(CLAIMS["fov"] + "; range beyond 150 m (abstract)"))
    sec.html = "".join(parts)
    return sec
